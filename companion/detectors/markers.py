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
    """ArUco markers; each is called ``aruco-<id>``.

    The search runs on the grey frame shrunk by ``search_scale`` (the contour search is the cost:
    12 ms of a 720×480 frame of grass here, a marker or none), and each marker's corners are
    refined to a tenth of a pixel in the full grey frame, so the scale costs no accuracy.
    """

    PREFIX, DICTIONARY = "aruco", ARUCO_DICTIONARY
    REFINE = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)  # OpenCV's corner refinement

    def __init__(self, section: ArucoSection | AprilTagSection | None = None, model: CameraModel | None = None) -> None:
        self.model = model or CameraModel()
        self.scale = (section or ArucoSection()).search_scale
        parameters = cv2.aruco.DetectorParameters()
        parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE  # refined below, at full size
        self._aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(self.DICTIONARY), parameters)

    def corners(self, frame: np.ndarray) -> tuple[list[np.ndarray], list[int]]:
        """Each marker's four corners (4×2 pixels of ``frame``, OpenCV's order) and its id."""
        grey = frame if frame.ndim == 2 else frame[..., 0] if frame.shape[2] == 1 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        s = self.scale
        small = grey if s == 1 else cv2.resize(grey, None, fx=1 / s, fy=1 / s, interpolation=cv2.INTER_AREA)
        quads, ids, _ = self._aruco.detectMarkers(small)
        if ids is None:
            return [], []
        # a shrunk pixel i covers full pixels s·i .. s·i + s − 1: its centre is s·(i + ½) − ½
        full = [((q.reshape(4, 2) + 0.5) * s - 0.5).astype(np.float32) for q in quads]
        refined = [cv2.cornerSubPix(grey, q.reshape(-1, 1, 2), (5, 5), (-1, -1), self.REFINE).reshape(4, 2) for q in full]
        return refined, [int(i) for i in ids.ravel()]

    def detect(self, frame: np.ndarray, pose: Pose) -> list[Found]:
        found = []
        for quad, marker_id in zip(*self.corners(frame), strict=True):
            ground = self.model.pixel_to_ground(quad[:, 0], quad[:, 1], pose)
            (u, v), = self.model.ground_to_pixel(ground.mean(axis=0), pose)
            found.append(Found(f"{self.PREFIX}-{marker_id}", (float(u), float(v)), squareness(ground)))
        return found


class AprilTagDetector(MarkerDetector):
    """AprilTags of the 36h11 family; each is called ``apriltag-<id>``."""

    PREFIX, DICTIONARY = "apriltag", APRILTAG_DICTIONARY
