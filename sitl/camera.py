"""A simulated camera: what the configured camera on a drone sees of the field.

The ground is a procedural texture (seeded) with objects on it at known field positions, one of
each kind a detector looks for: ArUco markers (DICT_4X4_50), AprilTags (36h11), coloured
patches (a hi-vis vest), a reference picture lying flat (the paper's picture of a car), and
car-like boxes; ``clutter`` scatters things that are none of them (shapes of other colours,
checkers, scribbles). The camera's geometry is ``gammawatch.camera``'s, the one the detectors
use: each pixel of the (distorted) frame looks up the ground it shows through the same
intrinsics, distortion, mounting, tilt and heading, so the renderer and the detectors can
never disagree.

``SimulatedCamera`` opens like any camera source (``read() -> (ok, frame)``, ``isOpened``,
``get``, ``release``, as ``cv2.VideoCapture``) and delivers frames at the camera rate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from gammawatch.camera import APRILTAG_DICTIONARY, ARUCO_DICTIONARY, CameraConfig, CameraModel, Pose, above_ground, axes
from gammawatch.companion.camera import CaptureSource
from gammawatch.config import MARKER_IDS, Deployment
from gammawatch.errors import ConfigError
from gammawatch.field import Field
from gammawatch.rate import RateLimiter

from .vehicles.clock import Clock, RealTimeClock
from .vehicles.layout import DEFAULT_FIELD

Kind = Literal["aruco", "apriltag", "colour", "picture", "car"]
DICTIONARIES = {"aruco": ARUCO_DICTIONARY, "apriltag": APRILTAG_DICTIONARY}
# the shape of each kind: across/along of its half-size (a marker is square, a picture's
# width is ``size`` and its height the picture's own aspect, a vest and a car twice as long as wide)
ASPECT = {"aruco": 1.0, "apriltag": 1.0, "colour": 0.5, "car": 0.5}


@dataclass(frozen=True, slots=True)
class GroundObject:
    """Something on the ground at (x, y): see the module's docstring for the kinds and ``size``."""

    x: float
    y: float
    kind: Kind = "aruco"
    size: float = 0.2
    yaw_deg: float = 0.0  # the marker's top edge, the picture's top, the car's nose, from north clockwise
    marker_id: int = 0
    colour: tuple[int, int, int] = (40, 40, 200)  # BGR of a patch or a car's body
    picture: np.ndarray | None = field(default=None, compare=False, repr=False)  # BGR, of a "picture"

    def __post_init__(self) -> None:
        if self.kind not in ("aruco", "apriltag", "colour", "picture", "car"):
            raise ConfigError(f"ground object kind must be aruco, apriltag, colour, picture or car, got {self.kind!r}")
        if not (math.isfinite(self.size) and self.size > 0):
            raise ConfigError(f"ground object size must be positive, got {self.size!r}")
        if self.kind in MARKER_IDS and not 0 <= self.marker_id < MARKER_IDS[self.kind]:
            raise ConfigError(f"the {self.kind} dictionary has markers 0..{MARKER_IDS[self.kind] - 1}, got {self.marker_id}")
        if self.kind == "picture" and (self.picture is None or self.picture.ndim != 3):
            raise ConfigError("a picture ground object needs its picture (a BGR image)")

    def corners(self) -> np.ndarray:
        """Ground corners (4×2): top-left, top-right, bottom-right, bottom-left, as ArUco orders them."""
        if self.kind == "picture":
            assert self.picture is not None
            along = self.size / 2 * self.picture.shape[0] / self.picture.shape[1]
        else:
            along = self.size / 2  # towards the marker's top, or the car's nose
        across = self.size / 2 if self.kind == "picture" else along * ASPECT[self.kind]
        up, right = axes(self.yaw_deg)
        c = np.array([self.x, self.y])
        return np.array(
            [c - across * right + along * up, c + across * right + along * up,
             c + across * right - along * up, c - across * right - along * up]
        )


def car_picture(seed: int = 0, width: int = 480) -> np.ndarray:
    """A picture of a car seen from above (BGR, 2:1), seeded: the reference picture of the demo.

    Edges and corners everywhere (windows, wheels, a number plate, stripes, a speckled paint
    job), so that ORB finds features on it at the size a drone sees it.
    """
    rng = np.random.default_rng(seed)
    h, w = width // 2, width
    img = np.full((h, w, 3), (200, 200, 205), np.uint8)
    body = (int(rng.integers(20, 90)), int(rng.integers(20, 90)), int(rng.integers(150, 230)))
    cv2.rectangle(img, (int(0.04 * w), int(0.12 * h)), (int(0.96 * w), int(0.88 * h)), body, -1)
    speckle = rng.integers(-40, 40, (h, w, 1))
    img = np.clip(img.astype(np.int16) + speckle * (img != 200).any(axis=2, keepdims=True), 0, 255).astype(np.uint8)
    for x0, x1 in ((0.22, 0.38), (0.62, 0.78)):  # front and rear windows
        cv2.rectangle(img, (int(x0 * w), int(0.2 * h)), (int(x1 * w), int(0.8 * h)), (60, 40, 30), -1)
        cv2.line(img, (int((x0 + x1) / 2 * w), int(0.2 * h)), (int((x0 + x1) / 2 * w), int(0.8 * h)), (220, 220, 220), 3)
    for cx in (0.15, 0.85):  # wheels stick out
        for cy in (0.1, 0.9):
            cv2.ellipse(img, (int(cx * w), int(cy * h)), (int(0.07 * w), int(0.05 * h)), 0, 0, 360, (20, 20, 20), -1)
    cv2.rectangle(img, (int(0.9 * w), int(0.35 * h)), (int(0.99 * w), int(0.65 * h)), (240, 240, 240), -1)
    cv2.putText(img, "GW 14", (int(0.905 * w), int(0.54 * h)), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * w / 480, (0, 0, 0), 2)
    for k in range(12):  # racing stripes
        cv2.line(img, (int(0.4 * w), int((0.2 + k * 0.05) * h)), (int(0.6 * w), int((0.2 + k * 0.05) * h)),
                 (255, 255, 255) if k % 2 else (0, 0, 0), 2)
    for _ in range(60):  # a livery of stickers: corners at every scale a drone sees the picture at
        p = (int(rng.uniform(0.05 * w, 0.95 * w)), int(rng.uniform(0.15 * h, 0.85 * h)))
        size = int(rng.integers(6, 24))
        colour = tuple(int(c) for c in rng.integers(0, 255, 3))
        if rng.random() < 0.5:
            cv2.rectangle(img, p, (p[0] + size, p[1] + int(rng.integers(4, 20))), colour, -1)
        else:
            cv2.fillConvexPoly(img, np.array([p, (p[0] + size, p[1]), (p[0], p[1] + size)], np.int32), colour)
    return img


@dataclass(frozen=True, slots=True)
class SceneConfig:
    field: Field = DEFAULT_FIELD
    objects: tuple[GroundObject, ...] = (GroundObject(0.5, 0.5),)
    px_per_m: float = 400.0  # the default camera sees 400 px/m at 1.2 m: no blur from the texture
    margin: float = 1.0  # ground drawn beyond the field, so a drone at the edge sees ground
    seed: int = 0
    clutter: int = 0  # things per m² that no detector looks for

    def __post_init__(self) -> None:
        if not (math.isfinite(self.px_per_m) and 20 <= self.px_per_m <= 2000):
            raise ConfigError(f"scene.px_per_m must lie in 20..2000, got {self.px_per_m!r}")
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ConfigError(f"scene.margin must be >= 0, got {self.margin!r}")
        if self.clutter < 0:
            raise ConfigError(f"scene.clutter must be >= 0, got {self.clutter!r}")


class Scene:
    """The ground texture with its objects, and the map from field metres to texture pixels."""

    def __init__(self, config: SceneConfig = SceneConfig()) -> None:
        self.config = config
        f, m = config.field, config.margin
        self.x0, self.y1 = f.x_min - m, f.y_max + m
        width = round((f.x_max - f.x_min + 2 * m) * config.px_per_m)
        height = round((f.y_max - f.y_min + 2 * m) * config.px_per_m)
        rng = np.random.default_rng(config.seed)
        self.texture = self._ground(width, height, rng)
        self._clutter(round(config.clutter * (width * height) / config.px_per_m**2), rng)
        for obj in config.objects:
            self._draw(obj)
        self._grids: dict[CameraConfig, np.ndarray] = {}

    @property
    def to_texture_matrix(self) -> np.ndarray:
        """3×3: field (x, y, 1) → texture (column, row, 1)."""
        s = self.config.px_per_m
        return np.array([[s, 0.0, -self.x0 * s - 0.5], [0.0, -s, self.y1 * s - 0.5], [0.0, 0.0, 1.0]])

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

    def _clutter(self, n: int, rng: np.random.Generator) -> None:
        """``n`` distractors: blobs of colours outside the warm hues a vest has (H 0..35 of 180),
        black-and-white checkers that are no marker, and scribbles; each 3–25 cm."""
        h, w = self.texture.shape[:2]
        s = self.config.px_per_m
        for _ in range(n):
            centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            size = int(rng.uniform(0.03, 0.25) * s)
            hue = int(rng.integers(45, 170))
            hsv = np.array([[[hue, rng.integers(40, 255), rng.integers(40, 255)]]], np.uint8)
            colour = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
            bgr = tuple(int(c) for c in colour)
            shape = rng.integers(0, 4)
            if shape == 0:
                cv2.circle(self.texture, centre, size // 2, bgr, -1, cv2.LINE_AA)
            elif shape == 1:
                box = ((float(centre[0]), float(centre[1])), (float(size), float(size) * rng.uniform(0.3, 1)), float(rng.uniform(0, 180)))
                cv2.fillConvexPoly(self.texture, cv2.boxPoints(box).astype(np.int32), bgr, cv2.LINE_AA)
            elif shape == 2:  # a checker: square black and white cells, like a marker but none
                cells = int(rng.integers(2, 5))
                cell = max(2, size // cells)
                board = (np.indices((cells, cells)).sum(axis=0) % 2 * 255).astype(np.uint8)
                board = cv2.resize(board, (cell * cells, cell * cells), interpolation=cv2.INTER_NEAREST)
                y0, x0 = max(0, centre[1] - board.shape[0] // 2), max(0, centre[0] - board.shape[1] // 2)
                patch = self.texture[y0:y0 + board.shape[0], x0:x0 + board.shape[1]]
                patch[:] = board[:patch.shape[0], :patch.shape[1], None]
            else:
                points = (np.array(centre) + rng.normal(0, size / 2, (6, 2))).astype(np.int32)
                cv2.polylines(self.texture, [points], False, bgr, int(rng.integers(1, 4)), cv2.LINE_AA)

    def _grid(self, config: CameraConfig) -> np.ndarray:
        """The undistorted pixel each frame pixel shows (H×W×2), once per camera: with no
        distortion the frame's own pixel grid."""
        if config not in self._grids:
            u, v = np.meshgrid(np.arange(config.width, dtype=np.float32), np.arange(config.height, dtype=np.float32))
            grid = np.stack([u, v], axis=-1)
            if config.distortion:
                K = config.matrix
                grid = np.asarray(cv2.undistortPoints(grid.reshape(-1, 1, 2), K, config.dist, P=K), np.float32)
            self._grids[config] = grid.reshape(config.height, config.width, 2)
        return self._grids[config]

    def render(self, model: CameraModel, pose: Pose) -> np.ndarray:
        """The frame (BGR) ``model`` sees from ``pose``: each pixel looks up the texture point it shows
        (undistort, the ground homography's inverse, the texture's map); above the horizon is grey."""
        c = model.config
        to_texture = self.to_texture_matrix @ np.linalg.inv(model.homography(pose))
        if not c.distortion:  # one warp with the same map
            return cv2.warpPerspective(
                self.texture, to_texture, (c.width, c.height),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=(128, 128, 128),
            )
        maps = cv2.perspectiveTransform(self._grid(c).reshape(-1, 1, 2), to_texture).reshape(c.height, c.width, 2)
        return cv2.remap(self.texture, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(128, 128, 128))

    def _draw(self, obj: GroundObject) -> None:
        if obj.kind in DICTIONARIES:
            self._paste_marker(obj)
        elif obj.kind == "picture":
            assert obj.picture is not None
            self._paste(obj.picture, obj.corners())
        elif obj.kind == "colour":
            self._fill(obj.corners(), obj.colour)
        else:
            self._draw_car(obj)

    def _fill(self, ground_corners: np.ndarray, colour: tuple[int, int, int]) -> None:
        pts = np.round(self.to_texture(ground_corners) * 16).astype(np.int32)
        cv2.fillConvexPoly(self.texture, pts, colour, lineType=cv2.LINE_AA, shift=4)

    def _paste_marker(self, obj: GroundObject) -> None:
        # a white quiet zone of one cell around the marker, as printed markers have
        cells = 6 if obj.kind == "aruco" else 8  # the bits and the black border: 4×4 + 2, 6×6 + 2
        quiet = GroundObject(obj.x, obj.y, size=obj.size * (cells + 2) / cells, yaw_deg=obj.yaw_deg)
        self._fill(quiet.corners(), (255, 255, 255))
        side = cells * 32
        marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(DICTIONARIES[obj.kind]), obj.marker_id, side)
        self._paste(cv2.cvtColor(marker, cv2.COLOR_GRAY2BGR), obj.corners())

    def _paste(self, image: np.ndarray, ground_corners: np.ndarray) -> None:
        """``image`` laid on the ground with its corners (TL, TR, BR, BL) at ``ground_corners``."""
        h, w = image.shape[:2]
        src = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]], np.float32)
        dst = self.to_texture(ground_corners).astype(np.float32)
        th, tw = self.texture.shape[:2]
        warp = cv2.getPerspectiveTransform(src, dst)
        laid = cv2.warpPerspective(image, warp, (tw, th), flags=cv2.INTER_AREA)
        mask = cv2.warpPerspective(np.full((h, w), 255, np.uint8), warp, (tw, th), flags=cv2.INTER_AREA)
        alpha = mask[..., None].astype(np.float32) / 255.0
        self.texture[:] = (alpha * laid + (1 - alpha) * self.texture).astype(np.uint8)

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


def ground_objects(cfg: Deployment) -> tuple[GroundObject, ...]:
    """The ``[[sim.objects]]`` of a deployment, as the scene draws them (pictures read from their files)."""

    def picture(path: str | None) -> np.ndarray | None:
        if path is None:
            return None
        image = cv2.imread(path, cv2.IMREAD_COLOR)
        if image is None:
            raise ConfigError(f"sim.objects: {path} is not a picture OpenCV reads")
        return image

    return tuple(
        GroundObject(
            o.x, o.y, kind=o.kind, size=o.size, yaw_deg=o.yaw_deg, marker_id=o.id, colour=o.colour[::-1],
            picture=picture(o.picture),
        )
        for o in cfg.sim.objects
    )


def open_simulated(cfg: Deployment, pose: Callable[[], Pose | None], camera: CameraConfig) -> CaptureSource:
    """The ``"sim"`` camera source (entry point ``gammawatch.cameras``): the ``[sim]`` scene
    drawn from the drone's own telemetry pose, through the drone's configured camera."""
    scene = Scene(SceneConfig(field=cfg.field.grid(), objects=ground_objects(cfg), seed=cfg.sim.seed))
    sim = SimulatedCamera(scene, pose, camera)
    # the frame is rendered from the pose of its own read: the one to detect with
    return CaptureSource(sim, lambda _t: sim.last_pose)
