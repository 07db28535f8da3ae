"""``python -m gammawatch.companion calibrate``: OpenCV's chessboard calibration, written as the
calibration file ``[drones.camera_model] calibration`` reads (``gammawatch.camera.read_calibration``).

The pictures come from a folder (every .png, .jpg, .jpeg, .bmp, .tif in it) or from a device
(an index or anything ``cv2.VideoCapture`` opens), from which frames are taken until enough show
the whole board. Hold the board at several distances and angles, filling the corners of the
frame too: a calibration from pictures all alike fits their view and nothing else.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from gammawatch.camera import CameraConfig, write_calibration
from gammawatch.errors import ConfigError

PICTURES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
MIN_VIEWS = 5  # fewer boards found and the distortion is not determined
_SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)


def folder_pictures(folder: Path) -> Iterator[np.ndarray]:
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in PICTURES)
    if not paths:
        raise ConfigError(f"calibrate: {folder} holds no pictures ({', '.join(PICTURES)})")
    for path in paths:
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is not None:
            yield image


def device_frames(spec: str, count: int) -> Iterator[np.ndarray]:
    capture = cv2.VideoCapture(int(spec) if spec.isdigit() else spec)
    if not capture.isOpened():
        raise ConfigError(f"calibrate: {spec!r} does not open (a device index, a path or a stream URL)")
    try:
        for _ in range(count):
            ok, frame = capture.read()
            if not ok or frame is None:
                return
            yield cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
    finally:
        capture.release()


def calibrate(
    images: Iterable[np.ndarray], board: tuple[int, int], square_m: float, *, base: CameraConfig = CameraConfig(),
    progress=lambda line: None,
) -> tuple[CameraConfig, float, int]:
    """The camera of ``base`` with K and distortion fitted to the boards found (``board``: inner
    corners per row and column); also the RMS reprojection error (pixels) and the views used."""
    grid = np.zeros((board[0] * board[1], 3), np.float32)
    grid[:, :2] = np.mgrid[0:board[0], 0:board[1]].T.reshape(-1, 2) * square_m
    corners, size, tried = [], None, 0
    for image in images:
        tried += 1
        if size is not None and image.shape[::-1] != size:
            raise ConfigError(f"calibrate: the pictures differ in size ({image.shape[::-1]} after {size})")
        size = image.shape[::-1]
        found, points = cv2.findChessboardCorners(image, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if found:
            corners.append(cv2.cornerSubPix(image, points, (5, 5), (-1, -1), _SUBPIX))
        progress(f"picture {tried}: {'board found' if found else 'no board'} ({len(corners)} so far)")
    if size is None or len(corners) < MIN_VIEWS:
        raise ConfigError(
            f"calibrate: the {board[0]}×{board[1]} board was found in {len(corners)} of {tried} pictures; {MIN_VIEWS} are needed"
        )
    rms, K, dist, _, _ = cv2.calibrateCamera([grid] * len(corners), corners, size, None, None)
    config = replace(
        base, width=int(size[0]), height=int(size[1]), focal=(float(K[0, 0]), float(K[1, 1])),
        centre=(float(K[0, 2]), float(K[1, 2])), distortion=tuple(float(k) for k in np.ravel(dist)[:5]),
    )
    return config, float(rms), len(corners)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m gammawatch.companion calibrate", description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--folder", type=Path, help="a folder of chessboard pictures")
    source.add_argument("--device", help="a camera: a device index, a path or a stream URL")
    parser.add_argument("--frames", type=int, default=200, help="frames to take from --device (default 200)")
    parser.add_argument("--board", default="9x6", help="inner corners per row x per column (default 9x6)")
    parser.add_argument("--square", type=float, default=0.025, help="the side of a square in metres (default 0.025)")
    parser.add_argument("--out", type=Path, required=True, help="the calibration file to write (.yaml)")
    args = parser.parse_args(argv)
    try:
        board = tuple(int(n) for n in args.board.lower().split("x"))
        if len(board) != 2 or min(board) < 2:
            raise ValueError
    except ValueError:
        print(f"calibrate: --board must be like 9x6, got {args.board!r}", file=sys.stderr)
        return 2
    images = folder_pictures(args.folder) if args.folder is not None else device_frames(args.device, args.frames)
    try:
        config, rms, views = calibrate(images, (board[0], board[1]), args.square, progress=lambda line: print(line, flush=True))
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    write_calibration(args.out, config, rms)
    print(
        f"{args.out}: {config.width}×{config.height}, fx {config.fx:.1f} fy {config.fy:.1f} cx {config.cx:.1f} cy {config.cy:.1f}, "
        f"distortion {', '.join(f'{k:.4f}' for k in config.distortion)}; RMS reprojection error {rms:.3f} px over {views} views"
    )
    return 0
