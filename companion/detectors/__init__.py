"""The detectors, one module each, registered by the ``kind`` of ``[drones.detector]``.

Every detector takes its section of the config and the drone's camera model, and offers
``detect(frame, pose) -> list[Found]`` (``gammawatch.companion.detector``).
"""

from __future__ import annotations

from collections.abc import Callable

from gammawatch.camera import CameraModel
from gammawatch.config import Detector as DetectorSection

from ..detector import Detector
from .colour import ColourDetector
from .markers import AprilTagDetector, MarkerDetector
from .onnx import OnnxDetector
from .template import TemplateDetector

REGISTRY: dict[str, Callable[..., Detector]] = {
    "aruco": MarkerDetector,
    "apriltag": AprilTagDetector,
    "colour": ColourDetector,
    "template": TemplateDetector,
    "onnx": OnnxDetector,
}


def make_detector(section: DetectorSection, model: CameraModel) -> Detector:
    """The detector ``section.kind`` names, built from its section."""
    return REGISTRY[type(section).__struct_config__.tag](section, model)  # type: ignore[index]
