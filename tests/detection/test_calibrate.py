"""``python -m gammawatch.companion calibrate`` recovers a camera's intrinsics and distortion from
chessboard pictures that camera took (rendered by the simulated camera with known ones)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from gammawatch.camera import CameraConfig, CameraModel, read_calibration
from gammawatch.field import Field
from gammawatch.sitl.bench.detect import looking_at
from gammawatch.sitl.camera import GroundObject, Scene, SceneConfig

pytestmark = pytest.mark.timeout(120)

TRUE = CameraConfig(width=640, height=480, focal=(520.0, 515.0), centre=(322.0, 236.0), distortion=(-0.15, 0.04, 0.0, 0.0, 0.0))
BOARD, SQUARE = (9, 6), 0.04  # inner corners; a 10 × 7 board of 4 cm squares


def chessboard() -> np.ndarray:
    cells = np.indices((BOARD[1] + 1, BOARD[0] + 1)).sum(axis=0) % 2 * 255
    board = cv2.resize(cells.astype(np.uint8), None, fx=40, fy=40, interpolation=cv2.INTER_NEAREST)
    return cv2.cvtColor(cv2.copyMakeBorder(board, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255), cv2.COLOR_GRAY2BGR)


def test_calibrate_recovers_the_intrinsics_and_distortion(tmp_path: Path) -> None:
    picture = chessboard()
    width = (BOARD[0] + 1) * SQUARE * picture.shape[1] / (picture.shape[1] - 80)
    board = GroundObject(0.0, 0.0, kind="picture", size=width, picture=picture)
    scene = Scene(SceneConfig(field=Field(-0.6, 0.6, -0.6, 0.6, 0.05), objects=(board,), margin=0.0, px_per_m=1200.0, seed=2))
    rng = np.random.default_rng(4)
    folder = tmp_path / "pictures"
    folder.mkdir()
    for k in range(20):  # tilted and turned every way, near and far: views that determine K and the distortion
        config = CameraConfig(**{**_fields(TRUE), "tilt_deg": float(rng.uniform(10, 45))})
        model = CameraModel(config)
        target = rng.uniform(-0.2, 0.2, 2)  # the board off the centre too: the distortion shows at the edges
        pose = looking_at(model, target, float(rng.uniform(0.5, 0.8)), float(rng.uniform(0, 360)))
        cv2.imwrite(str(folder / f"{k:02d}.png"), scene.render(model, pose))
    out = tmp_path / "camera.yaml"
    done = subprocess.run(
        [sys.executable, "-m", "gammawatch.companion", "calibrate", "--folder", str(folder), "--board", "9x6",
         "--square", str(SQUARE), "--out", str(out)],
        capture_output=True, text=True, timeout=100, check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    fitted = read_calibration(out)
    assert fitted.fx == pytest.approx(TRUE.fx, rel=0.02) and fitted.fy == pytest.approx(TRUE.fy, rel=0.02)
    assert fitted.cx == pytest.approx(TRUE.cx, abs=6) and fitted.cy == pytest.approx(TRUE.cy, abs=6)
    # the distortion as it acts: where the fitted model puts a corner pixel's ray, against the true one
    corner = np.array([[[80.0, 60.0]]])  # far out, where the boards were seen
    fit_ray = cv2.undistortPoints(corner, fitted.matrix, fitted.dist)
    true_ray = cv2.undistortPoints(corner, TRUE.matrix, TRUE.dist)
    assert np.abs(fit_ray - true_ray).max() < 0.005  # of the normalised image plane: 2.6 px at this focal length
    assert "RMS reprojection error" in done.stdout


def test_too_few_boards_is_a_clear_error(tmp_path: Path) -> None:
    folder = tmp_path / "empty"
    folder.mkdir()
    cv2.imwrite(str(folder / "grass.png"), np.full((480, 640, 3), 90, np.uint8))
    done = subprocess.run(
        [sys.executable, "-m", "gammawatch.companion", "calibrate", "--folder", str(folder), "--out", str(tmp_path / "x.yaml")],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert done.returncode == 2 and "found in 0 of 1 pictures" in done.stderr


def _fields(config: CameraConfig) -> dict:
    return {name: getattr(config, name) for name in config.__dataclass_fields__}
