"""The parameters of one simulated autopilot (MAVLink parameter protocol).

A small, fixed set, every value a ``MAV_PARAM_TYPE_REAL32``, in a fixed
order (``param_index``), so that ``param_count`` is always the number a
ground station receives. ``PARAM_SET`` takes effect at once; a value out of
range or not finite is refused, and the answer is the unchanged value (as
ArduPilot and PX4 answer a refused set).

| name | unit | meaning |
|---|---|---|
| COM_OF_LOSS_T | s | offboard setpoint-loss timeout, simulation time (PX4's name) |
| FW_AIRSPD_TRIM | m/s | cruise speed of position mode and of the failsafe (PX4's name) |
| FW_R_LIM | deg | ``px4`` only: bank limit of the emulated PX4 |
| FW_AIRSPD_MIN, FW_AIRSPD_MAX | m/s | ``px4`` only: the trim flown is clamped to them |
| AIRSPEED_CRUISE | m/s | ``ardupilot`` only: cruise speed (ArduPlane's name) |
| ROLL_LIMIT_DEG | deg | ``ardupilot`` only: bank limit |
| AIRSPEED_MIN, AIRSPEED_MAX | m/s | ``ardupilot`` only: GUIDED_CHANGE_SPEED's envelope |
| TRIM_THROTTLE | % | ``ardupilot`` only: a SET_ATTITUDE_TARGET thrust is applied only above 1 |
| FORM_AX_MAX, FORM_AY_MAX, FORM_AZ_MAX | m/s^2 | input bounds of Eq. (2) |
| SR_<STREAM> | Hz | rate of a telemetry stream on the ground-station link; 0 = off |

A ``generic`` vehicle has exactly the rows without a kind; an ``ardupilot``
one has no COM_OF_LOSS_T and calls FW_AIRSPD_TRIM AIRSPEED_CRUISE.

A ``px4`` vehicle flies FW_AIRSPD_TRIM as PX4 does: its cruise speed is
``constrain(FW_AIRSPD_TRIM, FW_AIRSPD_MIN, FW_AIRSPD_MAX)``
(src/lib/fw_performance_model/PerformanceModel.cpp
``getCalibratedTrimAirspeed``, weight ratio 1), read again at once after a
set, in offboard path following too (the airspeed setpoint then slews to it,
``sitl_plant/px4.py``). PX4 stores a set trim outside MIN..MAX and flies the
bound; here FW_AIRSPD_TRIM stays within 0.01..1000 as before. FW_AIRSPD_MIN
and FW_AIRSPD_MAX start at PX4's default proportions to the trim (10 and 20
to 15 m/s: 2/3 and 4/3 of the vehicle's ``cruise_speed_m_s``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from sitl_plant.config import StreamRates, VehicleConfig
from sitl_plant.streams import STREAM_IDS

STREAM_PARAM = {
    "heartbeat": "SR_HEARTBEAT",
    "sys_status": "SR_SYS_STATUS",
    "global_position_int": "SR_GLOBAL_POS",
    "gps_raw_int": "SR_GPS_RAW",
    "local_position_ned": "SR_LOCAL_POS",
    "attitude": "SR_ATTITUDE",
    "vfr_hud": "SR_VFR_HUD",
    "extended_sys_state": "SR_EXT_STATE",
    "battery_status": "SR_BATTERY",
    "system_time": "SR_SYSTEM_TIME",
    "position_target_local_ned": "SR_POS_TARGET",
    "home_position": "SR_HOME",
}
assert set(STREAM_PARAM) == set(STREAM_IDS)
MAX_RATE_HZ = 1000.0
PX4_AIRSPEED_MIN_PER_TRIM = 10.0 / 15.0
"""PX4's defaults: FW_AIRSPD_MIN 10, FW_AIRSPD_TRIM 15, FW_AIRSPD_MAX 20 m/s."""
PX4_AIRSPEED_MAX_PER_TRIM = 20.0 / 15.0


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    minimum: float
    maximum: float


class VehicleParameters:
    """Current values, by name, in protocol order; ``on_change`` hears accepted sets."""

    def __init__(
        self,
        vehicle: VehicleConfig,
        gcs_rates: StreamRates,
        on_change: Callable[[str, float], None] | None = None,
    ) -> None:
        a_x, a_y, a_z = vehicle.a_max_m_s2
        self._timeout_s = vehicle.setpoint_timeout_s
        plane = vehicle.autopilot == "ardupilot"
        self._cruise_name = "AIRSPEED_CRUISE" if plane else "FW_AIRSPD_TRIM"
        initial: list[tuple[ParamSpec, float]]
        if plane:
            initial = [
                (ParamSpec("AIRSPEED_CRUISE", 0.01, 1000.0), vehicle.cruise_speed_m_s),
                (ParamSpec("ROLL_LIMIT_DEG", 1.0, 89.0), vehicle.ardupilot.roll_limit_deg),
                (ParamSpec("AIRSPEED_MIN", 0.01, 1000.0), vehicle.ardupilot.airspeed_min_m_s),
                (ParamSpec("AIRSPEED_MAX", 0.01, 1000.0), vehicle.ardupilot.airspeed_max_m_s),
                (ParamSpec("TRIM_THROTTLE", 0.0, 100.0), vehicle.ardupilot.trim_throttle_pct),
            ]
        else:
            initial = [
                (ParamSpec("COM_OF_LOSS_T", 0.01, 3600.0), vehicle.setpoint_timeout_s),
                (ParamSpec("FW_AIRSPD_TRIM", 0.01, 1000.0), vehicle.cruise_speed_m_s),
            ]
        if vehicle.autopilot == "px4":
            trim = vehicle.cruise_speed_m_s
            initial += [
                (ParamSpec("FW_R_LIM", 1.0, 89.0), vehicle.px4.roll_limit_deg),
                (ParamSpec("FW_AIRSPD_MIN", 0.01, 1000.0), trim * PX4_AIRSPEED_MIN_PER_TRIM),
                (ParamSpec("FW_AIRSPD_MAX", 0.01, 1000.0), trim * PX4_AIRSPEED_MAX_PER_TRIM),
            ]
        initial += [
            (ParamSpec("FORM_AX_MAX", 0.01, 1000.0), a_x),
            (ParamSpec("FORM_AY_MAX", 0.01, 1000.0), a_y),
            (ParamSpec("FORM_AZ_MAX", 0.01, 1000.0), a_z),
        ]
        initial += [
            (ParamSpec(name, 0.0, MAX_RATE_HZ), float(getattr(gcs_rates, stream)))
            for stream, name in STREAM_PARAM.items()
        ]
        self.specs = tuple(spec for spec, _ in initial)
        self.values = {spec.name: float(value) for spec, value in initial}
        self._index = {spec.name: i for i, spec in enumerate(self.specs)}
        self.on_change = on_change

    @property
    def count(self) -> int:
        return len(self.specs)

    def index_of(self, name: str) -> int | None:
        return self._index.get(name)

    def name_at(self, index: int) -> str | None:
        return self.specs[index].name if 0 <= index < len(self.specs) else None

    def set(self, name: str, value: float) -> bool:
        """Apply a PARAM_SET; False (value unchanged) if refused or unknown."""
        index = self._index.get(name)
        if index is None:
            return False
        spec = self.specs[index]
        if not math.isfinite(value) or not spec.minimum <= value <= spec.maximum:
            return False
        self.values[name] = float(value)
        if self.on_change is not None:
            self.on_change(name, float(value))
        return True

    @property
    def setpoint_timeout_s(self) -> float:
        return self.values.get("COM_OF_LOSS_T", self._timeout_s)

    @property
    def cruise_speed_m_s(self) -> float:
        """The speed flown at trim (px4: FW_AIRSPD_TRIM within FW_AIRSPD_MIN..MAX)."""
        v = self.values
        trim = v[self._cruise_name]
        if "FW_AIRSPD_MIN" not in v:
            return trim
        low, high = v["FW_AIRSPD_MIN"], v["FW_AIRSPD_MAX"]
        return low if trim < low else high if trim > high else trim  # PX4's math::constrain

    @property
    def a_max_m_s2(self) -> tuple[float, float, float]:
        v = self.values
        return (v["FORM_AX_MAX"], v["FORM_AY_MAX"], v["FORM_AZ_MAX"])
