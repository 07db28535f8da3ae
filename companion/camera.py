"""Camera sources, opened from a drone's ``camera`` string like any other camera.

The string (``[[drones]] camera``) names the source:

* ``"none"`` (the default): no camera; the drone searches, and can still be handed an object
  to fly to;
* a device index (``"0"``) or anything ``cv2.VideoCapture`` opens: ``"/dev/video0"``,
  ``"rtsp://camera.local/stream"``, a recorded video, a GStreamer pipeline;
* the name of a source another package provides, found by name in the
  ``gammawatch.cameras`` entry points: ``"sim"`` is ``gammawatch.sitl.camera``'s simulated nadir
  camera. The companion imports nothing of the simulator: only a drone that names ``"sim"``
  loads it, as skybrush-server loads its virtual UAVs.

A source hands out a frame together with the pose it was taken from: the detector needs
both to put what it sees on the field.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Protocol

import cv2
import numpy as np

from gammawatch.camera import CameraConfig, Pose, above_ground
from gammawatch.config import Deployment
from gammawatch.errors import ConfigError


class Source(Protocol):
    def grab(self) -> tuple[np.ndarray, Pose] | None:
        """The next frame and its pose (blocks for up to a frame period), or None."""

    def close(self) -> None: ...


class Capture(Protocol):  # what cv2.VideoCapture and a simulated camera both offer
    def read(self) -> tuple[bool, np.ndarray | None]: ...

    def release(self) -> None: ...


class CaptureSource:
    """A ``cv2.VideoCapture``-like camera; ``pose_at(t)`` says where the drone was at monotonic
    time ``t``: a frame is placed with the pose of its exposure, ``latency`` s before its read."""

    def __init__(
        self, capture: Capture, pose_at: Callable[[float], Pose | None], latency: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.capture, self.pose_at, self.latency, self.clock = capture, pose_at, latency, clock

    def grab(self) -> tuple[np.ndarray, Pose] | None:
        ok, frame = self.capture.read()
        pose = self.pose_at(self.clock() - self.latency)
        if not ok or frame is None or pose is None or not above_ground(pose):
            return None
        return frame, pose

    def close(self) -> None:
        self.capture.release()


class Opener(Protocol):
    """How a registered source opens: the deployment, the drone's pose, the camera's model."""

    def __call__(self, cfg: Deployment, pose: Callable[[], Pose | None], camera: CameraConfig) -> Source: ...


ENTRY_POINTS = "gammawatch.cameras"


def registered(name: str) -> Opener | None:
    """The source a package registered under ``name`` (loading that package), if any."""
    found = entry_points(group=ENTRY_POINTS, name=name)
    return next(iter(found)).load() if found else None


def open_camera(
    spec: str, cfg: Deployment, pose: Callable[[], Pose | None], camera: CameraConfig = CameraConfig(),
    *, pose_at: Callable[[float], Pose | None] | None = None, latency: float = 0.0,
) -> Source | None:
    """The source ``spec`` names (None for ``"none"``); ``pose()``: the drone's latest pose,
    ``pose_at(t)`` its pose at monotonic time ``t`` (default: the latest), ``latency``: s from a
    frame's exposure to its read."""
    if spec == "none":
        return None
    opener = None if spec.isdigit() or "/" in spec else registered(spec)
    if opener is not None:
        return opener(cfg, pose, camera)
    capture = cv2.VideoCapture(int(spec) if spec.isdigit() else spec)
    if not capture.isOpened():
        raise ConfigError(f"drones.camera: {spec!r} does not open (a device index, a path or a stream URL)")
    # a detector slower than the camera must get the newest frame, not one queued long ago
    # whose pose no longer matches (backends that do not buffer ignore this)
    capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)
    return CaptureSource(capture, pose_at or (lambda _t: pose()), latency)
