"""The one interface's failure handling, the debounce, the pose of a frame's time, and the config."""

from __future__ import annotations

import math
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from gammawatch.camera import CameraConfig, CameraModel, PoseHistory, read_calibration, write_calibration
from gammawatch.companion.camera import CaptureSource
from gammawatch.companion.debounce import Debounce
from gammawatch.companion.detector import DetectorThread, Found, Sighting
from gammawatch.config import loads
from gammawatch.errors import ConfigError

pytestmark = pytest.mark.timeout(30)

FRAME = np.zeros((480, 720, 3), np.uint8)
POSE = (0.0, 0.0, 1.2, 0.0)
DRONE = "[[drones]]\nid = 'd1'\npad = [0.0, 0.0]\nmavlink = 'udpin://x:1'\n"


class Frames:
    """A source handing out the same frame and pose ``n`` times, then nothing."""

    def __init__(self, n: int) -> None:
        self.n = n

    def grab(self):
        if self.n <= 0:
            return None
        self.n -= 1
        return FRAME, POSE

    def close(self) -> None: ...


class Still:
    """A camera (``cv2.VideoCapture``-like) that always has a frame."""

    def read(self):
        return True, FRAME

    def release(self) -> None: ...


class Garbage:
    """A detector gone wrong: NaN pixels, wild confidences, ids no key takes, pixels off the frame,
    things that are not reports, a frame of too many, exceptions; and one honest report per frame."""

    def __init__(self) -> None:
        self.calls = 0

    def detect(self, frame, pose):
        self.calls += 1
        if self.calls % 3 == 0:
            raise RuntimeError("the model crashed")
        if self.calls % 5 == 0:
            return None
        return [
            Found("t", (math.nan, 10.0), 0.9), Found("t", (10.0, math.inf), 0.9),
            Found("t", (10.0, 10.0), 7.0), Found("t", (10.0, 10.0), -0.1), Found("t", (10.0, 10.0), math.nan),
            Found("no spaces/in keys", (10.0, 10.0), 0.9), Found("t", (5000.0, 10.0), 0.9),
            Found("t", ("ten", 10.0), 0.9),  # type: ignore[arg-type]
            "a string", 42,
            Found("good", (359.5, 239.5), 0.95),
        ]


def test_garbage_from_a_detector_is_refused_counted_and_never_stops_detection() -> None:
    reports: list[list[Sighting]] = []
    model = CameraModel()
    thread = DetectorThread(Frames(15), Garbage(), model, reports.append)  # type: ignore[arg-type]
    thread.start()
    deadline = time.monotonic() + 10
    while thread.detector.calls < 15 and time.monotonic() < deadline:  # type: ignore[attr-defined]
        time.sleep(0.01)
    thread.close()
    # 15 frames: 5 raised (3, 6, 9, 12, 15), 2 returned None (5, 10), 8 returned the list
    assert thread.refused["exception"] == 5 and thread.refused["not_a_list"] == 2
    assert thread.refused["pixel"] == 8 * 3 and thread.refused["confidence"] == 8 * 3
    assert thread.refused["object_id"] == 8 and thread.refused["not_a_number"] == 8 and thread.refused["not_found"] == 16
    assert len(reports) == 10 and all(r == [Sighting("good", (0.0, 0.0), 0.95)] for r in reports[:8] if r)
    assert sum(1 for r in reports if r) == 8


def test_reports_of_a_frame_without_a_believable_pose_are_refused() -> None:
    thread = DetectorThread(Frames(0), Garbage(), CameraModel(), print)  # type: ignore[arg-type]
    for pose in [(math.nan, 0.0, 1.2, 0.0), (0.0, 0.0, -1.2, 0.0), (0.0, 0.0, 1.2, math.inf)]:
        assert thread.place([Found("t", (1.0, 1.0), 0.9)], FRAME, pose) == []
    assert thread.refused["pose"] == 3


def test_a_frame_of_too_many_reports_is_refused_whole() -> None:
    thread = DetectorThread(Frames(0), Garbage(), CameraModel(), print)  # type: ignore[arg-type]
    assert thread.place([Found("t", (1.0, 1.0), 0.9)] * 65, FRAME, POSE) == []
    assert thread.refused["not_a_list"] == 1


def test_a_pixel_above_a_tilted_cameras_horizon_is_refused() -> None:
    model = CameraModel(CameraConfig(tilt_deg=60.0, focal=(200.0, 200.0)))  # 100° of view: the top rows see the sky
    thread = DetectorThread(Frames(0), Garbage(), model, print)  # type: ignore[arg-type]
    assert thread.place([Found("t", (359.5, 0.0), 0.9)], FRAME, POSE) == []
    assert thread.refused["off_the_ground"] == 1


def test_k_of_m_before_an_object_counts_as_in_view_and_before_it_stops() -> None:
    d = Debounce(3, 5)
    a, _ = {"a"}, set()
    states = ["a" in d.frame(s) for s in [a, a, _, a, _, a, _, _, a, _, _]]
    # on at the third sighting of five frames; two misses of five keep it on; off at the third
    assert states == [False, False, False, True, True, True, False, False, False, False, False]
    assert Debounce(1, 1).frame({"x"}) == {"x"}
    with pytest.raises(ValueError):
        Debounce(4, 3)


def test_a_lone_false_positive_claims_nothing() -> None:
    d = Debounce(3, 5)
    assert not any("ghost" in d.frame({"ghost"} if k == 2 else set()) for k in range(10))


def test_a_frame_is_placed_with_the_pose_of_its_time_not_the_latest() -> None:
    history = PoseHistory(rate=20.0)
    for k in range(21):  # 1 m/s east over a second, turning 10°/s through north
        history.add(k * 0.05, (k * 0.05, 0.0, 1.2, (355.0 + k * 0.5) % 360))
    now = [1.0]
    source = CaptureSource(Still(), history.at, latency=0.3, clock=lambda: now[0])  # 0.3 s from exposure to read
    _, pose = source.grab()
    assert pose == pytest.approx((0.7, 0.0, 1.2, 2.0))
    assert history.latest() == pytest.approx((1.0, 0.0, 1.2, 5.0))
    assert history.at(0.49) == pytest.approx((0.49, 0.0, 1.2, 359.9))  # heading the short way round north
    assert history.at(-1.0) is None and history.at(1.3) is None  # before it, and long after its newest
    now[0] = 2.0
    assert source.grab() is None  # a frame without a pose of its time is not placed


def test_a_calibration_file_round_trips(tmp_path: Path) -> None:
    config = CameraConfig(width=640, height=480, focal=(600.0, 602.0), centre=(321.0, 238.0), distortion=(-0.2, 0.05, 0.001, 0.0, 0.0))
    write_calibration(tmp_path / "cam.yaml", config, 0.3)
    back = read_calibration(tmp_path / "cam.yaml")
    assert (back.width, back.height, back.focal, back.centre) == (640, 480, (600.0, 602.0), (321.0, 238.0))
    assert back.distortion == pytest.approx(config.distortion)
    toml = DRONE + f"[drones.camera_model]\ncalibration = '{tmp_path / 'cam.yaml'}'\n"
    assert loads(toml).drones[0].camera_model.model().matrix[0, 0] == 600.0



@pytest.mark.parametrize(
    "toml, says",
    [
        ("[drones.detector]\nkind = 'yolo'", "$.drones[0].detector"),
        ("[drones.detector]\nkind = 'aruco'\nconfirm_k = 6\nconfirm_m = 5", "confirm_k (6) must not exceed"),
        ("[drones.detector]\nkind = 'colour'\nhsv_low = [30, 0, 0]\nhsv_high = [10, 255, 255]", "must lie below hsv_high"),
        ("[drones.detector]\nkind = 'colour'\nmin_area_m2 = 0.5\nmax_area_m2 = 0.1", "must be below max_area_m2"),
        ("[drones.detector]\nkind = 'colour'\nobject = 'a vest'", "detector.object"),
        ("[drones.detector]\nkind = 'template'\npicture = 'missing.png'", "no such file 'missing.png'"),
        ("[drones.detector]\nkind = 'onnx'\nmodel = 'missing.onnx'", "nothing is downloaded"),
        ("[drones.detector]\nkind = 'aruco'\nmin_confidence = 1.5", "$.drones[0].detector.min_confidence"),
        ("[drones.camera_model]\ntilt_deg = 75.0", "camera.tilt_deg must lie in 0..60"),
        ("[drones.camera_model]\ndistortion = [0.1, 0.2, 0.3]", "0, 4, 5 or 8"),
        ("[drones.camera_model]\nfocal = [0.0, 500.0]", "camera.focal"),
        ("[drones.camera_model]\ncalibration = 'missing.yaml'", "no such file"),
        ("[drones.camera_model]\ncalibration = 'x.yaml'\nfocal = [500.0, 500.0]", "not both"),
        ("[drones.camera_model]\nwidth = 8", "$.drones[0].camera_model.width"),
    ],
)
def test_bad_detector_and_camera_values_are_refused_with_a_clear_message(toml: str, says: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(says)):
        loads(DRONE + toml)


def test_the_detector_thread_does_not_hold_the_callers_thread() -> None:
    release = threading.Event()

    class Slow:
        def detect(self, frame, pose):
            release.wait(5)
            return []

    thread = DetectorThread(Frames(1), Slow(), CameraModel(), print)
    started = time.monotonic()
    thread.start()
    assert time.monotonic() - started < 0.5
    release.set()
    thread.close()


def test_the_heading_comes_from_telemetry_and_an_unknown_one_places_no_frame() -> None:
    from types import SimpleNamespace

    from gammawatch.companion.link import VehicleState
    from gammawatch.companion.telemetry import Intake
    from gammawatch.config import Origin

    state = VehicleState()
    intake = Intake(state, Origin(), time.monotonic)
    intake.heading(SimpleNamespace(heading_deg=math.nan))
    assert math.isnan(state.heading) and intake.per_reason() == {"telemetry_non_finite": 1}
    intake.heading(SimpleNamespace(heading_deg=93.5))
    assert state.heading == 93.5
    history = PoseHistory()
    history.add(0.0, (0.0, 0.0, 1.2, math.nan))
    assert CaptureSource(Still(), history.at, clock=lambda: 0.0).grab() is None
