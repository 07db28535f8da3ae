"""Every detector, its section of the config, and the object of its kind on the simulated ground."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from gammawatch.camera import CameraModel
from gammawatch.companion.detector import DetectorThread, Sighting
from gammawatch.companion.detectors import make_detector
from gammawatch.config import AprilTagSection, ArucoSection, ColourSection, Detector, OnnxSection, TemplateSection
from gammawatch.sitl.camera import GroundObject, car_picture
from gammawatch.sitl.colour_net import write_colour_net

KINDS = ("aruco", "apriltag", "colour", "template", "onnx")
HIVIS = (0, 110, 255)  # BGR of hi-vis orange


@dataclass(frozen=True)
class Kit:
    section: Detector
    target: GroundObject  # at its place and yaw; ``at`` moves it
    object: str
    tolerance_m: float  # issue 14: 5 cm for markers, 10 cm for the picture and the colour blob

    def at(self, x: float, y: float, yaw_deg: float = 0.0) -> GroundObject:
        t = self.target
        return GroundObject(x, y, kind=t.kind, size=t.size, yaw_deg=yaw_deg, marker_id=t.marker_id, colour=t.colour, picture=t.picture)


@pytest.fixture(scope="session")
def assets(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The reference picture of a car and the tiny ONNX model, made here: nothing is downloaded."""
    folder = tmp_path_factory.mktemp("detection")
    cv2.imwrite(str(folder / "car.png"), car_picture(seed=0))
    write_colour_net(folder / "hivis.onnx")
    return folder


@pytest.fixture(scope="session")
def kits(assets: Path) -> dict[str, Kit]:
    picture = cv2.imread(str(assets / "car.png"))
    return {
        "aruco": Kit(ArucoSection(), GroundObject(0, 0, kind="aruco", size=0.2, marker_id=7), "aruco-7", 0.05),
        "apriltag": Kit(AprilTagSection(), GroundObject(0, 0, kind="apriltag", size=0.2, marker_id=42), "apriltag-42", 0.05),
        "colour": Kit(ColourSection(object="vest"), GroundObject(0, 0, kind="colour", size=0.4, colour=HIVIS), "vest", 0.10),
        "template": Kit(
            TemplateSection(picture=str(assets / "car.png")),
            GroundObject(0, 0, kind="picture", size=0.5, picture=picture), "picture", 0.10,
        ),
        # the issue sets no bound for a model; held to the colour blob's, as it detects the same patch
        "onnx": Kit(
            OnnxSection(model=str(assets / "hivis.onnx"), object="vest"),
            GroundObject(0, 0, kind="colour", size=0.4, colour=HIVIS), "vest", 0.10,
        ),
    }


def sightings(section: Detector, model: CameraModel, frame: np.ndarray, pose) -> list[Sighting]:
    """What the detector finds in ``frame``, placed on the field as the companion's detector thread places it."""
    thread = DetectorThread(None, make_detector(section, model), model, print)  # type: ignore[arg-type]
    found = thread.place(thread.detector.detect(frame, pose), frame, pose)
    assert not thread.refused, thread.refused  # an honest detector's reports all pass
    return found
