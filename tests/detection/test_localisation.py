"""Each detector puts its object where it lies, from rendered frames with known poses at the
paper's geometry (1.2 m), at any yaw, through a tilted, offset and distorted camera."""

from __future__ import annotations

import numpy as np
import pytest

from gammawatch.camera import CameraConfig, CameraModel
from gammawatch.config import Deployment
from gammawatch.sitl.bench.detect import looking_at
from gammawatch.sitl.camera import Scene, SceneConfig

from .conftest import KINDS, Target, sightings

pytestmark = pytest.mark.timeout(120)

FIELD = Deployment().field.grid()
NADIR = CameraConfig(width=640, height=480)
# a camera 8 cm ahead of the drone's centre and 4 cm below, tilted 15° towards the nose, with barrel distortion
TILTED = CameraConfig(width=640, height=480, mount=(0.08, 0.0, 0.04), tilt_deg=15.0, distortion=(-0.12, 0.03, 0.0005, -0.0003, 0.0))


def errors(kit: Target, config: CameraConfig, yaws: tuple[float, ...], offsets: int, seed: int) -> tuple[np.ndarray, list]:
    """Localisation errors (m) of the object at (0.3, 0.2), seen from ``offsets`` random poses at 1.2 m per yaw
    (the object kept inside the frame); a miss counts as an infinite error. Also the positions found."""
    model, rng = CameraModel(config), np.random.default_rng(seed)
    target = kit.at(0.3, 0.2, yaw_deg=float(rng.uniform(0, 360)))
    scene = Scene(SceneConfig(field=FIELD, objects=(target,), margin=0.0, seed=seed, clutter=2))
    found, errs = [], []
    for yaw in yaws:
        for _ in range(offsets):
            # the pose whose frame centre lies within 0.15 m of the object: the object stays in view
            pose = looking_at(model, np.array([0.3, 0.2]) + rng.uniform(-0.15, 0.15, 2), 1.2, yaw)
            seen = [s for s in sightings(kit.section, model, scene.render(model, pose), pose) if s.object == kit.object]
            errs.append(np.hypot(seen[0].pos[0] - 0.3, seen[0].pos[1] - 0.2) if seen else np.inf)
            found.append(seen[0].pos if seen else None)
    return np.array(errs), found


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("config", [NADIR, TILTED], ids=["nadir", "tilted"])
def test_the_object_is_placed_within_the_issues_bound(kits: dict[str, Target], kind: str, config: CameraConfig) -> None:
    kit = kits[kind]
    errs, _ = errors(kit, config, yaws=(0.0, 130.0), offsets=3, seed=5)
    assert np.all(errs <= kit.bound_m), f"{kind}: errors {np.round(errs, 4)} m, bound {kit.bound_m} m"


@pytest.mark.parametrize("kind", KINDS)
def test_seen_at_four_yaws_the_object_lands_at_the_same_place(kits: dict[str, Target], kind: str) -> None:
    """North-up is not assumed: the drone's heading turns the image, the detector turns it back."""
    kit = kits[kind]
    errs, found = errors(kit, TILTED, yaws=(0.0, 90.0, 180.0, 270.0), offsets=1, seed=9)
    assert np.all(np.isfinite(errs)), f"{kind}: missed at some yaw: {errs}"
    spread = np.ptp(np.array(found), axis=0)
    assert np.all(spread <= kit.bound_m), f"{kind}: positions {found} spread {spread} m"


def test_ignoring_the_heading_would_misplace_it(kits: dict[str, Target]) -> None:
    """The yaw test can fail: placed with a north-up pose, the marker seen at heading 90° lands far off."""
    kit, model = kits["aruco"], CameraModel(TILTED)
    scene = Scene(SceneConfig(field=FIELD, objects=(kit.at(0.3, 0.2),), margin=0.0, seed=1))
    pose = (0.2, 0.2, 1.2, 90.0)
    frame = scene.render(model, pose)
    (right,) = sightings(kit.section, model, frame, pose)
    (wrong,) = sightings(kit.section, model, frame, (*pose[:3], 0.0))
    assert np.hypot(right.pos[0] - 0.3, right.pos[1] - 0.2) < 0.01
    assert np.hypot(wrong.pos[0] - 0.3, wrong.pos[1] - 0.2) > 0.1  # twice the bound
