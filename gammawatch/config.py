"""The typed deployment config: one TOML file per deployment, decoded into frozen Structs.

``load(path)`` decodes and validates the whole file at start-up; an unknown key, a value
of the wrong type or an inconsistent value raises ``ConfigError`` naming the key (for
example ``... - at `$.field.res```). Every key has a default: ``Deployment()`` is the
demo (the paper's experiment: its 3.3 m × 2.6 m field, three drones, Table 1), which
``deploy/demo.toml`` spells out. Sections build the shared model's objects:
``field.grid()`` → ``Field``, ``search.params()`` → ``SearchParams``, ``controller.qp()``
→ ``QpParams``.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import msgspec
import numpy as np

from .camera import CameraConfig, read_calibration
from .controller import QpParams
from .errors import ConfigError
from .field import Field
from .params import Rates, SearchParams
from .protocol.keys import require_chunk
from .protocol.messages import MAX_DRONES
from .protocol.ordering import SenderOrder, StationFollow
from .protocol.validation import Limits

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

_STRUCT = {"frozen": True, "forbid_unknown_fields": True, "kw_only": True}

# Tunables are typed with their bounds: msgspec refuses a value outside them at decoding,
# naming the key (NaN and infinities fail every bound).
Seconds = Annotated[float, msgspec.Meta(gt=0.0, le=86400.0)]
Hz = Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)]
Metres = Annotated[float, msgspec.Meta(gt=0.0, le=10000.0)]
Share = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


def _positive(section: str, **values: float) -> None:
    for name, value in values.items():
        if not (value > 0 and math.isfinite(value)):
            raise ConfigError(f"{section}.{name} must be a positive number, got {value!r}")


class Origin(msgspec.Struct, **_STRUCT):
    """Geodetic position of the local frame's origin (WGS84; alt in metres)."""

    lat: float = 35.6046
    lon: float = 139.6837
    alt: float = 0.0

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat <= 90.0 and -180.0 <= self.lon <= 180.0 and math.isfinite(self.alt)):
            raise ConfigError(f"field.origin ({self.lat}, {self.lon}, {self.alt}) is not a geodetic position")


class FieldSection(msgspec.Struct, **_STRUCT):
    # the paper's experiment: a 3.3 m × 2.6 m floor (Section 6, Table 1)
    x_min: float = -1.65
    x_max: float = 1.65
    y_min: float = -1.3
    y_max: float = 1.3
    res: float = 0.02
    origin: Origin = Origin()
    # m: a drone this far outside Q is still believed, avoided by the others and counted as a
    # breach (a lagging vehicle overshoots the fence, GPS wanders); beyond, its position is
    # implausible (another field, a bad fix) and its states are refused
    outside_slack: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)] = 0.5

    def __post_init__(self) -> None:
        self.grid()

    def grid(self) -> Field:
        return Field(self.x_min, self.x_max, self.y_min, self.y_max, self.res)


# The sections of the shared model's parameters have the fields and defaults of the dataclass
# they build, so that the model stays the one source of its defaults and checks: decoding builds
# the model, and a bad value fails at start-up with the model's message and the key's path.
_RATES, _SEARCH, _QP = Rates(), SearchParams(), QpParams()


def _values(model: type[DataclassInstance], section: msgspec.Struct) -> dict[str, Any]:
    """The section's value of every field of ``model`` (the default section, built at import,
    fails there if it lacks one)."""
    return {f.name: getattr(section, f.name) for f in dataclasses.fields(model)}


class RatesSection(msgspec.Struct, **_STRUCT):
    decay: float = _RATES.decay
    growth: float = _RATES.growth

    def __post_init__(self) -> None:
        self.rates()

    def rates(self) -> Rates:
        return Rates(**_values(Rates, self))


class SearchSection(msgspec.Struct, **_STRUCT):
    R: float = _SEARCH.R
    b: float = _SEARCH.b
    gamma: float = _SEARCH.gamma
    k: float = _SEARCH.k
    rates: RatesSection = RatesSection()

    def __post_init__(self) -> None:
        self.params()

    def params(self) -> SearchParams:
        return SearchParams(**(_values(SearchParams, self) | {"rates": self.rates.rates()}))


class ControllerSection(msgspec.Struct, **_STRUCT):
    """Every ``QpParams`` field (eq. 17's ε's, u_max, the d's, gains, β's, fence margin), plus
    ``E_max``, the charge at which Algorithm 1 takes off again."""

    eps_lambda: float = _QP.eps_lambda
    eps_mu: float = _QP.eps_mu
    eps_nu: float = _QP.eps_nu
    u_max: float | None = _QP.u_max
    d_sur: float = _QP.d_sur
    d_avd: float = _QP.d_avd
    avoid_margin: float = _QP.avoid_margin
    d_chg: float = _QP.d_chg
    k_chg: float = _QP.k_chg
    K_chg: float = _QP.K_chg
    E_min: float = _QP.E_min
    energy_margin_s: float = _QP.energy_margin_s
    beta_sur: float = _QP.beta_sur
    beta_avd: float = _QP.beta_avd
    beta_chg: float = _QP.beta_chg
    beta_fence: float = _QP.beta_fence
    fence_margin: float = _QP.fence_margin
    fence_error_margin: bool = _QP.fence_error_margin
    max_neighbours: int = _QP.max_neighbours
    avoidance: bool = _QP.avoidance
    energy: bool = _QP.energy
    fence: bool = _QP.fence
    search_share: float = _QP.search_share
    surveillance_gain: float = _QP.surveillance_gain
    home_gain: float = _QP.home_gain
    give_way: bool = _QP.give_way
    give_way_beyond: float = _QP.give_way_beyond
    give_way_ahead: float = _QP.give_way_ahead
    credit_receding: bool = _QP.credit_receding
    E_max: float = 4000.0
    # the search row certifies γ + this: the continuous-time guarantee held at a fixed
    # rate rides just under γ without it (docs/paper-simulation.md: 34 % of steps at γ − 0.03)
    certify_margin: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.2

    def __post_init__(self) -> None:
        qp = self.qp()
        if not (self.E_max > qp.E_min):
            raise ConfigError(f"controller.E_max ({self.E_max}) must exceed controller.E_min ({qp.E_min})")

    def qp(self) -> QpParams:
        return QpParams(**_values(QpParams, self))


_CAM = CameraConfig()
Pixels = Annotated[int, msgspec.Meta(ge=16, le=8192)]
Byte = Annotated[int, msgspec.Meta(ge=0, le=255)]
Hsv = tuple[Byte, Byte, Byte]


class CameraSection(msgspec.Struct, **_STRUCT):
    """A drone's camera (``gammawatch.camera``): size and rate; intrinsics from the footprint, given
    outright (``focal``, ``centre``, ``distortion``) or read from an OpenCV calibration file
    (``python -m gammawatch.companion calibrate`` writes one; its size, K and distortion win);
    the mounting offset and the tilt towards the nose; how long a frame takes from exposure to read."""

    width: Pixels = _CAM.width
    height: Pixels = _CAM.height
    fps: Hz = _CAM.fps
    footprint_w: Metres = _CAM.footprint_w
    footprint_h: Metres = _CAM.footprint_h
    at_altitude: Metres = _CAM.at_altitude
    focal: tuple[float, float] | None = None  # (fx, fy) pixels
    centre: tuple[float, float] | None = None  # (cx, cy) pixels
    distortion: tuple[float, ...] = ()  # k1 k2 p1 p2 [k3 [k4 k5 k6]]
    calibration: str | None = None
    mount: tuple[float, float, float] = _CAM.mount  # m: forward, right, down of the drone's position
    tilt_deg: float = _CAM.tilt_deg
    # s from exposure to read: the frame is placed with the pose this long before its read
    latency_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0

    def __post_init__(self) -> None:
        if self.calibration is not None and (self.focal or self.centre or self.distortion):
            raise ConfigError("camera_model: give calibration or focal/centre/distortion, not both")
        self.model()

    def model(self) -> CameraConfig:
        given = CameraConfig(**_values(CameraConfig, self))
        return given if self.calibration is None else read_calibration(self.calibration, given)


class DetectorBase(msgspec.Struct, tag_field="kind", **_STRUCT):
    """What every detector takes: the confidence a sighting needs (None: surveillance.min_confidence)
    and the debounce, ``confirm_k`` of the last ``confirm_m`` frames before an object counts as in
    view, and as many frames without it before it no longer does."""

    min_confidence: Share | None = None
    confirm_k: Annotated[int, msgspec.Meta(ge=1, le=100)] = 3
    confirm_m: Annotated[int, msgspec.Meta(ge=1, le=100)] = 5

    def __post_init__(self) -> None:
        if self.confirm_k > self.confirm_m:
            raise ConfigError(f"detector.confirm_k ({self.confirm_k}) must not exceed detector.confirm_m ({self.confirm_m})")


class MarkerSection(DetectorBase):
    """A printed-marker detector. The frame is searched for markers shrunk by ``search_scale`` and
    each marker's corners are then refined in the full frame: at 2 a quarter of the pixels are
    searched (4× less work, the corners within 0.15 px of a full-size search on the simulated
    camera's frames at 0.8–1.6 m), but a marker must span twice the pixels to be found."""

    search_scale: Annotated[int, msgspec.Meta(ge=1, le=4)] = 2


class ArucoSection(MarkerSection, tag="aruco"):
    """ArUco markers of DICT_4X4_50; each is called ``aruco-<id>``."""


class AprilTagSection(MarkerSection, tag="apriltag"):
    """AprilTags of the 36h11 family (OpenCV's aruco module); each is called ``apriltag-<id>``."""


class NamedSection(DetectorBase):
    """A detector of one object, which every drone calls ``object``."""

    object: str = "object"

    def __post_init__(self) -> None:
        super().__post_init__()
        require_chunk("detector.object", self.object)


class ColourSection(NamedSection, tag="colour"):
    """A blob of colour between two HSV corners (OpenCV's H 0..179), of a size on the ground."""

    object: str = "colour"
    hsv_low: Hsv = (5, 150, 150)  # hi-vis orange
    hsv_high: Hsv = (22, 255, 255)
    min_area_m2: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 0.01
    max_area_m2: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        if not all(lo <= hi for lo, hi in zip(self.hsv_low, self.hsv_high, strict=True)) or self.hsv_high[0] > 179:
            raise ConfigError(f"detector.hsv_low {self.hsv_low} must lie below hsv_high {self.hsv_high} (H ≤ 179)")
        if self.min_area_m2 >= self.max_area_m2:
            raise ConfigError(f"detector.min_area_m2 ({self.min_area_m2:g}) must be below max_area_m2 ({self.max_area_m2:g})")


class TemplateSection(NamedSection, tag="template"):
    """A reference picture (a photo of the target lying flat) matched by ORB features and a homography."""

    object: str = "picture"
    picture: str = ""
    min_matches: Annotated[int, msgspec.Meta(ge=4, le=10000)] = 15  # RANSAC inliers
    features: Annotated[int, msgspec.Meta(ge=100, le=100000)] = 1500  # ORB features per frame

    def __post_init__(self) -> None:
        super().__post_init__()
        if not Path(self.picture).is_file():
            raise ConfigError(f"detector.picture: no such file {self.picture!r} (the reference picture of the target)")


class OnnxSection(NamedSection, tag="onnx"):
    """An ONNX model run by OpenCV's DNN module: input ``size`` (w, h) RGB scaled to 0..1, output a
    score map (1×1×H×W) whose peak above ``score`` is the object."""

    object: str = "onnx"
    model: str = ""
    size: tuple[Pixels, Pixels] = (160, 120)
    score: Share = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        if not Path(self.model).is_file():
            raise ConfigError(f"detector.model: no such file {self.model!r} (the ONNX model; nothing is downloaded)")


Detector = ArucoSection | AprilTagSection | ColourSection | TemplateSection | OnnxSection


class DroneSection(msgspec.Struct, **_STRUCT):
    id: str
    pad: tuple[float, float]  # charging pad in the field frame (m)
    mavlink: str  # MAVSDK connection URL, e.g. "udpin://127.0.0.1:14540"
    # "none", a device index, a stream URL or path, or a registered source such as "sim" (see
    # gammawatch.companion.camera). No camera unless asked: a real vehicle never flies the simulated one.
    camera: str = "none"
    camera_model: CameraSection = CameraSection()
    detector: Detector = ArucoSection()

    def __post_init__(self) -> None:
        require_chunk("drones.id", self.id)
        if not self.camera:
            raise ConfigError(f'drones.camera of {self.id} is empty (say "none" for no camera)')
        if "://" not in self.mavlink:
            raise ConfigError(f"drones.mavlink of {self.id} must be a URL like udpin://host:port, got {self.mavlink!r}")


DEFAULT_DRONES = (
    DroneSection(id="d1", pad=(-1.0, 0.0), mavlink="udpin://127.0.0.1:14540"),
    DroneSection(id="d2", pad=(1.0, 0.0), mavlink="udpin://127.0.0.1:14541"),
    DroneSection(id="d3", pad=(1.0, 1.0), mavlink="udpin://127.0.0.1:14542"),
)


class TlsSection(msgspec.Struct, **_STRUCT):
    """Paths handed to Zenoh's ``transport/link/tls``; each must exist when given."""

    root_ca_certificate: str | None = None
    listen_certificate: str | None = None
    listen_private_key: str | None = None
    connect_certificate: str | None = None
    connect_private_key: str | None = None
    enable_mtls: bool = False

    def __post_init__(self) -> None:
        _require_files("zenoh.tls", self)
        if self.enable_mtls and self.root_ca_certificate is None:
            raise ConfigError("zenoh.tls.enable_mtls needs zenoh.tls.root_ca_certificate: the CA that signs the peers' certificates")
        for side in ("listen", "connect"):
            if (getattr(self, f"{side}_certificate") is None) != (getattr(self, f"{side}_private_key") is None):
                raise ConfigError(f"zenoh.tls.{side}_certificate and zenoh.tls.{side}_private_key go together")


class AuthSection(msgspec.Struct, **_STRUCT):
    """Zenoh user/password authentication; the password is read from a file, never the config."""

    user: str | None = None
    password_file: str | None = None
    dictionary_file: str | None = None  # user:password lines, on the side that accepts links

    def __post_init__(self) -> None:
        _require_files("zenoh.auth", self, skip=("user",))
        if (self.user is None) != (self.password_file is None):
            raise ConfigError("zenoh.auth.user and zenoh.auth.password_file go together")


class AccessSection(msgspec.Struct, **_STRUCT):
    """Who may put and subscribe to what on the ground station (docs/security.md).

    The station turns these into Zenoh's ``access_control`` (deny by default) when it opens
    its session; the subjects are the certificates' common names. ``keys`` writes this
    section from the deployment's mission and ``[[drones]]``: a drone added needs a
    certificate of its own anyway, so the keys command is rerun and the two cannot drift apart.
    """

    mission: str
    drones: tuple[str, ...]
    ground: str = "ground"  # the station's own certificate (a shard or a recorder of the station)
    dashboard: str = "dashboard"  # the operator's: the only one that puts commands

    def __post_init__(self) -> None:
        require_chunk("zenoh.access.mission", self.mission)
        names = [self.ground, self.dashboard, *self.drones]
        for name in names:
            require_chunk("zenoh.access: the common name", name)
        if len(set(names)) != len(names):
            raise ConfigError(f"zenoh.access: the ground, dashboard and drone names must all differ, got {names}")


def _require_files(section: str, struct: msgspec.Struct, skip: tuple[str, ...] = ()) -> None:
    for name in struct.__struct_fields__:
        value = getattr(struct, name)
        if name not in skip and isinstance(value, str) and not Path(value).is_file():
            raise ConfigError(f"{section}.{name}: no such file {value!r}")


_LOOPBACK_HOSTS = ("localhost", "::1", "[::1]")


def endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh endpoint: ``tls/192.168.1.5:7447#iface=eth0`` → ``192.168.1.5``."""
    address = endpoint.split("/", 1)[1].split("#", 1)[0].split("?", 1)[0]
    return address.rsplit(":", 1)[0] if ":" in address else address


def is_loopback(host: str) -> bool:
    return host in _LOOPBACK_HOSTS or host.startswith("127.")


class ZenohSection(msgspec.Struct, **_STRUCT):
    """The ground station listens on ``listen``; companions connect to ``listen + connect``."""

    mode: Literal["peer", "client", "router"] = "peer"
    # Companions are clients of the ground station (or of a router): it routes their states to
    # each other. As peers that listen nowhere they would reach the station but not each other.
    companion_mode: Literal["peer", "client"] = "client"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False  # on, Zenoh would look for peers on every interface
    tls: TlsSection = TlsSection()
    auth: AuthSection = AuthSection()
    access: AccessSection | None = None  # None: no access control (loopback or insecure only)
    # Off the loopback, anyone on the network could steer the drones without mTLS and the
    # access control: such a deployment is refused unless this says it is meant.
    insecure: bool = False

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            for endpoint in getattr(self, name):
                if "/" not in endpoint:
                    raise ConfigError(f"zenoh.{name}: {endpoint!r} is not an endpoint like tcp/127.0.0.1:7447")
        if not self.listen and not self.connect:
            raise ConfigError("zenoh.listen and zenoh.connect are both empty: nothing could reach the ground station")
        if self.access is not None:
            self._require_mtls("zenoh.access needs")
        exposed = [e for e in self.listen + self.connect if not is_loopback(endpoint_host(e))]
        if exposed and not self.insecure:
            self._require_mtls(f"zenoh reaches {', '.join(exposed)}, off the loopback: that needs")
            if self.access is None:
                raise ConfigError(
                    f"zenoh reaches {', '.join(exposed)}, off the loopback, without zenoh.access: any holder of a "
                    "certificate could put anything (make the configs with `python -m gammawatch.ground_station keys`, "
                    "or set zenoh.insecure = true)"
                )

    def _require_mtls(self, why: str) -> None:
        plain = [e for e in self.listen + self.connect if not e.startswith("tls/")]
        if plain or not self.tls.enable_mtls:
            raise ConfigError(
                f"{why} mutual TLS on every endpoint (tls/… endpoints, zenoh.tls.enable_mtls = true and the "
                f"certificates){': not ' + ', '.join(plain) if plain else ''} — make them with "
                "`python -m gammawatch.ground_station keys --config FILE --out DIR`, or set zenoh.insecure = true"
            )


class GroundSection(msgspec.Struct, **_STRUCT):
    integration_rate: float = 20.0  # Hz, φ steps
    tile_cells: int = 32  # tile side in cells
    tile_quant: Literal["u8", "u16"] = "u16"
    local_rate: float = 20.0  # Hz, tiles near the drones
    tile_margin: float = 0.3  # m of travel beyond a drone's footprint its tiles cover
    full_map_rate: float = 0.5  # Hz, every tile, for the dashboard
    snapshot_path: str = "var/demo/phi.snapshot"
    snapshot_period: float = 0.5  # s; ≤ 1 so that a crash loses at most a second
    record_path: str = "var/demo/mission.sqlite"
    initial_phi: float = 0.0  # φ₀ of a fresh mission (the paper's simulation: 0)
    max_age: float = 1.0  # s; older messages are dropped as stale
    drone_timeout: float = 1.0  # s without a state and a drone no longer counts as airborne
    # m/s: faster than any vehicle of the deployment flies, a pilot's included; a state that
    # implies more is refused. Tight, it keeps a forged state from leaping next to a drone
    # (0.45 m in a tick at 2 m/s); too tight, it would hide a fast real drone from the others.
    max_speed: float = 2.0
    # s a drone's or the ground station's stream must be silent before a new one (a restart:
    # seq from 1, a new epoch) is believed; meanwhile the other is refused
    restart_after: float = 2.0

    def __post_init__(self) -> None:
        _positive(
            "ground", integration_rate=self.integration_rate, local_rate=self.local_rate,
            full_map_rate=self.full_map_rate, snapshot_period=self.snapshot_period,
            max_age=self.max_age, drone_timeout=self.drone_timeout, max_speed=self.max_speed,
            restart_after=self.restart_after,
        )
        if self.snapshot_period > 1.0:
            raise ConfigError(f"ground.snapshot_period must be ≤ 1 s (a crash loses up to one period), got {self.snapshot_period}")
        if not 1 <= self.tile_cells <= 1024:
            raise ConfigError(f"ground.tile_cells must be in 1..1024, got {self.tile_cells}")
        if not 0.0 <= self.initial_phi <= 1.0:
            raise ConfigError(f"ground.initial_phi must be in [0, 1], got {self.initial_phi}")
        if not (self.tile_margin >= 0):
            raise ConfigError(f"ground.tile_margin must be ≥ 0, got {self.tile_margin}")


class ResponseSection(msgspec.Struct, **_STRUCT):
    """The vehicle's velocity response as the companion identifies it (``gammawatch.response``):
    a prior, the bounds an estimate stays within, and how long evidence counts."""

    tau: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.3  # s: the prior time constant
    tau_min: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.05
    tau_max: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 1.5
    # the prior weighs as this many seconds of a 0.1 m/s tracking error
    prior_weight_s: Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)] = 2.0
    memory_s: Seconds = 30.0  # evidence older than this fades (e^-1)
    max_overshoot: Share = 0.5  # the overshoot estimate never exceeds this share of u_max
    # the overshoot assumed until the vehicle's own steps are read (the speed a reversal at u_max
    # adds, as a share of it): a loop known to overshoot is told less from its first turn, which
    # would otherwise fly over u_max before a step had shown it (a demo's turn 22 %, a reversal
    # after a smooth start 27 %: docs/design.md §6)
    overshoot: Share = 0.0
    # the velocity estimate's error δ, from the reported velocity against the position's motion
    # over this window (VelocityError), the largest seen in the last hold of flight, and its
    # ceiling: the hard rows tighten by ‖∇h‖ δ (docs/design.md §6 says why 0.1 suffices)
    velocity_error_window_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 3.0
    # s of flight; 0 (the default): the latest window's. 30 held PX4 SIH's wandering bias, but the
    # windows read pose arrival times, and under load their jitter was held too (docs/px4.md)
    velocity_error_hold_s: Annotated[float, msgspec.Meta(ge=0.0, le=3600.0)] = 0.0
    max_velocity_error: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.1  # m/s
    # m/s: the window's bias b̂ is flown against, told u + b̂ (b̂ at most this), so the vehicle
    # flies u + b̂ − b, and the autopilot's speed limit is u_max plus this; 0 (the default) flies
    # none. For an estimate that drifts from its own position, as PX4 SIH's does (docs/px4.md);
    # a GPS's metres would steer the drone by it
    max_bias_correction: Annotated[float, msgspec.Meta(ge=0.0, le=0.5)] = 0.0

    def __post_init__(self) -> None:
        if not self.tau_min <= self.tau <= self.tau_max:
            raise ConfigError(
                f"companion.response: tau ({self.tau:g}) must lie in [tau_min, tau_max] = [{self.tau_min:g}, {self.tau_max:g}]"
            )
        if self.overshoot > self.max_overshoot:
            raise ConfigError(
                f"companion.response.overshoot ({self.overshoot:g}) must not exceed max_overshoot ({self.max_overshoot:g})"
            )
        if self.max_bias_correction > self.max_velocity_error:
            # a jump of the position estimate (an EKF reset) reads as a bias, and is flown for a
            # window where the vehicle has none: the rows must certify that much (docs/design.md §6)
            raise ConfigError(
                f"companion.response.max_bias_correction ({self.max_bias_correction:g} m/s) must not exceed "
                f"max_velocity_error ({self.max_velocity_error:g} m/s): a correction read off a jump of the position "
                "would be flown beyond what the rows certify"
            )


TOUCHDOWN_ABOVE_FLYING = 0.1  # m: the default touchdown altitude over flying_altitude


class CompanionSection(msgspec.Struct, **_STRUCT):
    """The companion's loop and Algorithm 1's failsafe timings (``gammawatch.companion.mission.Rules``)."""

    control_rate: Hz = 20.0
    # the control step runs at each new pose (issue 15: on the fixed grid a setpoint left 11.5 ms
    # after its pose arrived), at most max_control_rate times a second, and a watchdog runs it
    # 1.5 periods of control_rate after the last when no pose comes; off, on a fixed control_rate
    step_on_pose: bool = True
    max_control_rate: Hz | None = None  # None: 1.5 × control_rate, the most receivers allow (below)
    altitude: Metres = 1.2  # m above the pads
    # m: above this a drone is flying: it gets avoidance rows, and can meet another in the air
    flying_altitude: Metres = 0.2
    link_timeout: Seconds = 1.0  # s without autopilot telemetry: brake
    ground_timeout: Seconds = 1.0  # s without globals or φ tiles: hover
    hold_timeout: Seconds = 5.0  # s hovering without the ground station: go home
    takeoff_timeout: Seconds = 120.0  # s still on the ground after a take-off: try again
    override_grace: Seconds = 1.0  # s out of the commanded mode that is MAVSDK catching up, not a pilot
    # the autopilot's own geofence, failsafes and setpoint timeout (docs/design.md §11) are set at
    # start; off, they are read and a mismatch is logged (for a vehicle whose owner sets them)
    autopilot_failsafes: bool = True
    setpoint_timeout: Seconds = 1.0  # s without a setpoint and the autopilot stops following them: hover
    altitude_tolerance: Metres = 0.1  # m below the mission altitude that counts as there
    max_attempts: Annotated[int, msgspec.Meta(ge=1, le=100)] = 3  # a refused command is sent this often
    retry_after: Seconds = 30.0  # s on the pad after a take-off refused max_attempts times
    # s on the ground below E_max with E not rising before the drone says it is not charging
    # (landed off its pad, a charger down): it waits there, and says why. Autopilots report
    # whole percents: at 1 C one takes 36 s, near full far longer
    charge_stall_s: Seconds = 300.0
    # land in the commanded mode: descend over the pad under the QP, fence and avoidance rows
    # included, to touchdown_altitude, where the autopilot's landing touches down. PX4 SITL's
    # AUTO.LAND flew its biased velocity estimate 0.40 m sideways in 11 s, 0.13 m out of Q
    # (docs/px4.md). None: the autopilot's default (PX4 yes; ArduPilot no, its LAND stayed in Q)
    commanded_landing: bool | None = None
    # m; None: flying_altitude + TOUCHDOWN_ABOVE_FLYING (0.3 m at the default 0.2), so that the
    # others avoid the drone all the way down the descent the QP steers
    touchdown_altitude: Metres | None = None
    altitude_gain: Hz = 1.0  # 1/s: climb rate per metre of altitude error
    max_climb: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.5  # m/s
    E_full: Annotated[float, msgspec.Meta(gt=0.0, le=1e12)] = 4000.0  # E of a full battery (100 %)
    # s without a battery reading and the charge counts as unknown: return and land. The
    # gauge streams at 2 Hz; a stalled one must not keep a drone out on its last reading.
    battery_timeout: Seconds = 5.0
    response: ResponseSection = ResponseSection()

    @property
    def touchdown(self) -> float:
        """m: where a commanded landing hands the vehicle to the autopilot's (``touchdown_altitude``)."""
        return self.flying_altitude + TOUCHDOWN_ABOVE_FLYING if self.touchdown_altitude is None else self.touchdown_altitude

    @property
    def step_cap(self) -> float:
        """Hz: the most control steps a second (``max_control_rate``, or 1.5 × ``control_rate``)."""
        return 1.5 * self.control_rate if self.max_control_rate is None else self.max_control_rate

    def __post_init__(self) -> None:
        if not self.flying_altitude <= self.touchdown < self.altitude - self.altitude_tolerance:
            raise ConfigError(
                f"companion.touchdown_altitude ({self.touchdown:g} m) must lie between flying_altitude "
                f"({self.flying_altitude:g} m: below it the others no longer avoid a drone the QP still steers) and the "
                f"mission altitude less its tolerance ({self.altitude - self.altitude_tolerance:g} m), "
                "from where a commanded landing descends"
            )
        # every receiver takes a sender's states at up to twice control_rate (SenderOrder), and
        # half of that is its margin for jitter
        if self.max_control_rate is not None and not self.control_rate <= self.max_control_rate <= 1.5 * self.control_rate:
            raise ConfigError(
                f"companion.max_control_rate ({self.max_control_rate:g} Hz) must lie in [control_rate, 1.5 × control_rate] "
                f"= [{self.control_rate:g}, {1.5 * self.control_rate:g}] Hz: receivers refuse states faster than twice the rate"
            )


RELIEF_BEYOND = 0.2  # m beyond the avoidance reach where a called heir takes the object over


class SurveillanceSection(msgspec.Struct, **_STRUCT):
    """Detection and custody timings (``gammawatch.companion.surveillance``)."""

    min_confidence: Share = 0.6  # sightings below this are reported to nobody and claim nothing
    sighting_age: Seconds = 0.5  # s: an older sighting no longer says the object is in view
    heartbeat: Seconds = 0.5  # s between a holder's repeated claims
    hold_timeout: Seconds = 2.0  # s without a holder's claim and its hold lapses (4 heartbeats)
    lost_after: Seconds = 20.0  # s a holder goes without seeing its object before it gives it up
    # m: a new claim farther than this from its claimer's last state is not of its camera
    # (the footprint is R = 0.6 m at 1.2 m)
    claim_range: Metres = 1.5
    handover_jump: Metres = 1.0  # m: a hand-over may place the object this far from where it was
    # s before its energy row would pull it home that a holder calls its heir: the heir flies
    # to the object meanwhile (companion.surveillance.Surveillance._leaving)
    handover_lead_s: Annotated[float, msgspec.Meta(ge=0.0, le=600.0)] = 10.0
    # m: a called heir this near the object takes it over. Avoidance keeps it d_avd +
    # avoid_margin from the holder above the object, so it must be more than that (checked);
    # the heir flies the rest once the holder has gone (docs/design.md §8). None: that reach
    # + RELIEF_BEYOND (0.8 m with the paper's d_avd)
    relief_distance: Metres | None = None

    def __post_init__(self) -> None:
        if self.hold_timeout <= self.heartbeat:
            raise ConfigError(
                f"surveillance.hold_timeout ({self.hold_timeout:g} s) must exceed surveillance.heartbeat "
                f"({self.heartbeat:g} s): every hold would lapse between two heartbeats"
            )


class RotaSection(msgspec.Struct, **_STRUCT):
    """The ground station's charging rota (``ground_station.rota``); off, companions fly Algorithm 1 alone.

    Off by default: measured in the demo (3 drones, one object) it kept charged drones on their
    pads and halved the number searching (docs/design.md §7).
    """

    enabled: bool = False
    # a drone the rota calls up early takes off from this charge (None: 60 % of the way from
    # controller.E_min to controller.E_max); at E_max it takes off anyway, as Algorithm 1 does
    E_go: float | None = None
    charge_rate: Annotated[float, msgspec.Meta(gt=0.0, le=1e9)] = 50.0  # E/s a pad charges (the demo's: 2 K_chg)
    turnaround_s: Annotated[float, msgspec.Meta(ge=0.0, le=3600.0)] = 15.0  # s of landing and taking off

    def go_from(self, E_min: float, E_max: float) -> float:
        """The charge a drone called up early takes off from: ``E_go``, or 60 % from E_min to E_max."""
        return self.E_go if self.E_go is not None else E_min + 0.6 * (E_max - E_min)


MARKER_IDS = {"aruco": 50, "apriltag": 587}  # DICT_4X4_50, DICT_APRILTAG_36h11


class SimObject(msgspec.Struct, **_STRUCT):
    """An object on the simulated ground: an ArUco marker or an AprilTag (side ``size``), a
    coloured patch (a hi-vis vest: ``size`` its length, half as wide), a reference picture lying
    flat (``size`` its width) or a car (length ``size``)."""

    x: float
    y: float
    kind: Literal["aruco", "apriltag", "colour", "picture", "car"] = "aruco"
    id: Annotated[int, msgspec.Meta(ge=0, le=586)] = 0  # a marker's id; drones call it "<kind>-<id>"
    size: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.2
    yaw_deg: float = 0.0  # the marker's top edge or the car's nose, from north clockwise
    colour: tuple[int, int, int] = (255, 110, 0)  # RGB of a colour patch or a car (hi-vis orange)
    picture: str | None = None  # the picture file of a "picture"
    # what drones call a colour patch, picture or car (their detector's ``object``; default its kind)
    name: str | None = None

    def __post_init__(self) -> None:
        if self.kind in MARKER_IDS and self.id >= MARKER_IDS[self.kind]:
            raise ConfigError(f"sim.objects: the {self.kind} dictionary has ids 0..{MARKER_IDS[self.kind] - 1}, got {self.id}")
        if self.kind == "picture" and (self.picture is None or not Path(self.picture).is_file()):
            raise ConfigError(f"sim.objects: a picture needs picture = a file, got {self.picture!r}")
        if not all(0 <= c <= 255 for c in self.colour):
            raise ConfigError(f"sim.objects: colour is RGB 0..255, got {self.colour}")

    @property
    def object(self) -> str:
        """The object id drones give it."""
        return f"{self.kind}-{self.id}" if self.kind in MARKER_IDS else self.name or self.kind


class SimSection(msgspec.Struct, **_STRUCT):
    """What a ``camera = "sim"`` drone sees: these objects on a seeded ground texture."""

    objects: tuple[SimObject, ...] = (SimObject(x=0.8, y=0.5),)
    seed: int = 0


class DashboardSection(msgspec.Struct, **_STRUCT):
    """The operator's web dashboard (``python -m gammawatch.ground_station dashboard``)."""

    # the address the page is served on: loopback unless told otherwise, as the page steers drones
    listen: str = "127.0.0.1"
    port: Annotated[int, msgspec.Meta(ge=0, le=65535)] = 8080  # 0: any free port
    # a file holding the operators' token (one line), read when the dashboard starts (the
    # companions load this deployment too, and have no such file); without one every command
    # is refused
    token_file: str | None = None
    push_rate: Annotated[float, msgspec.Meta(ge=1.0, le=50.0)] = 5.0  # Hz of the WebSocket push


class Deployment(msgspec.Struct, **_STRUCT):
    mission: str = "demo"
    field: FieldSection = FieldSection()
    search: SearchSection = SearchSection()
    controller: ControllerSection = ControllerSection()
    drones: tuple[DroneSection, ...] = DEFAULT_DRONES
    zenoh: ZenohSection = ZenohSection()
    ground: GroundSection = GroundSection()
    companion: CompanionSection = CompanionSection()
    surveillance: SurveillanceSection = SurveillanceSection()
    rota: RotaSection = RotaSection()
    sim: SimSection = SimSection()
    dashboard: DashboardSection = DashboardSection()

    def __post_init__(self) -> None:
        require_chunk("mission", self.mission)
        ids = [d.id for d in self.drones]
        if len(ids) > MAX_DRONES:  # the globals' bits would not fit, and every receiver would refuse them
            raise ConfigError(f"drones: at most {MAX_DRONES} in one deployment, got {len(ids)}")
        if len(set(ids)) != len(ids):
            twice = sorted(i for i, k in collections.Counter(ids).items() if k > 1)
            raise ConfigError(f"drones: ids must be unique, got {twice} more than once")
        access = self.zenoh.access
        if access is not None and (access.mission != self.mission or set(access.drones) != set(ids)):
            # the station's access rules name the mission and its drones: rules of another
            # mission shut every drone out, and a drone missing from them flies unseen
            raise ConfigError(
                f"zenoh.access names mission {access.mission!r} and drones {sorted(access.drones)}, the deployment "
                f"{self.mission!r} and {sorted(ids)}: run `ground_station keys` again for this deployment"
            )
        grid = self.field.grid()
        # a pad outside the set the fence rows hold is one its drone cannot fly over: it would land
        # up to that far off it, or never settle to land
        inset = self.fence_inset()
        for d in self.drones:
            if not grid.contains(d.pad):
                raise ConfigError(f"drones.pad of {d.id} {d.pad} lies outside the field")
            x, y = d.pad
            if min(x - grid.x_min, grid.x_max - x, y - grid.y_min, grid.y_max - y) < inset - 1e-9:  # on its edge is in
                raise ConfigError(
                    f"drones.pad of {d.id} {d.pad} lies within {inset:.3g} m of the field's edge, outside the set the "
                    f"geofence rows keep its drone in (controller.fence_margin + companion.response.max_velocity_error / "
                    f"controller.beta_fence): it could not fly over its pad to land; move the pad in or lower those"
                )
        spacing = self.pad_spacing()
        if (pair := _crowded_pads(np.array([d.pad for d in self.drones], dtype=float).reshape(-1, 2), spacing)) is not None:
            a, b = (self.drones[k] for k in pair)
            listed = "" if self.drones != DEFAULT_DRONES else " (the default drones: list the deployment's own [[drones]])"
            raise ConfigError(
                f"drones.pad of {a.id} {a.pad} and of {b.id} {b.pad}{listed} are {math.dist(a.pad, b.pad):.4g} m apart, less "
                f"than controller.d_avd + controller.avoid_margin + controller.d_chg ({spacing:.4g} m): a drone would be "
                "held off its pad by the other's, or land on the drone there; move them apart"
            )
        simulated = any(d.camera == "sim" for d in self.drones)  # without a sim camera [sim] means nothing
        for o in self.sim.objects if simulated else ():
            if not grid.contains((o.x, o.y)):
                raise ConfigError(
                    f"sim.objects: the {o.kind} at ({o.x}, {o.y}) lies outside the field (list [[sim.objects]] inside it)"
                )
        markers = [o.object for o in self.sim.objects]
        if len(set(markers)) != len(markers):
            raise ConfigError(f"sim.objects: marker ids and names must be unique, got {markers}")
        r = self.companion.response
        fastest = None if self.controller.u_max is None else (1.0 + r.max_overshoot) * self.controller.u_max + r.max_bias_correction
        if fastest is not None and self.ground.max_speed < fastest:
            raise ConfigError(
                f"ground.max_speed ({self.ground.max_speed:g} m/s) is below what a vehicle may fly (controller.u_max "
                f"× (1 + companion.response.max_overshoot) + companion.response.max_bias_correction = {fastest:.3g}): "
                "its states would be refused"
            )
        reach = self.controller.d_avd + self.controller.avoid_margin
        if self.surveillance.relief_distance is not None and self.surveillance.relief_distance <= reach:
            raise ConfigError(
                f"surveillance.relief_distance ({self.surveillance.relief_distance:g} m) must exceed controller.d_avd + "
                f"controller.avoid_margin ({reach:g} m): avoidance holds a called heir that far from the holder"
            )
        if self.rota.E_go is not None and not self.controller.E_min < self.rota.E_go <= self.controller.E_max:
            raise ConfigError(
                f"rota.E_go ({self.rota.E_go:g}) must lie in (controller.E_min, controller.E_max] = "
                f"({self.controller.E_min:g}, {self.controller.E_max:g}]"
            )
        if self.controller.E_max > self.companion.E_full:
            raise ConfigError(
                f"controller.E_max ({self.controller.E_max:g}) is above a full battery "
                f"(companion.E_full = {self.companion.E_full:g}): no drone would ever take off"
            )


    def fence_inset(self) -> float:
        """The most the geofence rows shrink Q by: fence_margin, and δ/β₄ at δ's ceiling
        (docs/design.md §6)."""
        c = self.controller
        return c.fence_margin + (self.companion.response.max_velocity_error / c.beta_fence if c.fence_error_margin else 0.0)

    def pad_spacing(self) -> float:
        """The least distance between two pads: a returning drone's pad is kept clear by d_avd +
        avoid_margin (docs/design.md §4) and a drone lands anywhere within d_chg of its own. Nearer
        pads hold a drone off its pad until its battery is spent, and let one climb beside its
        neighbour (0.38 m off, in a demo with pads 0.625 m apart)."""
        c = self.controller
        return c.d_avd + c.avoid_margin + c.d_chg

    def relief_distance(self) -> float:
        """``surveillance.relief_distance``, or the avoidance reach plus ``RELIEF_BEYOND``."""
        given = self.surveillance.relief_distance
        return self.controller.d_avd + self.controller.avoid_margin + RELIEF_BEYOND if given is None else given

    def sender_order(self) -> SenderOrder:
        """Each drone's stream as a receiver of this deployment orders it (``SenderOrder``)."""
        return SenderOrder(
            rate=self.companion.control_rate, max_speed=self.ground.max_speed, restart_after=self.ground.restart_after,
        )

    def station_follow(self) -> StationFollow:
        """The ground station a receiver of this deployment follows (``StationFollow``)."""
        return StationFollow(self.ground.restart_after, self.ground.integration_rate)

    def limits(self) -> Limits:
        """What a message from this deployment's drones and ground station can say (``Validator``)."""
        return Limits.of(
            self.search.params(), self.field.grid().area, drones=[d.id for d in self.drones],
            max_speed=self.ground.max_speed, E_max=1.1 * self.companion.E_full,  # 10 %: a gauge's overshoot
            outside_slack=self.field.outside_slack, max_tau=self.companion.response.tau_max,
        )


def loads(text: str | bytes, source: str = "<config>") -> Deployment:
    """Decode and validate a TOML deployment; ``ConfigError`` names the file and the key."""
    try:
        return msgspec.toml.decode(text, type=Deployment)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    except msgspec.DecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None


def dumps(deployment: Deployment) -> str:
    """The deployment as TOML that ``loads`` reads back; unset optional keys are left out
    (TOML has no null)."""

    def without_none(value: Any) -> Any:  # a tree of msgspec.to_builtins: dicts, lists and scalars
        if isinstance(value, dict):
            return {k: without_none(v) for k, v in value.items() if v is not None}
        if isinstance(value, list | tuple):  # tuples of tables too: the drones, the sim objects
            return [without_none(v) for v in value]
        return value

    import tomli_w

    return tomli_w.dumps(without_none(msgspec.to_builtins(deployment)))


def load(path: str | Path) -> Deployment:
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read the config {path}: {exc.strerror}") from None
    return loads(text, str(path))


def _crowded_pads(pads: np.ndarray, spacing: float) -> tuple[int, int] | None:
    """The indices ``(i, j)``, ``i < j``, of two pads less than ``spacing`` apart, or None: the
    nearest such pair, or, where a cell is crowded (below), the nearest among its first five.

    In square cells of side ``spacing`` a pair that near lies in one cell or in two that touch,
    and a cell holds at most four pads that far apart (five would put two in one quarter of it,
    at most spacing/√2 apart). So a cell of five or more is crowded among its first five pads,
    and otherwise each pad is compared with at most 36 others: linear in the pads, whatever
    their layout.
    """
    n = len(pads)
    if n < 2:
        return None
    cell = np.floor((pads - pads.min(axis=0)) / spacing).astype(np.int64)
    width = int(cell[:, 1].max()) + 3  # one column of cells per key step, with a cell of room either side
    key = cell[:, 0] * width + cell[:, 1] + 1
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    starts = np.searchsorted(sorted_key, sorted_key, side="left")
    if int((np.arange(n) - starts).max()) >= 4:  # a fifth pad in one cell: crowded among its first five
        first = order[starts[int(np.argmax(np.arange(n) - starts >= 4))] :][:5]
        pairs = np.array([(a, b) if a < b else (b, a) for k, a in enumerate(first) for b in first[k + 1 :]], dtype=np.intp)
    else:
        # every pad against those in its own cell and the eight around: a cell's pads are at most
        # four consecutive entries of the sorted keys
        i, j = [], []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                lo = np.searchsorted(sorted_key, sorted_key + dx * width + dy, side="left")
                for m in range(4):
                    at = lo + m
                    ok = at < n
                    ok[ok] &= sorted_key[at[ok]] == sorted_key[ok] + dx * width + dy
                    i.append(order[ok])
                    j.append(order[at[ok]])
        a, b = np.concatenate(i), np.concatenate(j)
        pairs = np.stack((a, b), axis=1)[a < b]
        if not len(pairs):
            return None
    gap = pads[pairs[:, 0]] - pads[pairs[:, 1]]
    d2 = (gap * gap).sum(axis=1)
    nearest = int(np.lexsort((pairs[:, 1], pairs[:, 0], d2))[0])  # the nearest pair; of equals, the lowest indices
    if not d2[nearest] < spacing * spacing - 1e-12:
        return None
    return int(pairs[nearest, 0]), int(pairs[nearest, 1])
