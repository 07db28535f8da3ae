"""A reference picture lying flat (the paper's picture of a car), found by ORB features and a homography.

The frame's features are matched to the picture's (Hamming distance, Lowe's ratio test), a
homography is fitted with RANSAC, and the picture's centre through it is the object's pixel.
The keypoints are undistorted first, so that the homography is one of the pinhole. Its
confidence is how well the picture's outline on the ground is the rectangle of the picture's
own aspect: a picture lies flat, and a homography fitted to chance matches is no such thing.
"""

from __future__ import annotations

import cv2
import numpy as np

from gammawatch.camera import CameraModel, Pose
from gammawatch.config import TemplateSection
from gammawatch.errors import ConfigError

from ..detector import Found

RATIO = 0.75  # Lowe's ratio test
REPROJECTION_PX = 3.0  # RANSAC's inlier threshold
REFERENCE_WIDTH = 320  # px: the picture's features are found at about the size a drone sees it


def rectangularity(quad: np.ndarray, aspect: float) -> float:
    """1 for a rectangle (4×2, TL TR BR BL) of height/width ``aspect``; less the more it is not."""
    sides = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)
    diagonals = np.linalg.norm(quad[:2] - quad[2:], axis=1)
    if not np.all(np.isfinite(sides)) or sides.min() <= 0:
        return 0.0
    width, height = (sides[0] + sides[2]) / 2, (sides[1] + sides[3]) / 2
    pairs = min(sides[0], sides[2]) / max(sides[0], sides[2]) * min(sides[1], sides[3]) / max(sides[1], sides[3])
    shape = min(height / width, aspect) / max(height / width, aspect)
    return float(pairs * shape * diagonals.min() / diagonals.max())


class TemplateDetector:
    def __init__(self, section: TemplateSection, model: CameraModel) -> None:
        self.section, self.model = section, model
        picture = cv2.imread(section.picture, cv2.IMREAD_GRAYSCALE)
        if picture is None:
            raise ConfigError(f"detector.picture: {section.picture} is not a picture OpenCV reads")
        scale = REFERENCE_WIDTH / picture.shape[1]
        self.picture = cv2.resize(picture, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        h, w = self.picture.shape
        self.aspect = h / w
        self.outline = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]], np.float32)
        self.centre = np.array([[(w - 1) / 2, (h - 1) / 2]], np.float32)
        self.orb = cv2.ORB.create(nfeatures=section.features)
        self.keypoints, self.descriptors = cv2.ORB.create(nfeatures=2 * section.features).detectAndCompute(self.picture, None)
        if self.descriptors is None or len(self.keypoints) < section.min_matches:
            raise ConfigError(f"detector.picture: {section.picture} has too few features to be found (ORB finds {len(self.keypoints)})")
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def detect(self, frame: np.ndarray, pose: Pose) -> list[Found]:
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        keypoints, descriptors = self.orb.detectAndCompute(gray, None)
        if descriptors is None or len(keypoints) < self.section.min_matches:
            return []
        pairs = self.matcher.knnMatch(self.descriptors, descriptors, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < RATIO * p[1].distance]
        if len(good) < self.section.min_matches:
            return []
        src = np.array([self.keypoints[m.queryIdx].pt for m in good], np.float32).reshape(-1, 1, 2)
        seen = np.array([keypoints[m.trainIdx].pt for m in good], np.float32).reshape(-1, 1, 2)
        K = self.model.K
        ideal = cv2.undistortPoints(seen, K, self.model.dist, P=K) if self.model.config.distortion else seen
        H, inliers = cv2.findHomography(src, ideal, cv2.RANSAC, REPROJECTION_PX)
        if H is None or int(inliers.sum()) < self.section.min_matches:
            return []
        # picture → undistorted pixel → ground, by the ground's homography at this pose
        to_ground = np.linalg.inv(self.model.homography(pose)) @ H
        quad = cv2.perspectiveTransform(self.outline.reshape(-1, 1, 2), to_ground).reshape(-1, 2)
        centre = cv2.perspectiveTransform(self.centre.reshape(-1, 1, 2), to_ground).reshape(2)
        if not (np.all(np.isfinite(quad)) and np.all(np.isfinite(centre))):
            return []
        (u, v), = self.model.ground_to_pixel(centre, pose)
        return [Found(self.section.object, (float(u), float(v)), rectangularity(quad, self.aspect))]
