"""A whole formation in one process, without sockets: the plant core and one companion
core per UAV, wired datagram for datagram the way the UDP runners wire them.

Lockstep only: every step the plant's camera datagrams go to their
companions first, then its telemetry; each companion's answer goes back
before the plant steps. A scripted ``companion_kill`` drops that companion
core, a ``companion_restart`` makes a new one, as ``formation run`` does with
processes. The result is the same truth trace a networked lockstep run
gives, so tests can fly whole scenarios deterministically and the benchmark
can compare the networked run with this one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from companion.core import CompanionCore
from formation.scenario import Scenario, companion_config, plant_config
from sitl_plant.config import load_signing_keys
from sitl_plant.core import Channel, Datagram, PlantCore


@dataclass
class InMemoryFormation:
    plant: PlantCore
    companions: dict[int, CompanionCore]
    """By vehicle index; UAVs without a companion are absent."""
    scenario: Scenario
    solve_clock: Callable[[], float] | None = None
    queued: list[Datagram] = field(default_factory=list)
    """What the plant sent before a restart: a companion that did not exist yet gets
    none of it (a new process binds its sockets after the plant sent them)."""

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, solve_clock: Callable[[], float] | None = None
    ) -> InMemoryFormation:
        plant_cfg = plant_config(scenario)
        plant = PlantCore(plant_cfg, signing_keys=load_signing_keys(plant_cfg))
        formation = cls(plant, {}, scenario, solve_clock)
        for i, v in enumerate(scenario.vehicles):
            if v.companion:
                formation._start_companion(i)
        plant.start()
        formation._process_events()
        return formation

    def _start_companion(self, index: int) -> None:
        sysid = self.scenario.vehicles[index].sysid
        config = companion_config(self.scenario, sysid, lockstep=True)
        key = None if config.signing is None else config.signing.load_key()
        # Its signing clock starts at the plant's, as a process's starts at the wall clock.
        companion = CompanionCore(config, self.solve_clock, key, self.plant.signing_now())
        self.companions[index] = companion
        companion.handle_timer(0.0)  # its first HEARTBEAT introduces it to the plant
        self._to_plant(index, companion)

    def _process_events(self) -> None:
        for event in self.plant.take_process_events():
            if event.kind == "companion_kill":
                self.companions.pop(event.index, None)
            else:
                self.queued += [d for d in self.plant.take_outgoing() if d.index != event.index]
                self._start_companion(event.index)

    def _to_plant(self, index: int, companion: CompanionCore) -> None:
        for data in companion.take_outgoing():
            self.plant.receive_link(index, data)

    def step(self) -> None:
        """Deliver the current step's datagrams, collect the answers, advance the plant."""
        queued, self.queued = self.queued, []
        for datagram in [*queued, *self.plant.take_outgoing()]:
            companion = self.companions.get(datagram.index)
            if companion is None or datagram.channel is Channel.GCS:
                continue
            if datagram.channel is Channel.CAMERA:
                companion.receive_camera(datagram.data, 0.0)
            else:
                companion.receive_link(datagram.data, 0.0)
                self._to_plant(datagram.index, companion)
        self.plant.step()
        self._process_events()

    def run(self, steps: int | None = None) -> None:
        total = self.plant.config.steps if steps is None else steps
        for _ in range(total):
            self.step()
