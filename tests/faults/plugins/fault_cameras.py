"""A camera whose detections are garbage, registered by name (``camera = "garbage"``) for the fault tests.

It loads as any camera source does (the ``gammawatch.cameras`` entry point of the dist-info
beside this file, on the companion's PYTHONPATH): the companion's own ``MarkerDetector`` then
runs on what it hands out, so the garbage reaches the companion the way a broken camera or a
misbehaving detector would, never by a back door. Each frame is one of, in turn:

* noise, at the drone's true pose;
* an ArUco marker (a random id) drawn at a random spot, at the true pose: a confident sighting
  of an object that is not there, somewhere else each frame;
* a marker at a pose of NaNs, of huge numbers, or below the ground: sightings at NaN, far
  outside the field, or mirrored;
* frames no detector can read: empty, one pixel, floats, the wrong number of channels.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import cv2
import numpy as np

from gammawatch.camera import ARUCO_DICTIONARY, CameraConfig, Pose
from gammawatch.config import Deployment

MARKER_PX = 120


class GarbageSource:
    def __init__(self, cfg: Deployment, pose: Callable[[], Pose | None], camera: CameraConfig) -> None:
        self.pose, self.camera = pose, camera
        self.rng = np.random.default_rng(cfg.sim.seed + 13)
        self.dictionary = cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY)
        self.k = 0
        self._kinds = (
            self._noise, self._ghost, self._ghost, self._nan_pose, self._huge_pose, self._underground, self._unreadable,
        )

    def grab(self) -> tuple[np.ndarray, Pose] | None:
        time.sleep(1.0 / self.camera.fps)
        true = self.pose()
        if true is None:
            return None
        self.k += 1
        return self._kinds[self.k % len(self._kinds)](true)

    def _noise(self, pose: Pose) -> tuple[np.ndarray, Pose]:
        return self.rng.integers(0, 256, (self.camera.height, self.camera.width), dtype=np.uint8), pose

    def _marker_frame(self) -> np.ndarray:
        frame = np.full((self.camera.height, self.camera.width), 255, dtype=np.uint8)
        marker = cv2.aruco.generateImageMarker(self.dictionary, int(self.rng.integers(0, 50)), MARKER_PX)
        y = int(self.rng.integers(0, self.camera.height - MARKER_PX))
        x = int(self.rng.integers(0, self.camera.width - MARKER_PX))
        frame[y : y + MARKER_PX, x : x + MARKER_PX] = marker
        return frame

    def _ghost(self, pose: Pose) -> tuple[np.ndarray, Pose]:
        return self._marker_frame(), pose

    def _nan_pose(self, pose: Pose) -> tuple[np.ndarray, Pose]:
        return self._marker_frame(), (float("nan"), pose[1], float("nan"), pose[3])

    def _huge_pose(self, pose: Pose) -> tuple[np.ndarray, Pose]:
        return self._marker_frame(), (1e30, -1e30, 1e30, 1e9)

    def _underground(self, pose: Pose) -> tuple[np.ndarray, Pose]:
        return self._marker_frame(), (pose[0], pose[1], -pose[2], pose[3])

    def _unreadable(self, pose: Pose) -> tuple[np.ndarray, Pose]:
        frames = (
            np.zeros((0, 0), dtype=np.uint8), np.zeros((1, 1), dtype=np.uint8),
            self.rng.random((self.camera.height, self.camera.width)),  # float64
            np.zeros((4, 4, 7), dtype=np.uint8),
        )
        return frames[self.k // len(self._kinds) % len(frames)], pose

    def close(self) -> None:
        pass


def open_garbage(cfg: Deployment, pose: Callable[[], Pose | None], camera: CameraConfig) -> GarbageSource:
    return GarbageSource(cfg, pose, camera)
