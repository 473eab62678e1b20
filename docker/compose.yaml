# The paper's case 1 in lockstep, one container per process:
#   docker compose -f docker/compose.yaml up --build --exit-code-from plant
#   formation report runs/case1-compose      # metrics.json and plots, on the host
# The companions reach the plant by its service name; the plant sends camera
# packets to companion-<sysid> (configs/case1-compose.yaml).
name: formation-case1
x-companion: &companion
  build: {context: .., dockerfile: docker/Dockerfile}
  image: formation-sitl
  volumes: ["../runs:/app/runs"]
  depends_on: [plant]
services:
  plant:
    build: {context: .., dockerfile: docker/Dockerfile}
    image: formation-sitl
    command: [plant, --scenario, configs/case1-compose.yaml, --lockstep, --out, runs/case1-compose]
    volumes: ["../runs:/app/runs"]
  companion-1:
    <<: *companion
    command: [companion, --scenario, configs/case1-compose.yaml, --uav, "1", --lockstep,
              --plant-host, plant, --stats, runs/case1-compose/companion-1.json]
  companion-2:
    <<: *companion
    command: [companion, --scenario, configs/case1-compose.yaml, --uav, "2", --lockstep,
              --plant-host, plant, --stats, runs/case1-compose/companion-2.json]
  companion-3:
    <<: *companion
    command: [companion, --scenario, configs/case1-compose.yaml, --uav, "3", --lockstep,
              --plant-host, plant, --stats, runs/case1-compose/companion-3.json]
  companion-4:
    <<: *companion
    command: [companion, --scenario, configs/case1-compose.yaml, --uav, "4", --lockstep,
              --plant-host, plant, --stats, runs/case1-compose/companion-4.json]
