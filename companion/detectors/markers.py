"""Printed markers found by OpenCV's aruco module: ArUco (DICT_4X4_50) and AprilTag (36h11).

A marker's centre is the centre of its ground square (its four corners through the camera's
geometry), so lens distortion and a tilted camera move nothing; its confidence is how square
that ground quad is.
"""

from __future__ import annotations

import cv2
import numpy as np

from gammawatch.camera import APRILTAG_DICTIONARY, ARUCO_DICTIONARY, CameraModel, Pose
from gammawatch.config import AprilTagSection, ArucoSection

from ..detector import Found


def squareness(quad: np.ndarray) -> float:
    """How square a ground quadrilateral (4×2) is, 1 for a square: the confidence of a marker.

    A printed marker lies flat, so its ground footprint is a square; a decoded quad that is
    not one is a misread, motion blur, or a marker not lying flat.
    """
    sides = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)
    diagonals = np.linalg.norm(quad[:2] - quad[2:], axis=1)
    if not np.all(np.isfinite(sides)) or sides.max() <= 0:
        return 0.0
    return float(sides.min() / sides.max() * diagonals.min() / diagonals.max())


class MarkerDetector:
    """ArUco markers; each is called ``aruco-<id>``."""

    PREFIX, DICTIONARY = "aruco", ARUCO_DICTIONARY

    def __init__(self, section: ArucoSection | AprilTagSection | None = None, model: CameraModel | None = None) -> None:
        self.model = model or CameraModel()
        parameters = cv2.aruco.DetectorParameters()
        parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX  # corners to a tenth of a pixel
        self._aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(self.DICTIONARY), parameters)

    def detect(self, frame: np.ndarray, pose: Pose) -> list[Found]:
        corners, ids, _ = self._aruco.detectMarkers(frame)
        if ids is None:
            return []
        found = []
        for quad, marker_id in zip(corners, ids.ravel(), strict=True):
            ground = self.model.pixel_to_ground(quad[0][:, 0], quad[0][:, 1], pose)
            (u, v), = self.model.ground_to_pixel(ground.mean(axis=0), pose)
            found.append(Found(f"{self.PREFIX}-{int(marker_id)}", (float(u), float(v)), squareness(ground)))
        return found


class AprilTagDetector(MarkerDetector):
    """AprilTags of the 36h11 family; each is called ``apriltag-<id>``."""

    PREFIX, DICTIONARY = "apriltag", APRILTAG_DICTIONARY
