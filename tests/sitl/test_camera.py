"""The simulated camera shows objects where the nadir pinhole geometry says they must be."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gammawatch.camera import CameraConfig, CameraModel
from gammawatch.errors import ConfigError
from gammawatch.sitl.camera import GroundObject, Scene, SceneConfig, SimulatedCamera
from gammawatch.sitl.vehicles import LockStepClock

from .conftest import Link, fly

pytestmark = pytest.mark.timeout(60)

MARKER = GroundObject(0.3, -0.2, size=0.2, yaw_deg=20.0, marker_id=7)
CAR = GroundObject(-0.45, 0.25, kind="car", size=0.4, yaw_deg=45.0, colour=(30, 30, 220))


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(SceneConfig(objects=(MARKER, CAR), seed=3))


@pytest.mark.parametrize("pose", [(0.0, 0.0, 1.2, 0.0), (0.1, -0.1, 1.2, 30.0), (0.4, 0.1, 1.5, 200.0), (0.2, -0.3, 0.8, 95.0)])
def test_the_marker_is_detected_where_the_geometry_puts_it(scene: Scene, pose) -> None:
    model = CameraModel()
    frame = scene.render(model, pose)
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = detector.detectMarkers(frame)
    assert ids is not None and ids.ravel().tolist() == [MARKER.marker_id]
    expected = model.ground_to_pixel(MARKER.corners(), pose)
    assert np.abs(corners[0][0] - expected).max() < 2.0  # pixels, corner by corner, in ArUco's order
    # and back: the detected centre lies on the marker's field position
    centre = model.pixel_to_ground(*corners[0][0].mean(axis=0), pose)
    assert centre == pytest.approx([MARKER.x, MARKER.y], abs=0.005)


def test_the_car_appears_where_the_geometry_puts_it(scene: Scene) -> None:
    pose = (-0.2, 0.1, 1.2, 10.0)
    model = CameraModel()
    frame = scene.render(model, pose)
    red = cv2.inRange(frame, (0, 0, 180), (80, 80, 255))
    m = cv2.moments(red, binaryImage=True)
    seen = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    expected = model.ground_to_pixel(np.array([[CAR.x, CAR.y]]), pose)[0]
    assert np.linalg.norm(seen - expected) < 2.0
    # body minus cabin: 0.4 × 0.2 m minus 0.18 × 0.09 m, at fx = fy = 480 px per 1.2 m
    area_px = (0.4 * 0.2 - 0.18 * 0.09) * (480 / 1.2) ** 2
    assert m["m00"] == pytest.approx(area_px, rel=0.05)


def test_the_default_footprint_is_the_papers_1_8_by_1_2_m() -> None:
    model = CameraModel()
    corners = model.footprint((1.0, -1.0, 1.2, 0.0))
    assert corners == pytest.approx(np.array([[0.1, -0.4], [1.9, -0.4], [1.9, -1.6], [0.1, -1.6]]))
    assert model.config.matrix[0, 0] == pytest.approx(480.0)


def test_pixel_to_ground_inverts_ground_to_pixel() -> None:
    model = CameraModel(CameraConfig(width=640, height=360, footprint_w=2.0, footprint_h=1.125))
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (50, 2))
    pose = (0.2, -0.4, 1.7, 123.0)
    pixels = model.ground_to_pixel(points, pose)
    assert model.pixel_to_ground(pixels[:, 0], pixels[:, 1], pose) == pytest.approx(points)


def test_a_camera_source_reads_frames_at_its_rate_from_the_drones_pose(scene: Scene) -> None:
    clock = LockStepClock()
    poses = iter([(0.3, -0.2, 1.2, 0.0), None, (0.3, -0.2, 0.0, 0.0)])
    camera = SimulatedCamera(scene, lambda: next(poses), CameraConfig(fps=10.0), clock)
    assert camera.isOpened() and camera.get(cv2.CAP_PROP_FPS) == 10.0
    ok, frame = camera.read()
    assert ok and frame.shape == (480, 720, 3)
    assert camera.pixel_to_ground(359.5, 239.5) == pytest.approx([0.3, -0.2])
    assert camera.read() == (False, None)  # no pose yet
    assert camera.read() == (False, None)  # on the ground
    assert clock.now() == pytest.approx(0.3)  # three frames at 10 Hz
    camera.release()
    assert not camera.isOpened() and camera.read() == (False, None)


def test_scenes_are_reproducible_for_a_seed() -> None:
    small = dict(objects=(MARKER,), px_per_m=100.0, margin=0.0)
    assert np.array_equal(Scene(SceneConfig(seed=1, **small)).texture, Scene(SceneConfig(seed=1, **small)).texture)
    assert not np.array_equal(Scene(SceneConfig(seed=1, **small)).texture, Scene(SceneConfig(seed=2, **small)).texture)


@pytest.mark.parametrize(
    "make",
    [
        lambda: CameraConfig(width=4),
        lambda: CameraConfig(fps=0),
        lambda: GroundObject(0, 0, marker_id=50),
        lambda: GroundObject(0, 0, kind="tree"),
        lambda: SceneConfig(px_per_m=5),
    ],
)
def test_bad_camera_configuration_is_a_clear_error(make) -> None:
    with pytest.raises(ConfigError):
        make()


def test_a_camera_on_a_simulated_drone_sees_the_marker_under_it(make_server) -> None:
    server = make_server()
    pad = server.layout.pads[0]
    marker = GroundObject(pad.x + 0.3, pad.y + 0.2, size=0.2, marker_id=3)
    scene = Scene(SceneConfig(objects=(marker,), px_per_m=200.0, margin=0.5))
    camera = SimulatedCamera(scene, server.vehicles[0].pose, clock=server.clock)
    assert camera.read() == (False, None)  # on its pad: nothing to see
    link = Link(server)
    fly(link)
    ok, frame = camera.read()
    assert ok
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = detector.detectMarkers(frame)
    assert ids.ravel().tolist() == [3]
    assert camera.pixel_to_ground(*corners[0][0].mean(axis=0)) == pytest.approx([marker.x, marker.y], abs=0.01)
    link.close()
