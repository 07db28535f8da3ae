"""The one detector interface: what a detector reports, how it is placed on the field, and the
thread that runs it.

A detector (``gammawatch.companion.detectors``: ArUco, AprilTag, colour blob, reference picture,
ONNX model, chosen per drone by ``[drones.detector] kind``) looks at a frame and reports what it
found as ``Found``: the object's id, that is what every drone calls the object, its pixel
position and a confidence in 0..1. ``DetectorThread`` checks every report (a detector is code we
may not trust: a model file, a third-party plug-in), puts the pixel on the ground through
``gammawatch.camera``'s geometry at the pose the frame was taken from, so a sighting is where the
object lies, not where it appears, and hands the sightings on. A report that is not a finite pixel
inside the frame, a confidence in 0..1 and an id that can stand in a key, or that does not reach
the ground, is refused and counted; a detector that raises costs its frame, counted, never the
thread. The thread runs at the camera's own rate: the 20 Hz control loop never waits on OpenCV.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from gammawatch.camera import CameraModel, Pose, above_ground
from gammawatch.protocol.keys import valid_chunk

from .camera import Source

_log = logging.getLogger(__name__)

IDLE = 0.1  # s to wait after a source gave no frame (unknown pose, on the ground, no signal)
MAX_FOUND = 64  # reports per frame beyond this are a detector gone wrong, not a crowd of targets


@dataclass(frozen=True, slots=True)
class Found:
    """One object in one frame, as a detector reports it."""

    object: str  # the object id: what every drone calls it
    pixel: tuple[float, float]  # (u, v) in the frame, OpenCV's convention
    confidence: float  # 0..1


@dataclass(frozen=True, slots=True)
class Sighting:
    object: str
    pos: tuple[float, float]  # field frame (m)
    confidence: float  # 0..1


class Detector(Protocol):
    def detect(self, frame: np.ndarray, pose: Pose) -> list[Found]:
        """What is in ``frame``, taken from ``pose`` (a detector may use the pose to size things)."""


def refusal(found: object, width: int, height: int) -> str | None:
    """Why a detector's report cannot be believed, if it cannot: the reason counted."""
    if not isinstance(found, Found):
        return "not_found"
    if not valid_chunk(found.object):
        return "object_id"
    try:
        u, v = (float(x) for x in found.pixel)
        confidence = float(found.confidence)
    except (TypeError, ValueError):
        return "not_a_number"
    if not (math.isfinite(u) and math.isfinite(v) and -0.5 <= u <= width - 0.5 and -0.5 <= v <= height - 0.5):
        return "pixel"
    if not (math.isfinite(confidence) and 0.0 <= confidence <= 1.0):
        return "confidence"
    return None


class DetectorThread:
    """Frames from ``source`` through ``detector`` to ``report(sightings)``, in a thread.

    ``refused`` counts per reason what the detector said that was not believed, and the frames
    it failed on (``exception``).
    """

    def __init__(
        self, source: Source, detector: Detector, model: CameraModel, report: Callable[[list[Sighting]], None],
        *, clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.source, self.detector, self.model, self.report, self.clock = source, detector, model, report, clock
        self.frames = 0
        self.refused: Counter[str] = Counter()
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

    def place(self, found: object, frame: np.ndarray, pose: Pose) -> list[Sighting]:
        """The believable reports of one frame, on the field; the others counted in ``refused``."""
        if not isinstance(found, list | tuple) or len(found) > MAX_FOUND:
            self.refused["not_a_list"] += 1
            return []
        if not above_ground(pose):  # a source's pose of NaNs or below the ground places nothing
            self.refused["pose"] += len(found)
            return []
        height, width = frame.shape[:2]
        sightings = []
        for f in found:
            if (why := refusal(f, width, height)) is not None:
                self.refused[why] += 1
                continue
            x, y = self.model.pixel_to_ground(float(f.pixel[0]), float(f.pixel[1]), pose)
            if not (math.isfinite(x) and math.isfinite(y)):  # above the horizon of a tilted camera
                self.refused["off_the_ground"] += 1
                continue
            sightings.append(Sighting(f.object, (float(x), float(y)), float(f.confidence)))
        return sightings

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                grabbed = self.source.grab()
                if grabbed is None:
                    self._stop.wait(IDLE)
                    continue
                frame, pose = grabbed
                try:
                    found = self.detector.detect(frame, pose)
                except Exception:  # a detector that fails on a frame loses that frame only
                    self.refused["exception"] += 1
                    if self.refused["exception"] in (1, 10, 100, 1000):
                        _log.exception("detector: a frame failed (%d so far)", self.refused["exception"])
                    continue
                sightings = self.place(found, frame, pose)
                self.frames += 1
                self.report(sightings)
            except Exception:  # a bad frame or source must not end detection for the rest of the flight
                _log.exception("detector: a frame failed")
                self._stop.wait(IDLE)

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        self.source.close()
