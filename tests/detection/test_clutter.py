"""No detector sees an object in a few hundred frames of clutter alone: shapes of other colours,
checkers that are no marker, scribbles, on grass, seen from all over the field."""

from __future__ import annotations

import numpy as np
import pytest

from gammawatch.camera import CameraConfig, CameraModel
from gammawatch.companion.detectors import make_detector
from gammawatch.config import Deployment
from gammawatch.sitl.camera import Scene, SceneConfig

from .conftest import KINDS, Target

pytestmark = pytest.mark.timeout(240)

FRAMES = 200


def test_clutter_alone_shows_no_object_to_any_detector(kits: dict[str, Target]) -> None:
    field = Deployment().field.grid()
    scene = Scene(SceneConfig(field=field, objects=(), margin=0.5, seed=11, clutter=12))
    model = CameraModel(CameraConfig(width=640, height=480))
    detectors = {kind: make_detector(kits[kind].section, model) for kind in KINDS}
    rng = np.random.default_rng(3)
    found: dict[str, list] = {kind: [] for kind in KINDS}
    for _ in range(FRAMES):
        pose = (rng.uniform(field.x_min, field.x_max), rng.uniform(field.y_min, field.y_max), rng.uniform(0.9, 1.5), rng.uniform(0, 360))
        frame = scene.render(model, pose)
        for kind, detector in detectors.items():
            found[kind] += detector.detect(frame, pose)
    assert all(not f for f in found.values()), {k: f[:3] for k, f in found.items() if f}
