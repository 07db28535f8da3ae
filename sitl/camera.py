"""A simulated downward camera: what a nadir pinhole camera on a drone sees of the field.

The ground is a procedural texture (seeded) with objects on it at known field positions: ArUco
markers (DICT_4X4_50) and car-like boxes. The camera's geometry is ``gammawatch.camera``'s,
the one the companion's detector uses: over flat ground a nadir pinhole is an affine map, so a
frame is one ``cv2.warpAffine`` of the texture, and ``pixel_to_ground`` inverts it exactly.

``SimulatedCamera`` opens like any camera source (``read() -> (ok, frame)``, ``isOpened``,
``get``, ``release``, as ``cv2.VideoCapture``) and delivers frames at the camera rate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from gammawatch.camera import ARUCO_DICTIONARY, CameraConfig, CameraModel, Pose, above_ground, axes
from gammawatch.companion.camera import CaptureSource
from gammawatch.config import Deployment
from gammawatch.errors import ConfigError
from gammawatch.field import Field
from gammawatch.rate import RateLimiter

from .vehicles.clock import Clock, RealTimeClock
from .vehicles.layout import DEFAULT_FIELD


@dataclass(frozen=True, slots=True)
class GroundObject:
    """Something on the ground: an ArUco marker (``size`` its side) or a car (``size`` its length)."""

    x: float
    y: float
    kind: Literal["aruco", "car"] = "aruco"
    size: float = 0.2
    yaw_deg: float = 0.0  # the marker's top edge, or the car's nose, from north clockwise
    marker_id: int = 0
    colour: tuple[int, int, int] = (40, 40, 200)  # BGR of a car's body

    def __post_init__(self) -> None:
        if self.kind not in ("aruco", "car"):
            raise ConfigError(f"ground object kind must be 'aruco' or 'car', got {self.kind!r}")
        if not (math.isfinite(self.size) and self.size > 0):
            raise ConfigError(f"ground object size must be positive, got {self.size!r}")
        if self.kind == "aruco" and not 0 <= self.marker_id < 50:
            raise ConfigError(f"DICT_4X4_50 has markers 0..49, got {self.marker_id}")

    def corners(self) -> np.ndarray:
        """Ground corners (4×2): top-left, top-right, bottom-right, bottom-left, as ArUco orders them."""
        along = self.size / 2  # towards the marker's top, or the car's nose
        across = self.size / 2 if self.kind == "aruco" else self.size / 4  # a car is twice as long as wide
        up, right = axes(self.yaw_deg)
        c = np.array([self.x, self.y])
        return np.array(
            [c - across * right + along * up, c + across * right + along * up,
             c + across * right - along * up, c - across * right - along * up]
        )


@dataclass(frozen=True, slots=True)
class SceneConfig:
    field: Field = DEFAULT_FIELD
    objects: tuple[GroundObject, ...] = (GroundObject(0.5, 0.5),)
    px_per_m: float = 400.0  # the default camera sees 400 px/m at 1.2 m: no blur from the texture
    margin: float = 1.0  # ground drawn beyond the field, so a drone at the edge sees ground
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.px_per_m) and 20 <= self.px_per_m <= 2000):
            raise ConfigError(f"scene.px_per_m must lie in 20..2000, got {self.px_per_m!r}")
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ConfigError(f"scene.margin must be >= 0, got {self.margin!r}")


class Scene:
    """The ground texture with its objects, and the map from field metres to texture pixels."""

    def __init__(self, config: SceneConfig = SceneConfig()) -> None:
        self.config = config
        f, m = config.field, config.margin
        self.x0, self.y1 = f.x_min - m, f.y_max + m
        width = round((f.x_max - f.x_min + 2 * m) * config.px_per_m)
        height = round((f.y_max - f.y_min + 2 * m) * config.px_per_m)
        self.texture = self._ground(width, height, np.random.default_rng(config.seed))
        for obj in config.objects:
            self._draw(obj)

    def to_texture(self, points: np.ndarray) -> np.ndarray:
        """Field points (N×2, metres) to texture pixel coordinates (N×2: column, row)."""
        p = np.atleast_2d(points)
        s = self.config.px_per_m
        return np.stack([(p[:, 0] - self.x0) * s - 0.5, (self.y1 - p[:, 1]) * s - 0.5], axis=1)

    @staticmethod
    def _ground(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
        # grass-like: coarse light and dark patches, a little colour, fine grain; all seeded
        coarse = rng.standard_normal((max(2, height // 40), max(2, width // 40), 3), dtype=np.float32)
        patches = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
        grain = rng.standard_normal((height, width, 1), dtype=np.float32)
        base = np.array([70, 120, 85], dtype=np.float32)  # BGR
        ground = base + 18.0 * patches[..., :1] + 5.0 * patches + 8.0 * grain
        return np.clip(ground, 0, 255).astype(np.uint8)

    def render(self, model: CameraModel, pose: Pose) -> np.ndarray:
        """The frame (BGR) ``model`` sees from ``pose``: the texture warped by the pixel → texture affine map."""
        c = model.config
        image = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
        ground = model.pixel_to_ground(image[:, 0], image[:, 1], pose)
        texture = self.to_texture(ground)
        affine = cv2.getAffineTransform(image.astype(np.float32), texture.astype(np.float32))
        return cv2.warpAffine(
            self.texture, affine, (c.width, c.height),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=(128, 128, 128),
        )

    def _draw(self, obj: GroundObject) -> None:
        if obj.kind == "aruco":
            self._paste_marker(obj)
        else:
            self._draw_car(obj)

    def _fill(self, ground_corners: np.ndarray, colour: tuple[int, int, int]) -> None:
        pts = np.round(self.to_texture(ground_corners) * 16).astype(np.int32)
        cv2.fillConvexPoly(self.texture, pts, colour, lineType=cv2.LINE_AA, shift=4)

    def _paste_marker(self, obj: GroundObject) -> None:
        # a white quiet zone of one cell around the marker, as printed markers have
        quiet = GroundObject(obj.x, obj.y, size=obj.size * 8 / 6, yaw_deg=obj.yaw_deg)
        self._fill(quiet.corners(), (255, 255, 255))
        cells = 6  # 4×4 bits and the black border
        side = cells * 32
        marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY), obj.marker_id, side)
        src = np.array([[-0.5, -0.5], [side - 0.5, -0.5], [side - 0.5, side - 0.5], [-0.5, side - 0.5]], np.float32)
        dst = self.to_texture(obj.corners()).astype(np.float32)
        h, w = self.texture.shape[:2]
        warp = cv2.getPerspectiveTransform(src, dst)
        image = cv2.warpPerspective(cv2.cvtColor(marker, cv2.COLOR_GRAY2BGR), warp, (w, h), flags=cv2.INTER_AREA)
        mask = cv2.warpPerspective(np.full((side, side), 255, np.uint8), warp, (w, h), flags=cv2.INTER_AREA)
        alpha = mask[..., None].astype(np.float32) / 255.0
        self.texture[:] = (alpha * image + (1 - alpha) * self.texture).astype(np.uint8)

    def _draw_car(self, obj: GroundObject) -> None:
        self._fill(obj.corners(), obj.colour)
        cabin = GroundObject(obj.x, obj.y, kind="car", size=obj.size * 0.45, yaw_deg=obj.yaw_deg)
        self._fill(cabin.corners(), (40, 40, 40))


class SimulatedCamera:
    """A camera source on a simulated drone: ``read()`` returns the next frame at the camera rate.

    ``pose`` is called for every frame (e.g. ``server.vehicles[k].pose``); it returns None when
    the pose is unknown, and then ``read()`` fails like a camera with no frame.
    """

    def __init__(
        self,
        scene: Scene,
        pose: Callable[[], Pose | None],
        config: CameraConfig = CameraConfig(),
        clock: Clock | None = None,
    ) -> None:
        self.scene = scene
        self.model = CameraModel(config)
        self._pose = pose
        self._limiter = RateLimiter(config.fps, clock or RealTimeClock())
        self._open = True
        self.last_pose: Pose | None = None

    def isOpened(self) -> bool:  # the cv2.VideoCapture spelling
        return self._open

    def read(self) -> tuple[bool, np.ndarray | None]:
        if not self._open:
            return False, None
        self._limiter.sleep()
        pose = self._pose()
        if pose is None or not above_ground(pose):
            return False, None
        self.last_pose = pose
        return True, self.scene.render(self.model, pose)

    def get(self, prop: int) -> float:
        c = self.model.config
        return {cv2.CAP_PROP_FPS: c.fps, cv2.CAP_PROP_FRAME_WIDTH: c.width, cv2.CAP_PROP_FRAME_HEIGHT: c.height}.get(
            prop, 0.0
        )

    def pixel_to_ground(self, u: float, v: float) -> np.ndarray:
        """Where pixel (u, v) of the last frame lies in the field."""
        if self.last_pose is None:
            raise RuntimeError("no frame read yet")
        return self.model.pixel_to_ground(u, v, self.last_pose)

    def release(self) -> None:
        self._open = False


def open_simulated(cfg: Deployment, pose: Callable[[], Pose | None], camera: CameraConfig) -> CaptureSource:
    """The ``"sim"`` camera source (entry point ``gammawatch.cameras``): the ``[sim]`` scene
    drawn from the drone's own telemetry pose."""
    objects = tuple(
        GroundObject(o.x, o.y, kind=o.kind, size=o.size, yaw_deg=o.yaw_deg, marker_id=o.id) for o in cfg.sim.objects
    )
    scene = Scene(SceneConfig(field=cfg.field.grid(), objects=objects, seed=cfg.sim.seed))
    sim = SimulatedCamera(scene, pose, camera)
    # the frame is rendered from the pose of its own read: the one to detect with
    return CaptureSource(sim, lambda: sim.last_pose)
