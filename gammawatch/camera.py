"""The nadir pinhole camera's geometry, shared by the simulated camera and the detector.

A gimbal keeps the camera level and looking straight down from the drone's pose
``(x, y, altitude, heading)``: image right is the drone's right, image up its nose. Over flat
ground that is an affine map between pixels and field metres, so ``pixel_to_ground`` inverts
``ground_to_pixel`` exactly; the renderer draws frames with it and the detector reads object
positions back with it, so the two can never disagree. Pixel coordinates follow OpenCV: pixel
(u, v) is centred on integer u, v. Markers are ArUco DICT_4X4_50 on both sides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .errors import ConfigError

Pose = tuple[float, float, float, float]  # x, y (ENU m), altitude (m), heading (deg, 0 north, clockwise)
ARUCO_DICTIONARY = cv2.aruco.DICT_4X4_50
MIN_ALTITUDE = 0.05  # m: below this the camera sees nothing useful


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Intrinsics from the footprint: ``footprint_w × footprint_h`` metres seen at ``at_altitude``."""

    width: int = 720
    height: int = 480
    footprint_w: float = 1.8  # the paper's footprint at its 1.2 m altitude
    footprint_h: float = 1.2
    at_altitude: float = 1.2
    fps: float = 15.0

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ConfigError(f"camera size {self.width}×{self.height} is too small")
        for name in ("footprint_w", "footprint_h", "at_altitude", "fps"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ConfigError(f"camera.{name} must be positive, got {getattr(self, name)!r}")

    @property
    def fx(self) -> float:
        return self.width * self.at_altitude / self.footprint_w

    @property
    def fy(self) -> float:
        return self.height * self.at_altitude / self.footprint_h

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0

    @property
    def matrix(self) -> np.ndarray:
        """The intrinsic matrix K, for cv2.solvePnP and friends."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def axes(heading_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (ENU) of "forward" and "right" for a heading (0 north, clockwise)."""
    h = math.radians(heading_deg)
    return np.array([math.sin(h), math.cos(h)]), np.array([math.cos(h), -math.sin(h)])


def above_ground(pose: Pose) -> bool:
    return math.isfinite(pose[2]) and pose[2] > MIN_ALTITUDE


class CameraModel:
    """The nadir pinhole's geometry: ground ↔ pixel at a pose."""

    def __init__(self, config: CameraConfig = CameraConfig()) -> None:
        self.config = config

    @staticmethod
    def _check(pose: Pose) -> None:
        if not above_ground(pose):
            raise ValueError(f"a nadir camera needs the drone above the ground, altitude {pose[2]!r}")

    def pixel_to_ground(self, u: np.ndarray | float, v: np.ndarray | float, pose: Pose) -> np.ndarray:
        """The field point (…×2, metres) that pixel (u, v) shows from ``pose``."""
        self._check(pose)
        c = self.config
        x, y, altitude, heading = pose
        forward, right = axes(heading)
        a = altitude * (np.asarray(u, float) - c.cx) / c.fx
        b = -altitude * (np.asarray(v, float) - c.cy) / c.fy
        return np.stack([x + a * right[0] + b * forward[0], y + a * right[1] + b * forward[1]], axis=-1)

    def ground_to_pixel(self, points: np.ndarray, pose: Pose) -> np.ndarray:
        """Where field points (N×2, metres) appear in the image from ``pose`` (N×2: u, v)."""
        self._check(pose)
        c = self.config
        x, y, altitude, heading = pose
        forward, right = axes(heading)
        d = np.atleast_2d(points) - np.array([x, y])
        u = c.cx + c.fx * (d @ right) / altitude
        v = c.cy - c.fy * (d @ forward) / altitude
        return np.stack([u, v], axis=1)

    def footprint(self, pose: Pose) -> np.ndarray:
        """The ground corners (4×2) the frame covers."""
        c = self.config
        u = np.array([-0.5, c.width - 0.5, c.width - 0.5, -0.5])
        v = np.array([-0.5, -0.5, c.height - 0.5, c.height - 0.5])
        return self.pixel_to_ground(u, v, pose)
