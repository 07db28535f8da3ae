"""Which telemetry a vehicle streams and how often: nothing but HEARTBEAT until someone asks.

Like ArduPilot SITL (docs/design.md §11) a fresh link streams only heartbeats; SET_MESSAGE_INTERVAL (or the
older REQUEST_DATA_STREAM) switches streams on. Interval 0 asks for the "usual" rate below.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

# The rate each stream runs at when asked for its default (Hz).
USUAL_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
}

# REQUEST_DATA_STREAM groups, as ArduPilot files these messages.
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    ),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,),
}
DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(
    sorted({m for group in DATA_STREAMS.values() for m in group})
)

# Faster than this and the server's tick could not keep up anyway.
MAX_RATE_HZ = 100.0


class Streams:
    """Per-message intervals and the time each is next due."""

    def __init__(self, now: float) -> None:
        self._interval: dict[int, float] = {}
        self._next: dict[int, float] = {}
        self.set_rate(mavlink.MAVLINK_MSG_ID_HEARTBEAT, USUAL_RATES_HZ[mavlink.MAVLINK_MSG_ID_HEARTBEAT], now)

    def set_rate(self, msg_id: int, hz: float, now: float) -> None:
        if hz <= 0:
            self._interval.pop(msg_id, None)
            self._next.pop(msg_id, None)
            return
        self._interval[msg_id] = 1.0 / min(hz, MAX_RATE_HZ)
        self._next[msg_id] = now

    def set_interval(self, msg_id: int, interval_us: float, now: float) -> bool:
        """SET_MESSAGE_INTERVAL's rules: -1 stops, 0 is the usual rate; False for a stream we lack."""
        if msg_id not in USUAL_RATES_HZ:
            return False
        if interval_us < 0:
            self.set_rate(msg_id, 0.0, now)
        else:
            self.set_rate(msg_id, USUAL_RATES_HZ[msg_id] if interval_us == 0 else 1e6 / interval_us, now)
        return True

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's answer: -1 when off, else the interval in microseconds."""
        interval = self._interval.get(msg_id)
        return -1 if interval is None else round(interval * 1e6)

    def due(self, now: float) -> list[int]:
        ready = []
        for msg_id, t in self._next.items():
            if t <= now:
                ready.append(msg_id)
                following = t + self._interval[msg_id]
                # a server that fell more than a period behind does not burst to catch up
                self._next[msg_id] = following if following > now else now + self._interval[msg_id]
        return ready
