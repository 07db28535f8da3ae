"""Each autopilot's quirks, one module per autopilot; ``for_autopilot`` picks the module's rules.

The companion speaks to every autopilot through MAVSDK; what differs is how a take-off is
started, which flight mode means "the companion is in command", and what MAVSDK reports
for it. Nothing outside this package tests for an autopilot by name.
"""

from __future__ import annotations

from mavsdk.asyncio import Autopilot

from .ardupilot import ARDUPILOT
from .base import LastLine, Quirks
from .px4 import PX4


def for_autopilot(kind: Autopilot) -> Quirks:
    """The rules for the autopilot MAVSDK found; ArduPilot's for anything unknown."""
    return PX4 if kind == Autopilot.PX4 else ARDUPILOT


__all__ = ["ARDUPILOT", "PX4", "LastLine", "Quirks", "for_autopilot"]
