"""The camera's geometry, shared by the simulated camera and the detectors: ground ↔ pixel at a pose.

A pinhole camera (intrinsics fx, fy, cx, cy and OpenCV's distortion coefficients) hangs from
the drone at a mounting offset, its roll and pitch held level by a gimbal; it looks down,
tilted ``tilt_deg`` towards the nose (0: nadir, the paper's footprint; tilted, the paper's
shifted footprint), and turns with the drone's heading. Image right is the drone's right, image
up towards its nose. Over flat ground the undistorted image is a homography of the ground, so
``pixel_to_ground`` inverts ``ground_to_pixel`` exactly; the renderer draws frames with it and
the detectors read object positions back with it, so the two can never disagree. Pixel
coordinates follow OpenCV: pixel (u, v) is centred on integer u, v.

The intrinsics come from the footprint the camera covers at an altitude (the default: the
paper's 1.8 m × 1.2 m at 1.2 m), given outright, or from an OpenCV calibration file
(``read_calibration``, which ``python -m gammawatch.companion calibrate`` writes).

``PoseHistory`` keeps the drone's recent poses, so that a frame is placed with the pose it was
taken from (its timestamp), not the latest one.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from .errors import ConfigError

Pose = tuple[float, float, float, float]  # x, y (ENU m), altitude (m), heading (deg, 0 north, clockwise)
ARUCO_DICTIONARY = cv2.aruco.DICT_4X4_50
APRILTAG_DICTIONARY = cv2.aruco.DICT_APRILTAG_36h11
MIN_ALTITUDE = 0.05  # m: below this the camera sees nothing useful
MAX_TILT_DEG = 60.0  # beyond, the top of the frame shows the horizon at the paper's geometry


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Intrinsics (fx, fy, cx, cy in pixels, or from the footprint ``footprint_w × footprint_h``
    metres seen at ``at_altitude``), distortion, mounting and rate."""

    width: int = 720
    height: int = 480
    footprint_w: float = 1.8  # the paper's footprint at its 1.2 m altitude
    footprint_h: float = 1.2
    at_altitude: float = 1.2
    fps: float = 15.0
    focal: tuple[float, float] | None = None  # (fx, fy): overrides the footprint's
    centre: tuple[float, float] | None = None  # (cx, cy): default the image's centre
    distortion: tuple[float, ...] = ()  # OpenCV's k1 k2 p1 p2 [k3 [k4 k5 k6]]
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m from the drone's position: forward, right, down
    tilt_deg: float = 0.0  # towards the nose from straight down

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ConfigError(f"camera size {self.width}×{self.height} is too small")
        for name in ("footprint_w", "footprint_h", "at_altitude", "fps"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ConfigError(f"camera.{name} must be positive, got {getattr(self, name)!r}")
        if self.focal is not None and not all(math.isfinite(f) and f > 0 for f in self.focal):
            raise ConfigError(f"camera.focal (fx, fy) must be positive pixels, got {self.focal!r}")
        if self.centre is not None and not all(math.isfinite(c) for c in self.centre):
            raise ConfigError(f"camera.centre (cx, cy) must be finite pixels, got {self.centre!r}")
        if len(self.distortion) not in (0, 4, 5, 8) or not all(math.isfinite(k) for k in self.distortion):
            raise ConfigError(f"camera.distortion takes 0, 4, 5 or 8 finite coefficients (k1 k2 p1 p2 k3 …), got {self.distortion!r}")
        if not all(math.isfinite(m) for m in self.mount):
            raise ConfigError(f"camera.mount (forward, right, down) must be finite metres, got {self.mount!r}")
        if not (math.isfinite(self.tilt_deg) and 0.0 <= self.tilt_deg <= MAX_TILT_DEG):
            raise ConfigError(f"camera.tilt_deg must lie in 0..{MAX_TILT_DEG:g} (towards the nose), got {self.tilt_deg!r}")

    @property
    def fx(self) -> float:
        return self.focal[0] if self.focal else self.width * self.at_altitude / self.footprint_w

    @property
    def fy(self) -> float:
        return self.focal[1] if self.focal else self.height * self.at_altitude / self.footprint_h

    @property
    def cx(self) -> float:
        return self.centre[0] if self.centre else (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return self.centre[1] if self.centre else (self.height - 1) / 2.0

    @property
    def matrix(self) -> np.ndarray:
        """The intrinsic matrix K, for cv2.solvePnP and friends."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        return np.array(self.distortion, dtype=float)


def read_calibration(path: str | Path, base: CameraConfig = CameraConfig()) -> CameraConfig:
    """``base`` with the size, K and distortion of an OpenCV calibration file (YAML or XML:
    ``image_width``, ``image_height``, ``camera_matrix``, ``distortion_coefficients``)."""
    if not Path(path).is_file():
        raise ConfigError(f"camera.calibration: no such file {str(path)!r}")
    store = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not store.isOpened():
            raise ConfigError(f"camera.calibration: {path} is not an OpenCV YAML or XML file")
        K = store.getNode("camera_matrix").mat()
        dist = store.getNode("distortion_coefficients").mat()
        w, h = store.getNode("image_width").real(), store.getNode("image_height").real()
    finally:
        store.release()
    if K is None or K.shape != (3, 3) or not w or not h:
        raise ConfigError(f"camera.calibration: {path} lacks camera_matrix (3×3), image_width or image_height")
    coefficients = () if dist is None else tuple(float(k) for k in dist.ravel())
    return replace(
        base, width=int(w), height=int(h), focal=(float(K[0, 0]), float(K[1, 1])), centre=(float(K[0, 2]), float(K[1, 2])),
        distortion=coefficients,
    )


def write_calibration(path: str | Path, config: CameraConfig, rms_px: float) -> None:
    """The calibration file ``read_calibration`` reads back (OpenCV's own keys)."""
    store = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    store.write("image_width", config.width)
    store.write("image_height", config.height)
    store.write("camera_matrix", config.matrix)
    store.write("distortion_coefficients", config.dist.reshape(1, -1) if config.distortion else np.zeros((1, 5)))
    store.write("rms_reprojection_error_px", rms_px)
    store.release()


def axes(heading_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (ENU) of "forward" and "right" for a heading (0 north, clockwise)."""
    h = math.radians(heading_deg)
    return np.array([math.sin(h), math.cos(h)]), np.array([math.cos(h), -math.sin(h)])


def above_ground(pose: Pose) -> bool:
    return all(math.isfinite(v) for v in pose) and pose[2] > MIN_ALTITUDE


class CameraModel:
    """The camera's geometry: ground ↔ pixel at a pose."""

    def __init__(self, config: CameraConfig = CameraConfig()) -> None:
        self.config = config
        self.K, self.dist = config.matrix, config.dist

    @staticmethod
    def _check(pose: Pose) -> None:
        if not above_ground(pose):
            raise ValueError(f"the camera needs the drone above the ground, pose {pose!r}")

    def placement(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """The camera's centre (ENU, 3) and rotation R (columns: its x right, y down, z optical axis, in ENU)."""
        self._check(pose)
        forward2, right2 = axes(pose[3])
        forward, right, down = np.append(forward2, 0.0), np.append(right2, 0.0), np.array([0.0, 0.0, -1.0])
        t = math.radians(self.config.tilt_deg)
        optical = math.cos(t) * down + math.sin(t) * forward
        image_down = math.sin(t) * down - math.cos(t) * forward
        m = self.config.mount
        centre = np.array([pose[0], pose[1], pose[2]]) + m[0] * forward + m[1] * right + m[2] * down
        return centre, np.stack([right, image_down, optical], axis=1)

    def homography(self, pose: Pose) -> np.ndarray:
        """H (3×3): ground (x, y, 1) → undistorted pixel, K [r1 r2 t] of the ground plane z = 0."""
        centre, R = self.placement(pose)
        Rt = R.T
        return self.K @ np.column_stack([Rt[:, 0], Rt[:, 1], -Rt @ centre])

    def pixel_to_ground(self, u: np.ndarray | float, v: np.ndarray | float, pose: Pose) -> np.ndarray:
        """The field point (…×2, metres) that pixel (u, v) shows from ``pose``; NaN above the horizon."""
        centre, R = self.placement(pose)
        uv = np.stack(np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float)), axis=-1)
        flat = uv.reshape(-1, 1, 2)
        normal = cv2.undistortPoints(flat, self.K, self.dist).reshape(-1, 2) if len(flat) else flat.reshape(0, 2)
        rays = np.column_stack([normal, np.ones(len(normal))]) @ R.T
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(rays[:, 2] < 0, -centre[2] / rays[:, 2], np.nan)  # only rays that reach the ground
        ground = centre[:2] + s[:, None] * rays[:, :2]
        return ground.reshape(uv.shape)

    def ground_to_pixel(self, points: np.ndarray, pose: Pose) -> np.ndarray:
        """Where field points (N×2, metres) appear in the image from ``pose`` (N×2: u, v); NaN behind the camera."""
        centre, R = self.placement(pose)
        p = np.atleast_2d(np.asarray(points, float))
        cam = (np.column_stack([p, np.zeros(len(p))]) - centre) @ R
        ahead = cam[:, 2] > 1e-9
        pixels = np.full((len(p), 2), np.nan)
        if ahead.any():
            projected, _ = cv2.projectPoints(cam[ahead].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.dist)
            pixels[ahead] = projected.reshape(-1, 2)
        return pixels

    def footprint(self, pose: Pose) -> np.ndarray:
        """The ground corners (4×2) the frame covers (NaN for a corner above the horizon)."""
        c = self.config
        u = np.array([-0.5, c.width - 0.5, c.width - 0.5, -0.5])
        v = np.array([-0.5, -0.5, c.height - 0.5, c.height - 0.5])
        return self.pixel_to_ground(u, v, pose)

    def metres_per_pixel(self, pose: Pose) -> float:
        """The ground size of a pixel at the image's centre: what a detector's sizes in metres become."""
        c = self.config
        ground = self.pixel_to_ground(np.array([c.cx, c.cx + 1.0, c.cx]), np.array([c.cy, c.cy, c.cy + 1.0]), pose)
        return float(math.sqrt(abs(np.cross(ground[1] - ground[0], ground[2] - ground[0]))))


class PoseHistory:
    """The drone's recent poses by time, so that a frame is placed where it was taken.

    ``at(t)`` interpolates between the two poses around ``t`` (heading the short way round);
    a time before the history, or more than ``max_gap`` after its newest pose, has no pose.
    Written by the control loop, read by the detector thread.
    """

    def __init__(self, seconds: float = 2.0, rate: float = 20.0, max_gap: float = 0.25) -> None:
        self._poses: deque[tuple[float, Pose]] = deque(maxlen=max(4, math.ceil(seconds * rate)))
        self.max_gap = max_gap
        self._lock = threading.Lock()

    def add(self, t: float, pose: Pose) -> None:
        with self._lock:
            if self._poses and t <= self._poses[-1][0]:
                return  # out of order: the history only moves forward
            self._poses.append((t, pose))

    def latest(self) -> Pose | None:
        with self._lock:
            return self._poses[-1][1] if self._poses else None

    def at(self, t: float) -> Pose | None:
        with self._lock:
            poses = list(self._poses)
        if not poses or t < poses[0][0] or t > poses[-1][0] + self.max_gap:
            return None
        times = [p[0] for p in poses]
        k = int(np.searchsorted(times, t, side="right"))
        if k >= len(poses):
            return poses[-1][1]
        (t0, a), (t1, b) = poses[k - 1], poses[k]
        w = (t - t0) / (t1 - t0)
        turn = (b[3] - a[3] + 180.0) % 360.0 - 180.0
        return (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]), a[2] + w * (b[2] - a[2]), (a[3] + w * turn) % 360.0)
