"""``python -m gammawatch.sitl bench detect``: each detector's frame rate at 640×480 on this machine,
and its localisation error at the paper's geometry (1.2 m altitude).

For every detector (``gammawatch.companion.detectors``) its object lies on the simulated ground,
seen from ``--frames`` poses at 1.2 m, at random headings, the object anywhere within 15 cm of the
frame's centre; the detector runs on each frame (rendering not timed) and its sighting, placed as
the companion's detector thread places it, is compared with where the object lies. The picture and
the ONNX model (``gammawatch.sitl.colour_net``) are made in a temporary folder: nothing is downloaded.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from gammawatch.camera import CameraConfig, CameraModel, Pose
from gammawatch.companion.detector import DetectorThread
from gammawatch.companion.detectors import make_detector
from gammawatch.config import AprilTagSection, ArucoSection, ColourSection, Deployment, Detector, OnnxSection, TemplateSection

from ..camera import GroundObject, Scene, SceneConfig, car_picture
from ..colour_net import write_colour_net
from .report import print_rows, write_json

KINDS = ("aruco", "apriltag", "colour", "template", "onnx")
HIVIS = (0, 110, 255)  # BGR of hi-vis orange
CAMERA = CameraConfig(width=640, height=480)
ALTITUDE = 1.2  # m: the paper's
CAMERA_HZ = 10.0  # the rate each detector must keep up with


@dataclass(frozen=True)
class Target:
    """A detector's section, its object on the ground (at the origin), the id it reports and the
    issue's bound on its localisation error (5 cm for markers, 10 cm for the picture and the blob;
    the model, which finds the same patch as the blob, is held to the blob's)."""

    section: Detector
    ground: GroundObject
    object: str
    bound_m: float

    def at(self, x: float, y: float, yaw_deg: float = 0.0) -> GroundObject:
        g = self.ground
        return GroundObject(x, y, kind=g.kind, size=g.size, yaw_deg=yaw_deg, marker_id=g.marker_id, colour=g.colour, picture=g.picture)


def targets(folder: Path) -> dict[str, Target]:
    """One target per detector; the reference picture and the ONNX model are written to ``folder``."""
    picture = car_picture(seed=0)
    cv2.imwrite(str(folder / "car.png"), picture)
    write_colour_net(folder / "hivis.onnx")
    return {
        "aruco": Target(ArucoSection(), GroundObject(0, 0, kind="aruco", size=0.2, marker_id=7), "aruco-7", 0.05),
        "apriltag": Target(AprilTagSection(), GroundObject(0, 0, kind="apriltag", size=0.2, marker_id=42), "apriltag-42", 0.05),
        "colour": Target(ColourSection(object="vest"), GroundObject(0, 0, kind="colour", size=0.4, colour=HIVIS), "vest", 0.10),
        "template": Target(
            TemplateSection(picture=str(folder / "car.png")),
            GroundObject(0, 0, kind="picture", size=0.5, picture=picture), "picture", 0.10,
        ),
        "onnx": Target(
            OnnxSection(model=str(folder / "hivis.onnx"), object="vest"),
            GroundObject(0, 0, kind="colour", size=0.4, colour=HIVIS), "vest", 0.10,
        ),
    }


def looking_at(model: CameraModel, point: np.ndarray, altitude: float, heading: float) -> Pose:
    """The pose at ``altitude`` and ``heading`` whose frame centre shows ``point`` (a tilted or offset
    camera's centre is not below the drone)."""
    below = model.pixel_to_ground(model.config.cx, model.config.cy, (0.0, 0.0, altitude, heading))
    return (float(point[0] - below[0]), float(point[1] - below[1]), altitude, heading)


def measure(target: Target, frames: int, seed: int, camera: CameraConfig = CAMERA) -> dict:
    """fps (wall and CPU), and the errors (m) of the sightings of ``frames`` frames (a miss: inf)."""
    model, rng = CameraModel(camera), np.random.default_rng(seed)
    obj = target.at(0.3, 0.2, yaw_deg=float(rng.uniform(0, 360)))
    scene = Scene(SceneConfig(field=Deployment().field.grid(), objects=(obj,), margin=0.0, seed=seed, clutter=2))
    detector = make_detector(target.section, model)
    thread = DetectorThread(None, detector, model, print)  # type: ignore[arg-type]  # places, runs nothing
    wall = cpu = 0.0
    errors = []
    for _ in range(frames):
        pose = looking_at(model, np.array([0.3, 0.2]) + rng.uniform(-0.15, 0.15, 2), ALTITUDE, float(rng.uniform(0, 360)))
        frame = scene.render(model, pose)
        w, c = time.perf_counter(), time.process_time()
        found = detector.detect(frame, pose)
        wall, cpu = wall + time.perf_counter() - w, cpu + time.process_time() - c
        seen = [s for s in thread.place(found, frame, pose) if s.object == target.object]
        errors.append(float(np.hypot(seen[0].pos[0] - obj.x, seen[0].pos[1] - obj.y)) if seen else float("inf"))
    return {"fps": frames / wall, "fps_cpu": frames / max(cpu, 1e-9), "errors": np.array(errors)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=100, help="frames per detector (default 100)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="write the figures as JSON here")


def run(args: argparse.Namespace) -> int:
    rows, figures = [], {}
    with tempfile.TemporaryDirectory(prefix="gammawatch-bench-detect-") as tmp:
        for kind, target in targets(Path(tmp)).items():
            m = measure(target, args.frames, args.seed)
            found = np.isfinite(m["errors"])
            median = float(np.median(m["errors"][found])) if found.any() else None
            worst = float(m["errors"][found].max()) if found.any() else None
            figures[kind] = {"fps": round(m["fps"], 1), "error_m": None if median is None else round(median, 5)}
            rows.append([
                kind, f"{m['fps']:.1f}", f"{m['fps_cpu']:.1f}", "yes" if m["fps"] >= CAMERA_HZ else "NO",
                f"{found.sum()}/{len(found)}", "-" if median is None else f"{median * 100:.2f}",
                "-" if worst is None else f"{worst * 100:.2f}", f"{target.bound_m * 100:g}",
            ])
    load = os.getloadavg()[0]
    print_rows(
        f"detectors at 640×480, object at 1.2 m (load average {load:.1f} on {os.cpu_count()} CPUs; fps on the CPU time is "
        "what one free core would give)",
        ["detector", "fps", "fps/CPU", f"≥ {CAMERA_HZ:g} Hz", "found", "median cm", "max cm", "bound cm"], rows,
    )
    if args.json is not None:
        write_json(args.json, {"detectors": figures})
    return 0
