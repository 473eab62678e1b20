# Case 1 with every process in its own container (docker/compose.yaml): the
# plant binds all its interfaces, and sends each UAV's camera packets to the
# container of that UAV's companion. Companions reach the plant with
# --plant-host plant.
base: case1.yaml
name: case1-compose
description: "Paper case 1, one container per process (docker compose)"
network:
  host: 0.0.0.0
  companion_host: "companion-{sysid}"
