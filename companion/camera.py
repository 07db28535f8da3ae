"""Camera sources, opened from a drone's ``camera`` string like any other camera.

The string (``[[drones]] camera``) names the source:

* ``"sim"``: the simulated nadir camera (``sitl.camera``), drawing the ``[sim]`` scene from
  the companion's own telemetry pose — the only place the companion touches the simulator;
* ``"none"``: no camera; the drone searches, and can still be handed an object to fly to;
* a device index (``"0"``) or anything ``cv2.VideoCapture`` opens: ``"/dev/video0"``,
  ``"rtsp://camera.local/stream"``, a GStreamer pipeline.

A source hands out a frame together with the pose it was taken from: the detector needs
both to put what it sees on the field.
"""

from __future__ import annotations

from collections.abc import Callable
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


class Capture(Protocol):  # what cv2.VideoCapture and sitl's SimulatedCamera both offer
    def read(self) -> tuple[bool, np.ndarray | None]: ...

    def release(self) -> None: ...


class CaptureSource:
    """A ``cv2.VideoCapture``-like camera; ``pose()`` says where the frame just read was taken."""

    def __init__(self, capture: Capture, pose: Callable[[], Pose | None]) -> None:
        self.capture, self.pose = capture, pose

    def grab(self) -> tuple[np.ndarray, Pose] | None:
        ok, frame = self.capture.read()
        pose = self.pose()
        if not ok or frame is None or pose is None or not above_ground(pose):
            return None
        return frame, pose

    def close(self) -> None:
        self.capture.release()


def open_camera(
    spec: str, cfg: Deployment, pose: Callable[[], Pose | None], camera: CameraConfig = CameraConfig(),
) -> Source | None:
    """The source ``spec`` names (None for ``"none"``); ``pose()``: the drone's latest pose."""
    if spec == "none":
        return None
    if spec == "sim":
        return _simulated(cfg, pose, camera)
    capture = cv2.VideoCapture(int(spec) if spec.isdigit() else spec)
    if not capture.isOpened():
        raise ConfigError(f"drones.camera: {spec!r} does not open (a device index, a path or a stream URL)")
    # a detector slower than the camera must get the newest frame, not one queued long ago
    # whose pose no longer matches (backends that do not buffer ignore this)
    capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)
    return CaptureSource(capture, pose)


def _simulated(cfg: Deployment, pose: Callable[[], Pose | None], camera: CameraConfig) -> Source:
    from sitl.camera import GroundObject, Scene, SceneConfig, SimulatedCamera

    objects = tuple(
        GroundObject(o.x, o.y, kind=o.kind, size=o.size, yaw_deg=o.yaw_deg, marker_id=o.id) for o in cfg.sim.objects
    )
    scene = Scene(SceneConfig(field=cfg.field.grid(), objects=objects, seed=cfg.sim.seed))
    sim = SimulatedCamera(scene, pose, camera)
    # the frame is rendered from the pose of its own read: the one to detect with
    return CaptureSource(sim, lambda: sim.last_pose)
