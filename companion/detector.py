"""Objects in the camera's frames: ArUco markers found by OpenCV, placed on the field.

A marker's centre goes to the ground through ``gammawatch.camera``'s geometry at the pose the
frame was taken from, so a detection is where the marker lies, not where it appears.
``DetectorThread`` runs a camera source and the detector at the camera's own rate in a
thread of its own: the 20 Hz control loop never waits on OpenCV or on a frame.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from gammawatch.camera import ARUCO_DICTIONARY, CameraModel, Pose

from .camera import Source

_log = logging.getLogger(__name__)

IDLE = 0.1  # s to wait after a source gave no frame (unknown pose, on the ground, no signal)


def marker_object(marker_id: int) -> str:
    """The object id (a key chunk) of an ArUco marker: what every drone calls it."""
    return f"aruco-{marker_id}"


@dataclass(frozen=True, slots=True)
class Sighting:
    object: str
    pos: tuple[float, float]  # field frame (m)
    confidence: float  # 0..1


class MarkerDetector:
    def __init__(self, model: CameraModel) -> None:
        self.model = model
        self._aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY))

    def detect(self, frame: np.ndarray, pose: Pose) -> list[Sighting]:
        corners, ids, _ = self._aruco.detectMarkers(frame)
        if ids is None:
            return []
        found = []
        for quad, marker_id in zip(corners, ids.ravel(), strict=True):
            ground = self.model.pixel_to_ground(quad[0][:, 0], quad[0][:, 1], pose)
            centre = ground.mean(axis=0)
            found.append(Sighting(marker_object(int(marker_id)), (float(centre[0]), float(centre[1])), squareness(ground)))
        return found


def squareness(quad: np.ndarray) -> float:
    """How square a ground quadrilateral (4×2) is, 1 for a square: the confidence of a marker.

    A printed marker lies flat, so seen from a nadir camera its ground footprint is a square;
    a decoded quad that is not one is a misread, motion blur, or a marker not lying flat.
    """
    sides = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)
    diagonals = np.linalg.norm(quad[:2] - quad[2:], axis=1)
    if sides.max() <= 0:
        return 0.0
    return float(sides.min() / sides.max() * diagonals.min() / diagonals.max())


class DetectorThread:
    """Frames from ``source`` through ``detector`` to ``report(sightings)``, in a thread."""

    def __init__(
        self, source: Source, detector: MarkerDetector, report: Callable[[list[Sighting]], None],
        *, clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.source, self.detector, self.report, self.clock = source, detector, report, clock
        self.frames = 0
        self._started = clock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="detector", daemon=True)

    @property
    def rate(self) -> float:
        """Frames analysed per second since the thread started."""
        return self.frames / max(self.clock() - self._started, 1e-9)

    def start(self) -> None:
        self._started = self.clock()
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                grabbed = self.source.grab()
                if grabbed is None:
                    self._stop.wait(IDLE)
                    continue
                frame, pose = grabbed
                sightings = self.detector.detect(frame, pose)
                self.frames += 1
                self.report(sightings)
            except Exception:  # a bad frame must not end detection for the rest of the flight
                _log.exception("detector: a frame failed")
                self._stop.wait(IDLE)

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        self.source.close()
