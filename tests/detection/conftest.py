"""Every detector's target (``gammawatch.sitl.bench.detect``: its section of the config and its object
on the simulated ground), the picture and the ONNX model made here, nothing downloaded."""

from __future__ import annotations

import numpy as np
import pytest

from gammawatch.camera import CameraModel
from gammawatch.companion.detector import DetectorThread, Sighting
from gammawatch.companion.detectors import make_detector
from gammawatch.config import Detector
from gammawatch.sitl.bench.detect import KINDS, Target, targets

__all__ = ["KINDS", "Target", "sightings"]


@pytest.fixture(scope="session")
def kits(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Target]:
    return targets(tmp_path_factory.mktemp("detection"))


def sightings(section: Detector, model: CameraModel, frame: np.ndarray, pose) -> list[Sighting]:
    """What the detector finds in ``frame``, placed on the field as the companion's detector thread places it."""
    thread = DetectorThread(None, make_detector(section, model), model, print)  # type: ignore[arg-type]
    found = thread.place(thread.detector.detect(frame, pose), frame, pose)
    assert not thread.refused, thread.refused  # an honest detector's reports all pass
    return found
