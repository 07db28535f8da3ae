"""The ArduCopter parameters the simulator keeps, and the rules of the parameter protocol.

Values travel as floats in PARAM_VALUE, each with its ArduPilot type; integers are C-cast to float
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST), as ArduPilot does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gammawatch.errors import ConfigError

_INT = {mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_INT32}


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    kind: int  # MAV_PARAM_TYPE_*
    default: float
    low: float
    high: float


# The defaults are ArduCopter's, except where the mission needs its own (see the comment).
SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("SYSID_THISMAV", mavlink.MAV_PARAM_TYPE_INT16, 1, 1, 255),
    ParamSpec("SYSID_MYGCS", mavlink.MAV_PARAM_TYPE_INT16, 255, 1, 255),
    ParamSpec("GUID_TIMEOUT", mavlink.MAV_PARAM_TYPE_REAL32, 3.0, 0.1, 5.0),
    ParamSpec("DISARM_DELAY", mavlink.MAV_PARAM_TYPE_INT8, 10, 0, 127),
    ParamSpec("LAND_SPEED", mavlink.MAV_PARAM_TYPE_INT16, 50, 30, 200),  # cm/s
    ParamSpec("WPNAV_SPEED", mavlink.MAV_PARAM_TYPE_REAL32, 100, 10, 2000),  # cm/s (RTL)
    ParamSpec("RTL_ALT", mavlink.MAV_PARAM_TYPE_INT32, 1500, 0, 300000),  # cm; 0: return at the current one
    ParamSpec("PILOT_SPEED_UP", mavlink.MAV_PARAM_TYPE_INT16, 100, 50, 500),  # cm/s (take-off)
    ParamSpec("BATT_MONITOR", mavlink.MAV_PARAM_TYPE_INT8, 4, 0, 30),
    ParamSpec("BATT_CAPACITY", mavlink.MAV_PARAM_TYPE_INT32, 5000, 0, 1e6),  # mAh
    ParamSpec("BATT_LOW_MAH", mavlink.MAV_PARAM_TYPE_REAL32, 0, 0, 1e6),
    ParamSpec("BATT_CRT_MAH", mavlink.MAV_PARAM_TYPE_REAL32, 0, 0, 1e6),
    ParamSpec("BATT_FS_LOW_ACT", mavlink.MAV_PARAM_TYPE_INT8, 0, 0, 7),
    ParamSpec("BATT_FS_CRT_ACT", mavlink.MAV_PARAM_TYPE_INT8, 0, 0, 7),
    ParamSpec("FS_GCS_ENABLE", mavlink.MAV_PARAM_TYPE_INT8, 0, 0, 7),
    ParamSpec("FS_GCS_TIMEOUT", mavlink.MAV_PARAM_TYPE_REAL32, 5.0, 2.0, 120.0),
    # the geofence the companion sets at start (companion.autopilots.ardupilot.last_line); kept
    # and reported like ArduCopter's, not flown: the simulated vehicle has no fence of its own
    ParamSpec("FENCE_ENABLE", mavlink.MAV_PARAM_TYPE_INT8, 0, 0, 1),
    ParamSpec("FENCE_TYPE", mavlink.MAV_PARAM_TYPE_INT8, 7, 0, 15),
    ParamSpec("FENCE_ACTION", mavlink.MAV_PARAM_TYPE_INT8, 1, 0, 5),
    ParamSpec("FENCE_RADIUS", mavlink.MAV_PARAM_TYPE_REAL32, 150, 30, 10000),  # m
    ParamSpec("FENCE_ALT_MAX", mavlink.MAV_PARAM_TYPE_REAL32, 100, 10, 1000),  # m
)
_BY_NAME = {spec.name: spec for spec in SPECS}


class Parameters:
    """One vehicle's parameter table: indexed like ArduPilot's, values validated on set."""

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self._values = {spec.name: float(spec.default) for spec in SPECS}
        for name, value in (overrides or {}).items():
            if not self.set(name, value):
                spec = _BY_NAME.get(name)
                bounds = f" (range {spec.low:g}..{spec.high:g})" if spec else " (unknown parameter)"
                raise ConfigError(f"parameter {name} = {value!r} is not allowed{bounds}")

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __len__(self) -> int:
        return len(SPECS)

    def set(self, name: str, value: float) -> bool:
        """Set ``name``; False (and nothing changed) for an unknown name or an out-of-range value."""
        spec = _BY_NAME.get(name)
        if spec is None or not math.isfinite(value) or not spec.low <= value <= spec.high:
            return False
        self._values[name] = float(round(value)) if spec.kind in _INT else float(value)
        return True

    def lookup(self, name: str, index: int) -> tuple[int, ParamSpec] | None:
        """The parameter a PARAM_REQUEST_READ means: by name, or by index when index >= 0."""
        if index >= 0:
            return (index, SPECS[index]) if index < len(SPECS) else None
        spec = _BY_NAME.get(name)
        return None if spec is None else (SPECS.index(spec), spec)

    def value_message(self, index: int) -> mavlink.MAVLink_param_value_message:
        spec = SPECS[index]
        return mavlink.MAVLink_param_value_message(
            spec.name.encode(), self._values[spec.name], spec.kind, len(SPECS), index
        )
