"""One companion computer as a state machine without I/O.

Datagrams in (``receive_link`` from the autopilot, ``receive_camera`` from the
camera), datagrams out (``take_outgoing``, all to the autopilot), and timers
(``next_timer_s``, ``handle_timer``); ``now_s`` is the runner's clock. The data
path: camera packet -> estimator -> controller -> setpoint.

The estimator needs the vehicle's own pose at each image's time: camera and
telemetry are merged by their timestamps, in lockstep and real time alike. A
camera packet waits until telemetry at or after its image time has arrived
and is then paired with the pose interpolated there (packets released
together are used in image-time order; one older than the filter's state
makes the filter run the later ones again). In real time the wait is bounded
(``estimator.pairing_wait_s``, by default 1.5 telemetry periods as measured, at
most ``MAX_PAIRING_WAIT_S``): past it the pose is extrapolated with this
companion's own commands since the newest telemetry, the measurement's
variances are inflated for that pose's uncertainty, and the case is counted
(``camera_pose_extrapolated``). In lockstep the telemetry always comes.

When does it control?

* Lockstep: once per telemetry step -- when the position (LOCAL_POSITION_NED,
  or GLOBAL_POSITION_INT with ``own_state_source: global``) and ATTITUDE of a
  new ``time_boot_ms`` have both arrived -- with exactly one setpoint stamped
  with that time (its output profile's answer, ``companion/outputs/``).
  Camera packets of the step are used just before (the plant sends them
  before the step's telemetry). Everything timed -- heartbeats, command
  retries -- runs on the vehicle's time, so a run repeats exactly.
* Real time: a setpoint goes out at once when a camera packet of the
  reference has been used, and otherwise every control period (the stream an
  autopilot's offboard mode needs); while frames come, they drive the steps
  and the timer stands back half a period. Frames closer than half a period
  to the previous step only update the estimator, so the differentiators
  see a steady step. The control time is the vehicle's: the last telemetry stamp
  plus the time since it arrived.

The reference's state: before it is ever seen the UAV flies level at cruise
speed (``NO_REFERENCE``); with measurements younger than
``TRACKING_TIMEOUT_S`` it is ``TRACKING``; then ``COASTING`` on the
estimator's prediction for ``coast_time_s``; then ``LOST`` (level at cruise
speed again) until the next detection, which restarts the estimator.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable

from companion.auto_reference import AutoReference
from companion.config import CompanionConfig, SeriesConfig
from companion.controller import (
    ControllerGains,
    ControlOutput,
    Feedforward,
    FormationController,
    level_flight_accel,
    step_leader,
)
from companion.differentiator import DifferentiatorForm
from companion.engagement import Engagement
from companion.estimator import (
    CameraMeasurement,
    EstimatorParams,
    NeighbourEstimate,
    NeighbourEstimator,
    UpdateOutcome,
)
from companion.loop_delay import LoopDelay
from companion.offsets import ReferenceFrameOffset
from companion.outputs import OutputProfile, OutputStep, make_profile
from companion.own_state import CommandHistory, OwnStateTracker, extrapolated_pose, fly_commands
from companion.process_models import process_model
from companion.trajectory import DesiredPath, Harmonic, Series
from mavlink_dialect.codec import FrameFilter, MavCodec, MavMessage
from mavlink_dialect.framing import HEADER_LEN, payload_offset
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID
from mavlink_dialect.setpoint import TYPE_MASK_ACCEL_ONLY, velocity_frame_to_ned
from mavlink_dialect.signing_keys import link_signing
from mavlink_dialect.telemetry import OwnState, time_boot_ms

MSG_ID_FORMATION_STATUS = mavlink.MAVLINK_MSG_ID_FORMATION_STATUS
FUTURE_IMAGE_TOLERANCE_S = 1.0
"""Camera images stamped later than the vehicle's time plus this are refused."""
MAX_PENDING_FRAMES = 64
"""Camera packets kept waiting for telemetry that covers them (older ones are dropped)."""
MAX_PAIRING_WAIT_S = 0.1
"""Real time: the longest a camera packet waits for its telemetry by default."""
PAIRING_WAIT_PERIODS = 1.5
"""...which is this many telemetry periods, as measured."""
TELEMETRY_STALE_S = 1.0
"""Lockstep: without telemetry for this long the companion announces itself again."""
REBOOT_BACKWARDS_MS = 1000
"""A telemetry stamp this far behind the latest may mean the autopilot restarted..."""
REBOOT_CONFIRMATIONS = 3
"""...when this many positions in a row say so (one late datagram on a link that delays
and reorders is only out of order)."""
TRACKING_TIMEOUT_S = 0.1
"""A reference not measured for longer than this is coasting."""
HEARTBEAT_PERIOD_S = 1.0
MAX_PERIODS = 50
"""Missed control steps the differentiators catch up on (beyond, Ad ** k is ~0)."""
NAN3 = (math.nan, math.nan, math.nan)
_NONE_WAITED: frozenset[int] = frozenset()
EXTRAPOLATION_ACCEL_SHARE = 0.5
"""An extrapolated pose is taken as uncertain by this share of the largest input bound: the
vehicle flies its commands, but late and through its own response."""


def controller_gains(config: CompanionConfig) -> ControllerGains:
    c = config.controller
    phi = c.inner.boundary_layer
    return ControllerGains(
        a_m_s=c.outer.a,
        rho_per_m=c.outer.rho,
        k_per_s=c.inner.k,
        tau=c.inner.tau,
        b=c.inner.b,
        rho_inner=c.inner.rho,
        a_max_m_s2=config.limits.a_max_m_s2,
        v_min_m_s=config.limits.v_min_m_s,
        dt_s=config.control_period_s,
        differentiator_r_per_s=c.differentiator.R,
        differentiator_form=DifferentiatorForm.PAPER
        if c.differentiator.form == "paper"
        else DifferentiatorForm.CRITICAL,
        differentiator_initialise_on_first_input=c.differentiator.initial == "first_input",
        boundary_layer=None if phi is None else (phi, phi, phi),
        feedforward=Feedforward(c.feedforward),
        command_filter_lead=None if c.command_filter is None else c.command_filter.lead,
        command_filter_rate_limit=None if c.command_filter is None else c.command_filter.rate_limit,
    )


def desired_path(config: CompanionConfig) -> DesiredPath | None:
    if config.path is None:
        return None

    def series(s: SeriesConfig) -> Series:
        return Series(
            poly=s.poly,
            sines=tuple(Harmonic(t.amplitude, t.wavenumber, t.phase_rad) for t in s.sin),
            cosines=tuple(Harmonic(t.amplitude, t.wavenumber, t.phase_rad) for t in s.cos),
        )

    p = config.path
    return DesiredPath(series(p.x_of_t), series(p.y_of_x), series(p.z_of_x))


class CompanionCore:
    def __init__(
        self,
        config: CompanionConfig,
        solve_clock: Callable[[], float] | None = None,
        signing_key: bytes | None = None,
        signing_timestamp0: int = 0,
    ) -> None:
        """``signing_key``: the key of ``config.signing`` (the runner reads it);
        ``signing_timestamp0``: the signing clock at start (10 us since 2015: the wall
        clock's, or in memory the plant's). Signed frames admitted move it on, as
        MAVLink signing asks (docs/security.md)."""
        self.config = config
        self.sysid = config.sysid
        self.lockstep = config.lockstep
        self.period_s = config.control_period_s
        self._solve_clock = solve_clock
        signing = config.signing
        self.link = MavCodec(
            config.sysid,
            COMPANION_COMPONENT_ID,
            link_signing(signing, signing_key, "companion", signing_timestamp0),
        )
        self.camera = MavCodec(
            config.sysid,
            COMPANION_COMPONENT_ID,
            link_signing(signing, signing_key, "camera", signing_timestamp0),
        )
        self._link_signed = self.link.signing_timestamp is not None
        self.path = desired_path(config)
        self.auto = self.path is None and config.reference_selection == "auto"
        """Automatic reference selection: every neighbour it may follow is tracked."""
        self._turning_offset = config.offset_frame == "reference_velocity"
        self._max_pending = MAX_PENDING_FRAMES * (
            config.auto_reference.max_tracks if self.auto else 1
        )
        """Lockstep: with ``auto`` a frame holds a detection of every neighbour tracked."""
        self._camera_skip: FrameFilter | None = (
            None
            if self.auto
            else other_neighbour_filter(
                self.sysid, config.reference_sysid, leader=self.path is not None
            )
        )
        """Camera frames ``receive_camera`` would only count as other neighbours, left
        undecoded (None: decode every frame, as a test's reference does)."""
        estimator = config.estimator
        self._estimator_model = process_model(estimator)
        self._estimator_params = EstimatorParams(
            nis_gate=estimator.gate_nis,
            max_consecutive_rejections=estimator.reinit_after_rejections,
            restart_window_s=estimator.restart_window_s,
            start_detections=estimator.start_detections,
            start_span_s=estimator.start_span_s,
            start_window_s=max(0.5, estimator.start_span_s),
            rerun_window_s=estimator.rerun_window_s,
            initial_velocity_std_m_s=estimator.initial_velocity_sigma_m_s,
        )
        self._auto: AutoReference | None = (
            AutoReference(config, self._new_estimator, TRACKING_TIMEOUT_S) if self.auto else None
        )
        self.global_position = config.own_state_source == "global"
        self._position_type = (
            "GLOBAL_POSITION_INT" if self.global_position else "LOCAL_POSITION_NED"
        )
        home = config.home
        self._home = (home.lat_deg, home.lon_deg, home.alt_m)
        self.counters: Counter[str] = Counter()
        self.outgoing: list[bytes] = []
        self.last_solve_time_us = 0
        self.setpoints_sent = 0
        self._next_heartbeat_s = 0.0
        """Runner's clock: heartbeats before telemetry, and all of them in real time."""
        self._start_flight()

    def _start_flight(self) -> None:
        """Everything that belongs to one boot of the autopilot (reset when it restarts)."""
        self.own = OwnStateTracker(home=self._home if self.global_position else None)
        self.profile: OutputProfile = make_profile(self.config)
        self.controller = FormationController(controller_gains(self.config))
        self.estimator = self._new_estimator()
        """The estimator of the reference in use."""
        if self._auto is not None:
            self._auto.restart()
        self._offset_frame = ReferenceFrameOffset(self.config.offset_course_filter_s)
        self._offset_estimator: NeighbourEstimator | None = None
        """The estimator whose course the offset filter holds: another one (a switch, a
        track restarted after a loss) restarts the filter."""
        engagement = self.config.engagement
        self.engagement = Engagement(
            self.sysid,
            self.config.engage,
            engagement.retry_s,
            engagement.reengage_after_failsafe,
            self.profile.mode,
            (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, self.period_s)
            if self.global_position
            else None,
        )
        self._reference_seen_s: float | None = None
        self._answered_ms: int | None = None
        self._pending: list[tuple[MavMessage, float]] = []
        """Camera packets (with their arrival on the runner's clock) waiting for telemetry
        at or after their image time, so that the pose there is interpolated."""
        self._commands = CommandHistory()
        self._loop_delay = LoopDelay(self.period_s)
        self._telemetry_period_s = 0.02
        """Measured interval between position stamps (smoothed), for the pairing wait."""
        self._waited: set[int] | frozenset[int] = _NONE_WAITED
        """Ids of pending packets kept past a step, waiting for telemetry that covers them."""
        self._last_step_s: float | None = None
        self._telemetry_now_s: float | None = None
        self._last_control_now_s: float | None = None
        self._last_frame_now_s: float | None = None
        self._next_vehicle_heartbeat_s = 0.0
        """Vehicle time: heartbeats once lockstep telemetry flows."""
        self._backwards = 0
        """Positions in a row stamped long before the latest (see REBOOT_CONFIRMATIONS)."""
        self._path_origin_s: float | None = 0.0 if self.config.path_time_origin == "boot" else None
        """Leader: the vehicle time of the path's t = 0 (None: not engaged yet)."""

    # -- time ---------------------------------------------------------------------

    def _new_estimator(self) -> NeighbourEstimator:
        return NeighbourEstimator(self._estimator_model, self._estimator_params)

    def _vehicle_time_s(self, now_s: float) -> float | None:
        latest = self.own.latest
        if latest is None or self._telemetry_now_s is None:
            return None
        stamp_s = latest.time_boot_ms / 1000.0
        return stamp_s if self.lockstep else stamp_s + (now_s - self._telemetry_now_s)

    def next_timer_s(self) -> float | None:
        """When ``handle_timer`` wants to run next (runner's clock)."""
        if self.lockstep and self.own.latest is not None and self._telemetry_now_s is not None:
            # Everything runs on telemetry; wake only to see whether it has stopped.
            stale_from = self._telemetry_now_s + TELEMETRY_STALE_S
            return max(self._next_heartbeat_s, stale_from)
        due = [self._next_heartbeat_s]
        if not self.lockstep and self._last_control_now_s is not None:
            due.append(self._control_due_s())
        if not self.lockstep and self._pending:
            due.append(min(arrived for _, arrived in self._pending) + self._pairing_wait_s())
        return min(due)

    def _control_due_s(self) -> float:
        """The timer's next step: a period after the last step, and while frames come,
        half a period after the next expected frame -- so frames drive the steps (a
        timer that fired just before each frame would otherwise keep the steps in its
        own phase), and the timer keeps the stream alive only when they stop."""
        assert self._last_control_now_s is not None
        due = self._last_control_now_s + self.period_s
        if self._last_frame_now_s is not None:
            due = max(due, self._last_frame_now_s + 1.5 * self.period_s)
        return due

    def _telemetry_stale(self, now_s: float) -> bool:
        last = self._telemetry_now_s
        return last is not None and now_s - last >= TELEMETRY_STALE_S

    def handle_timer(self, now_s: float) -> None:
        # Heartbeats on the runner's clock before telemetry, in real time, and when
        # lockstep telemetry has stopped (so that a restarted plant hears us again).
        clocked = self.own.latest is None or not self.lockstep or self._telemetry_stale(now_s)
        if clocked and now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + HEARTBEAT_PERIOD_S
            frames = [_heartbeat()]
            if self.own.latest is None:  # the stream it needs, before the first step
                frames += self.engagement.before_telemetry()
            self.outgoing.append(b"".join(map(self.link.encode, frames)))
        if self.lockstep:
            return
        if self._pending:
            self._release_in_real_time(now_s)
        if self.own.latest is None:
            return
        if self._last_control_now_s is None or now_s >= self._control_due_s() - 1e-6:
            self._control_now(now_s)

    # -- input --------------------------------------------------------------------

    def receive_link(self, data: bytes, now_s: float) -> None:
        decoded = self.link.decode(data)
        if decoded.errors:
            self.counters["link_datagrams_with_errors"] += 1
        step_ms: int | None = None
        for msg in decoded.messages:
            if (
                msg.get_srcSystem() != self.sysid
                or msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID
            ):
                self.counters["link_foreign"] += 1
                continue
            msg_type = msg.get_type()
            if msg_type == self._position_type:
                latest = self.own.latest
                if latest and msg.time_boot_ms < latest.time_boot_ms - REBOOT_BACKWARDS_MS:
                    self._backwards += 1
                    if self._backwards >= REBOOT_CONFIRMATIONS:
                        self.counters["autopilot_restarts"] += 1
                        self._start_flight()
                else:
                    self._backwards = 0
                previous = self.own.latest
                if self.global_position:
                    self.own.on_global_position(msg)
                else:
                    self.own.on_local_position(msg)
                self._telemetry_arrived(previous, int(msg.time_boot_ms), now_s)
            elif msg_type == "ATTITUDE":
                previous = self.own.latest
                self.own.on_attitude(msg)
                self._telemetry_arrived(previous, int(msg.time_boot_ms), now_s)
            elif msg_type == "POSITION_TARGET_LOCAL_NED":
                if msg.type_mask == TYPE_MASK_ACCEL_ONLY:
                    accel = (float(msg.afx), float(msg.afy), float(msg.afz))
                    self._loop_delay.echoed(msg.time_boot_ms / 1000.0, accel)
            elif msg_type == "HEARTBEAT":
                if self._link_signed and not msg.get_signed():
                    # Accepted unsigned (a peer's presence), but no autopilot's state.
                    self.counters["link_unsigned_heartbeats_ignored"] += 1
                    continue
                self.engagement.on_heartbeat(msg)
                if self.own.latest is None:
                    self.outgoing.extend(map(self.link.encode, self.engagement.before_telemetry()))
            elif msg_type == "COMMAND_ACK":
                if msg.target_system in (0, self.sysid):
                    self.engagement.on_ack(msg)
                    self.profile.on_ack(msg)
            elif msg_type == "PARAM_VALUE" and self.profile.on_param_value(msg):
                pass  # the profile's own (the px4 profile's FW_AIRSPD_TRIM echoes)
            else:
                self.counters[f"ignored_{msg_type.lower()}"] += 1
            stamp = self.own.complete_stamp_ms()
            if stamp is not None and stamp != self._answered_ms:
                step_ms = stamp
        if self.lockstep and step_ms is not None:
            self._answered_ms = step_ms
            self._control(step_ms, step_ms / 1000.0)
        elif not self.lockstep and self.own.latest:
            if self._last_control_now_s is None:
                self._control_now(now_s)
            else:
                self._release_in_real_time(now_s)

    def _telemetry_arrived(self, previous: OwnState | None, stamp_ms: int, now_s: float) -> None:
        """Vehicle time runs from the newest telemetry's arrival (the latest again, as a
        keepalive repeats it, counts; late telemetry, into the history by its stamp, does
        not). The stamps' interval is measured."""
        latest = self.own.latest
        if latest is None or stamp_ms < latest.time_boot_ms:
            return
        self._telemetry_now_s = now_s
        if latest is previous:
            return
        if previous is not None and latest.time_boot_ms > previous.time_boot_ms:
            interval_s = (latest.time_boot_ms - previous.time_boot_ms) / 1000.0
            period = self._telemetry_period_s
            self._telemetry_period_s = period + 0.1 * (min(interval_s, 1.0) - period)

    def receive_camera(self, data: bytes, now_s: float) -> bool:
        """Camera packets; True when a detection of the reference was used (in lockstep:
        queued for the coming step)."""
        decoded, skipped = self.camera.decode_skipping(data, self._camera_skip)
        if decoded.errors:
            self.counters["camera_datagrams_with_errors"] += 1
        if skipped:
            self.counters["camera_other_neighbours"] += skipped
        used = False
        for msg in decoded.messages:
            if msg.get_type() != "CAMERA_RELATIVE_BEARING" or msg.observer_sysid != self.sysid:
                self.counters["camera_foreign"] += 1
                continue
            if not self._wanted(msg.detected_sysid):
                self.counters["camera_other_neighbours"] += 1
                continue
            if not msg.flags & mavlink.FORMATION_CAMERA_FLAGS_DETECTED:
                self.counters["camera_not_detected"] += 1
                continue
            if len(self._pending) >= self._max_pending:  # no telemetry comes to use them
                self._pending.pop(0)
                self.counters["camera_pending_dropped"] += 1
            self._pending.append((msg, now_s))
            if self.lockstep:
                # used by the step whose telemetry comes next (if it is the reference's)
                used |= self._auto is None or msg.detected_sysid == self._auto.current
        if not self.lockstep:
            used = self._release_in_real_time(now_s)
        return used

    def _release_in_real_time(self, now_s: float) -> bool:
        """Real time: use the camera packets that can be paired now, and step the
        controller at once if one of the reference was used."""
        used = self._release(now_s, self._vehicle_time_s(now_s))
        if used and self.own.latest is not None:
            self._last_frame_now_s = now_s
            last = self._last_control_now_s
            if last is None or now_s - last >= 0.5 * self.period_s:
                self._control_now(now_s)
        return used

    def _pairing_wait_s(self) -> float:
        configured = self.config.estimator.pairing_wait_s
        if configured is not None:
            return configured
        return min(MAX_PAIRING_WAIT_S, PAIRING_WAIT_PERIODS * self._telemetry_period_s)

    def _release(self, now_s: float, vehicle_s: float | None) -> bool:
        """Use, in image-time order, every pending packet whose image time the telemetry
        covers and, in real time, every one that has waited its bound; keep the rest."""
        if not self._pending:
            return False
        newest = self.own.newest_time_s()
        expired_before = now_s - self._pairing_wait_s()
        future = None if vehicle_s is None else vehicle_s + FUTURE_IMAGE_TOLERANCE_S
        ready: list[tuple[float, bool, MavMessage]] = []
        waiting: list[tuple[MavMessage, float]] = []
        for msg, arrived in self._pending:
            image_time_s = msg.time_usec / 1e6
            if newest is not None and image_time_s <= newest:
                ready.append((image_time_s, False, msg))
            elif future is not None and image_time_s > future:
                ready.append((image_time_s, False, msg))  # refused by _measure
            elif not self.lockstep and arrived <= expired_before:
                ready.append((image_time_s, True, msg))
            else:
                waiting.append((msg, arrived))
        self._pending = waiting
        ready.sort(key=lambda r: r[0])
        used = False
        for _, extrapolate, msg in ready:
            used |= self._measure(msg, vehicle_s, extrapolate)
        return used

    def _wanted(self, detected_sysid: int) -> bool:
        """Is a detection of this neighbour used: the reference's (a leader uses none); with
        ``auto``, any neighbour it may follow."""
        if self._auto is not None:
            return self._auto.wanted(detected_sysid)
        return self.path is None and detected_sysid == self.config.reference_sysid

    def _measure(self, msg: MavMessage, vehicle_s: float | None, extrapolate: bool) -> bool:
        image_time_s = msg.time_usec / 1e6
        if vehicle_s is not None and image_time_s > vehicle_s + FUTURE_IMAGE_TOLERANCE_S:
            # A camera clock ahead of the vehicle's would hold the estimator there for good.
            self.counters["camera_from_the_future"] += 1
            return False
        latest = self.own.latest
        if latest is None:
            self.counters["camera_before_telemetry"] += 1
            return False
        pose_variance = (0.0, 0.0, 0.0)
        if extrapolate:
            limits = self.config.limits
            guess = extrapolated_pose(
                latest,
                image_time_s,
                self._commands,
                limits.v_min_m_s,
                EXTRAPOLATION_ACCEL_SHARE * max(limits.a_max_m_s2),
            )
            pose = guess.pose
            range_m = max(float(msg.range_m), 1e-3)
            angle_var = guess.angle_var_rad2 + guess.position_var_m2 / range_m**2
            pose_variance = (guess.position_var_m2, angle_var, angle_var)
            self.counters["camera_pose_extrapolated"] += 1
        else:
            interpolated = self.own.pose_at(image_time_s)
            assert interpolated is not None  # there is a state
            pose = interpolated
        measurement = CameraMeasurement(
            image_time_s,
            float(msg.range_m),
            float(msg.azimuth_rad),
            float(msg.elevation_rad),
            float(msg.range_std_m),
            float(msg.angle_std_rad),
        )
        if self._auto is not None:
            outcome = self._auto.measure(
                msg.detected_sysid,
                measurement,
                pose.pos_ned_m,
                pose.chi_rad,
                pose.gamma_rad,
                pose_variance,
            )
            if outcome is None:
                self.counters["camera_tracks_full"] += 1
                return False
            self.counters[f"measurements_{outcome.value}"] += 1
            estimator = self._auto.estimator()
            if msg.detected_sysid != self._auto.current or estimator is None:
                return False
            self.estimator = estimator  # a new one if its track restarted
        else:
            seen = self._reference_seen_s
            lost_after_s = TRACKING_TIMEOUT_S + self.config.estimator.coast_time_s
            if (
                self.estimator.initialised
                and seen is not None
                and image_time_s - seen > lost_after_s
            ):
                # lost: a new track starts from detections again (level flight meanwhile)
                self.estimator = self._new_estimator()
            outcome = self.estimator.update(
                measurement, pose.pos_ned_m, pose.chi_rad, pose.gamma_rad, pose_variance
            )
            self.counters[f"measurements_{outcome.value}"] += 1
        if outcome in (UpdateOutcome.ACCEPTED, UpdateOutcome.INITIALISED):
            seen = self._reference_seen_s
            # a late measurement, used by running the later ones again, is not news
            self._reference_seen_s = image_time_s if seen is None else max(seen, image_time_s)
            return True
        return False

    # -- control ------------------------------------------------------------------

    def _control_now(self, now_s: float) -> None:
        vehicle_s = self._vehicle_time_s(now_s)
        if vehicle_s is None:
            return
        self._last_control_now_s = now_s
        self._control(time_boot_ms(vehicle_s), vehicle_s)

    def _reference_state(self, time_s: float) -> int:
        if self.path is not None:
            return int(mavlink.FORMATION_STATE_LEADER)
        if self._reference_seen_s is None:
            return int(mavlink.FORMATION_STATE_NO_REFERENCE)
        age = time_s - self._reference_seen_s
        if age <= TRACKING_TIMEOUT_S:
            return int(mavlink.FORMATION_STATE_TRACKING)
        if age <= TRACKING_TIMEOUT_S + self.config.estimator.coast_time_s:
            return int(mavlink.FORMATION_STATE_COASTING)
        return int(mavlink.FORMATION_STATE_LOST)

    def _control(self, stamp_ms: int, time_s: float) -> None:
        own = self.own.latest
        assert own is not None
        clock = self._solve_clock
        started = clock() if clock else 0.0
        if self.lockstep:
            last = self._last_step_s
            for msg, _ in self._pending:
                late = last is not None and msg.time_usec / 1e6 <= last
                if late and id(msg) not in self._waited:
                    # Its step is already answered: a run repeats only if this stays at 0.
                    self.counters["camera_late_for_its_step"] += 1
        self._release(0.0, time_s)
        if self.lockstep:
            self._waited = {id(m) for m, _ in self._pending} if self._pending else _NONE_WAITED
        last_step_s = self._last_step_s
        self._last_step_s = time_s
        periods = 1
        if last_step_s is not None:
            periods = min(MAX_PERIODS, max(1, round((time_s - last_step_s) / self.period_s)))
        if self._auto is not None:
            self._select_reference(self._auto, time_s)
        state = self._reference_state(time_s)
        estimate: NeighbourEstimate | None = None
        output: ControlOutput | None = None
        desired_pos: tuple[float, float, float] | None = None
        # The command acts lead_s after time_s: the vehicle and its reference are taken
        # where they will be then (the vehicle flown with the commands already sent).
        lead_s = self._loop_delay.delay_s() if self.config.controller.delay_compensation else 0.0
        act_s = time_s + lead_s
        own_args = _own(own)
        if act_s > own.time_boot_ms / 1000.0 and self.config.controller.delay_compensation:
            own_args = fly_commands(own, act_s, self._commands, self.config.limits.v_min_m_s)
        if self.path is not None:
            path_time_s = self._path_time_s(time_s) + lead_s
            point = self.path.at(path_time_s)
            output = step_leader(
                self.controller, self.path, path_time_s, *own_args, periods, point=point
            )
            ref_pos, ref_vel = point.pos_ned_m, point.vel_ned_m_s
            desired_pos = ref_pos
        elif state in (mavlink.FORMATION_STATE_TRACKING, mavlink.FORMATION_STATE_COASTING):
            estimator_time = self.estimator.time_s or time_s
            estimate = self.estimator.predicted(max(act_s, estimator_time))
            assert estimate is not None
            ref_pos, ref_vel = estimate.pos_ned_m, estimate.vel_ned_m_s
            offset = self.config.offset_ned_m if self._auto is None else self._auto.offset_m
            if self._turning_offset:
                # The slot turns with the reference: its velocity is the reference's plus
                # the offset's rate (companion/offsets.py).
                if self._offset_estimator is not self.estimator:
                    self._offset_frame.reset()
                    self._offset_estimator = self.estimator
                turned = self._offset_frame.in_ned(
                    offset,
                    ref_vel,
                    math.sqrt(max(0.0, estimate.vel_cov_trace_m2_s2)),
                    own.chi_rad,
                    time_s,
                )
                offset = turned.offset_ned_m
                rate = turned.rate_ned_m_s
                ref_vel = (ref_vel[0] + rate[0], ref_vel[1] + rate[1], ref_vel[2] + rate[2])
            output = self.controller.step(
                *own_args,
                ref_pos,
                ref_vel,
                offset,
                periods,
                estimate.accel_ned_m_s2,
            )
            desired_pos = (ref_pos[0] + offset[0], ref_pos[1] + offset[1], ref_pos[2] + offset[2])
        else:
            ref_pos = ref_vel = NAN3
        if output is not None:
            accel = output.accel_cmd_m_s2
        else:
            limits = self.config.limits
            accel = level_flight_accel(
                own.speed_m_s,
                own.gamma_rad,
                limits.cruise_speed_m_s,
                limits.a_max_m_s2,
                limits.v_min_m_s,
            ).accel_cmd_m_s2
        self._commands.record(time_s, accel)
        ned = velocity_frame_to_ned(*accel, own.chi_rad, own.gamma_rad)
        step = OutputStep(
            stamp_ms,
            time_s,
            own,
            accel,
            ned,
            desired_pos,
            None if desired_pos is None else ref_vel,
            self.engagement.in_mode,
        )
        answer = self.profile.step_frames(step, self.link)
        self._loop_delay.sent(time_s, ned)
        solve_us = round((clock() - started) * 1e6) if clock else 0
        self.last_solve_time_us = solve_us
        status = self._status(time_s, state, ref_pos, ref_vel, estimate, output, accel, solve_us)
        frames = [*answer, self.link.encode_fields(MSG_ID_FORMATION_STATUS, *status)]
        commands = self.engagement.due(time_s)
        if commands:
            frames.extend(map(self.link.encode, commands))
        if self.lockstep and time_s >= self._next_vehicle_heartbeat_s:
            self._next_vehicle_heartbeat_s = time_s + HEARTBEAT_PERIOD_S
            frames.append(self.link.encode(_heartbeat()))
        self.outgoing.append(b"".join(frames))
        self.setpoints_sent += 1

    def _select_reference(self, auto: AutoReference, time_s: float) -> None:
        """``auto``: apply the selection rules; on a switch, the new reference's warm
        track becomes the estimator and the controller restarts its differentiators."""
        if auto.select(time_s) is None:
            return
        estimator = auto.estimator()
        assert estimator is not None  # only a tracked neighbour is selected
        self.estimator = estimator
        self._reference_seen_s = auto.last_seen_s()
        self.controller.reset()

    @property
    def reference_in_use(self) -> int | None:
        """The neighbour it keeps formation on now (None for a leader)."""
        if self.path is not None:
            return None
        return self.config.reference_sysid if self._auto is None else self._auto.current

    def _path_time_s(self, time_s: float) -> float:
        """The leader's time along its path (``path_time_origin``)."""
        if self._path_origin_s is None:
            if not (self.engagement.engaged and self.engagement.in_mode):
                return 0.0
            self._path_origin_s = time_s
            self.counters["path_started_at_ms"] = round(time_s * 1000.0)
        return time_s - self._path_origin_s

    def _status(
        self,
        time_s: float,
        state: int,
        ref_pos: tuple[float, float, float],
        ref_vel: tuple[float, float, float],
        estimate: NeighbourEstimate | None,
        output: ControlOutput | None,
        accel: tuple[float, float, float],
        solve_us: int,
    ) -> tuple[object, ...]:
        """FORMATION_STATUS's fields in declared order."""
        o = output
        nan = math.nan
        return (
            round(time_s * 1e6),
            self.reference_in_use or 0,
            state,
            ref_pos,
            ref_vel,
            estimate.pos_cov_trace_m2 if estimate else nan,
            estimate.vel_cov_trace_m2_s2 if estimate else nan,
            self.estimator.last_nis if self.path is None else nan,
            o.u_ned_m_s if o else NAN3,
            o.v_d_m_s if o else nan,
            o.chi_d_rad if o else nan,
            o.gamma_d_rad if o else nan,
            o.s_v_m_s if o else nan,
            o.s_chi_rad if o else nan,
            o.s_gamma_rad if o else nan,
            accel,
            min(solve_us, 0xFFFFFFFF),
            self.estimator.rejected,
        )

    # -- output -------------------------------------------------------------------

    def take_outgoing(self) -> list[bytes]:
        out, self.outgoing = self.outgoing, []
        return out

    def counters_dict(self) -> dict[str, object]:
        e = self.estimator.counters
        return {
            "sysid": self.sysid,
            "setpoints_sent": self.setpoints_sent,
            "commands_sent": self.engagement.commands_sent,
            "reengagements": self.engagement.reengagements,
            "engaged": self.engagement.engaged,
            "autopilot_mismatched_heartbeats": self.engagement.mismatched_heartbeats,
            "estimator": {
                "accepted": e.accepted,
                "rejected": e.rejected,
                "out_of_sequence": e.out_of_sequence,
                "rerun": e.rerun,
                "invalid": e.invalid,
                "reinitialisations": e.reinitialisations,
            },
            "loop_delay_s": round(self._loop_delay.delay_s(), 4),
            "loop_delay_echoes": {
                "matched": self._loop_delay.matched,
                "unmatched": self._loop_delay.unmatched,
            },
            "telemetry_refused": self.own.refused,
            "telemetry_late_used": self.own.late_used,
            "telemetry_duplicates": self.own.duplicates,
            "telemetry_out_of_order": self.own.out_of_order,
            **self.profile.counters(),
            **(
                {"global_position_stream_granted": self.engagement.stream_granted}
                if self.global_position
                else {}
            ),
            **({} if self._auto is None else self._auto.counters()),
            "link_errors": {k.value: v for k, v in self.link.error_counts.items()},
            "camera_errors": {k.value: v for k, v in self.camera.error_counts.items()},
            **dict(sorted(self.counters.items())),
        }


_OBSERVER_OFFSET = payload_offset(mavlink.MAVLink_camera_relative_bearing_message, "observer_sysid")
_DETECTED_OFFSET = payload_offset(mavlink.MAVLink_camera_relative_bearing_message, "detected_sysid")


def other_neighbour_filter(sysid: int, reference_sysid: int | None, leader: bool) -> FrameFilter:
    """Which camera frames hold a detection by this UAV's camera of a UAV that is not its
    reference (every one, for a leader), read from the payload's bytes: what
    ``receive_camera`` counts as ``camera_other_neighbours`` and drops."""
    crb = mavlink.MAVLINK_MSG_ID_CAMERA_RELATIVE_BEARING
    observer_at = HEADER_LEN + _OBSERVER_OFFSET
    detected_at = HEADER_LEN + _DETECTED_OFFSET

    def other_neighbour(data: bytes, start: int, _end: int, msg_id: int) -> bool:
        if msg_id != crb:
            return False
        length = data[start + 1]  # the payload's trailing zeros are not sent
        if (data[start + observer_at] if length > _OBSERVER_OFFSET else 0) != sysid:
            return False
        detected = data[start + detected_at] if length > _DETECTED_OFFSET else 0
        return leader or detected != reference_sysid

    return other_neighbour


def _own(own: OwnState) -> tuple[tuple[float, float, float], float, float, float]:
    return own.pos_ned_m, own.speed_m_s, own.chi_rad, own.gamma_rad


def _heartbeat() -> MavMessage:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )
