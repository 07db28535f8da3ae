"""The detector puts a marker where it lies on the field, from frames the simulated camera draws."""

from __future__ import annotations

import re
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from gammawatch.camera import CameraModel
from gammawatch.companion.camera import open_camera
from gammawatch.companion.detector import DetectorThread, Sighting
from gammawatch.companion.detectors.markers import AprilTagDetector, MarkerDetector, squareness
from gammawatch.config import AprilTagSection, ArucoSection, Deployment, SimObject, SimSection, loads
from gammawatch.errors import ConfigError
from gammawatch.sitl.camera import GroundObject, Scene, SceneConfig

pytestmark = pytest.mark.timeout(30)

MARKERS = (GroundObject(0.8, 0.5, size=0.2, marker_id=0), GroundObject(-0.7, -0.4, size=0.15, yaw_deg=35.0, marker_id=9))


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(SceneConfig(field=Deployment().field.grid(), objects=MARKERS, seed=4))


@pytest.mark.parametrize(
    "pose",
    [(0.8, 0.5, 1.2, 0.0), (0.5, 0.2, 1.2, 0.0), (1.3, 0.8, 1.2, 0.0), (0.7, 0.55, 0.9, 0.0), (-0.3, -0.2, 1.5, 0.0)],
)
def test_a_marker_in_view_is_placed_within_a_centimetre(scene: Scene, pose) -> None:
    model = CameraModel()
    seen = _sightings(model, scene.render(model, pose), pose)
    visible = [m for m in MARKERS if _in_view(model, m, pose)]
    assert {s.object for s in seen} == {f"aruco-{m.marker_id}" for m in visible} and visible
    for s in seen:
        marker = next(m for m in MARKERS if f"aruco-{m.marker_id}" == s.object)
        assert np.hypot(s.pos[0] - marker.x, s.pos[1] - marker.y) < 0.01
        assert s.confidence > 0.9


def test_bare_ground_shows_nothing(scene: Scene) -> None:
    model = CameraModel()
    pose = (-1.2, 0.9, 1.2, 0.0)
    assert not any(_in_view(model, m, pose) for m in MARKERS)
    assert _sightings(model, scene.render(model, pose), pose) == []


def test_a_skewed_quad_is_less_confident_than_a_square() -> None:
    square = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)
    assert squareness(square) == pytest.approx(1.0)
    assert squareness(square * [2.0, 1.0]) == pytest.approx(0.5)  # a 2:1 rectangle
    assert squareness(np.zeros((4, 2))) == 0.0


def test_the_sim_source_runs_the_detector_at_the_camera_rate_off_the_callers_thread() -> None:
    cfg = Deployment(sim=SimSection(objects=(SimObject(x=0.8, y=0.5, id=3),)))
    pose = (0.75, 0.45, 1.2, 0.0)
    source = open_camera("sim", cfg, lambda: pose)
    seen: list[list[Sighting]] = []
    thread = DetectorThread(source, MarkerDetector(None, CameraModel()), CameraModel(), seen.append)
    thread.start()
    started = time.monotonic()
    while len(seen) < 10 and time.monotonic() - started < 10:
        time.sleep(0.01)
    thread.close()
    assert len(seen) >= 10 and all(len(s) == 1 and s[0].object == "aruco-3" for s in seen)
    assert np.hypot(seen[-1][0].pos[0] - 0.8, seen[-1][0].pos[1] - 0.5) < 0.01
    assert 10.0 <= thread.rate <= 16.0  # the default camera's 15 fps
    assert open_camera("none", cfg, lambda: pose) is None


def test_a_video_opens_as_a_camera_like_a_device_or_a_stream(scene: Scene, tmp_path: Path) -> None:
    model, pose = CameraModel(), (0.7, 0.4, 1.2, 0.0)
    video = tmp_path / "flight.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (model.config.width, model.config.height))
    for _ in range(3):
        writer.write(scene.render(model, pose))
    writer.release()
    source = open_camera(str(video), Deployment(), lambda: pose)
    frame, at = source.grab()
    source.close()
    (seen,) = _sightings(model, frame, at)
    assert seen.object == "aruco-0" and np.hypot(seen.pos[0] - 0.8, seen.pos[1] - 0.5) < 0.01  # through JPEG
    with pytest.raises(ConfigError, match="does not open"):
        open_camera(str(tmp_path / "missing.avi"), Deployment(), lambda: pose)


@pytest.mark.parametrize("kind, scale", [("aruco", 2), ("aruco", 4), ("apriltag", 2)])
def test_a_shrunk_search_finds_the_markers_a_full_one_does_at_the_same_corners(kind: str, scale: int) -> None:
    """``search_scale`` trades the smallest marker found for speed, never accuracy: over poses at
    0.8–1.6 m and every heading, the markers a full search finds, each corner within 0.35 px of
    where the marker's true corner projects (0.3 px measured at every scale)."""
    section = {"aruco": ArucoSection, "apriltag": AprilTagSection}[kind]
    detector = {"aruco": MarkerDetector, "apriltag": AprilTagDetector}[kind]
    marker = GroundObject(0.5, 0.5, kind=kind, size=0.2, marker_id=3)
    scene = Scene(SceneConfig(objects=(marker,), seed=2))
    model, rng = CameraModel(), np.random.default_rng(5)
    full, shrunk = detector(section(search_scale=1), model), detector(section(search_scale=scale), model)
    for _ in range(30):
        pose = (0.5 + rng.uniform(-0.25, 0.25), 0.5 + rng.uniform(-0.15, 0.15), rng.uniform(0.8, 1.6), rng.uniform(-np.pi, np.pi))
        frame = scene.render(model, pose)
        truth = model.ground_to_pixel(marker.corners(), pose)
        for quads, ids in (full.corners(frame), shrunk.corners(frame)):
            assert ids == [3], (pose, ids)
            off = np.linalg.norm(quads[0][:, None, :] - truth[None, :, :], axis=2).min(axis=1)  # to the nearest true corner
            assert off.max() < 0.35, (pose, quads[0], truth)


def test_a_search_scale_out_of_range_is_a_clear_config_error() -> None:
    with pytest.raises(ConfigError, match=re.escape("search_scale")):
        loads(
            "[[drones]]\nid = 'd1'\npad = [0.0, 0.0]\nmavlink = 'udpin://127.0.0.1:14540'\n"
            "[drones.detector]\nkind = 'aruco'\nsearch_scale = 8"
        )


def _sightings(model: CameraModel, frame: np.ndarray, pose) -> list[Sighting]:
    """What the ArUco detector finds, placed on the field as the detector thread places it."""
    detector = MarkerDetector(None, model)
    return DetectorThread(None, detector, model, print).place(detector.detect(frame, pose), frame, pose)  # type: ignore[arg-type]


def _in_view(model: CameraModel, marker: GroundObject, pose) -> bool:
    """The whole marker, quiet zone included, lies inside the frame."""
    c = model.config
    uv = model.ground_to_pixel(marker.corners(), pose)
    return bool(np.all((uv[:, 0] > 8) & (uv[:, 0] < c.width - 8) & (uv[:, 1] > 8) & (uv[:, 1] < c.height - 8)))


@pytest.mark.parametrize(
    "toml, names",
    [
        ("[[sim.objects]]\nx = 0.0\ny = 0.0\nid = 50", "the aruco dictionary has ids 0..49, got 50 - at `$.sim.objects[0]`"),
        ("[[sim.objects]]\nx = 0.0\ny = 0.0\nkind = 'apriltag'\nid = 587", "$.sim.objects[0].id"),
        ("[[sim.objects]]\nx = 0.0\ny = 0.0\nkind = 'picture'", "a picture needs picture = a file"),
        ("[[sim.objects]]\nx = 0.0\ny = 0.0\nkind = 'tree'", "$.sim.objects[0].kind"),
        ("[[sim.objects]]\nx = 0.0\ny = 0.0\nsize = 0.0", "$.sim.objects[0].size"),
        # checked when a drone flies the simulated camera (without one, [sim] means nothing)
        (
            "[[drones]]\nid = 'd1'\npad = [0.0, 0.0]\nmavlink = 'udpin://127.0.0.1:14540'\ncamera = 'sim'\n"
            "[[sim.objects]]\nx = 9.0\ny = 0.0",
            "outside the field",
        ),
        ("[[sim.objects]]\nx = 0.0\ny = 0.0\n[[sim.objects]]\nx = 0.5\ny = 0.0", "marker ids and names must be unique"),
    ],
)
def test_a_bad_sim_scene_is_a_clear_config_error(toml: str, names: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(names)):
        loads(toml)


def test_a_companion_with_a_device_camera_loads_no_simulator(scene: Scene, tmp_path: Path) -> None:
    """A real drone never flies what the simulator needs: no ``sitl`` module is imported."""
    import subprocess
    import sys

    model, pose = CameraModel(), (0.7, 0.4, 1.2, 0.0)
    video = tmp_path / "device.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (model.config.width, model.config.height))
    writer.write(scene.render(model, pose))
    writer.release()
    script = f"""
import sys, msgspec
from gammawatch.config import Deployment
from gammawatch.companion.companion import Companion
from gammawatch.companion.surveillance import Surveillance
cfg = Deployment()
cfg = msgspec.structs.replace(cfg, drones=(msgspec.structs.replace(cfg.drones[0], camera={str(video)!r}),) + cfg.drones[1:])
watcher = Surveillance(cfg, "d1")
Companion(cfg, "d1", watcher=watcher)
assert watcher.detector is not None, "the device camera did not open"
watcher.close()
default = Surveillance(Deployment(), "d2")  # no camera key: no camera at all
assert default.detector is None
print(sorted(m for m in sys.modules if m == "gammawatch.sitl" or m.startswith("gammawatch.sitl.")))
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
