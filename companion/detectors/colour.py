"""A blob of one colour (a hi-vis vest, a painted crate): pixels between two HSV corners.

Each blob's outline goes to the ground, where its area is checked against the configured size
limits in square metres (at any altitude and tilt) and its area centroid is the object's
position (a blob the frame's edge cuts is left for the next frame); its confidence is its
solidity (area over convex hull): a vest is one solid patch,
scattered pixels of the right hue are not.
"""

from __future__ import annotations

import cv2
import numpy as np

from gammawatch.camera import CameraModel, Pose
from gammawatch.config import ColourSection

from ..detector import Found

_OPEN = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))  # drops specks of the hue a few pixels across


def ground_polygon(model: CameraModel, outline: np.ndarray, pose: Pose) -> np.ndarray:
    """An outline (N×2 pixels) on the ground (N×2 metres)."""
    return model.pixel_to_ground(outline[:, 0].astype(float), outline[:, 1].astype(float), pose)


def area_and_centroid(polygon: np.ndarray) -> tuple[float, np.ndarray]:
    """The area and area centroid of a simple polygon (N×2), by the shoelace formula."""
    x, y = polygon[:, 0], polygon[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-12:
        return 0.0, polygon.mean(axis=0)
    return abs(float(area)), np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


class ColourDetector:
    def __init__(self, section: ColourSection, model: CameraModel) -> None:
        self.section, self.model = section, model
        self.low, self.high = np.array(section.hsv_low, np.uint8), np.array(section.hsv_high, np.uint8)

    def detect(self, frame: np.ndarray, pose: Pose) -> list[Found]:
        mask = cv2.inRange(cv2.cvtColor(frame, cv2.COLOR_BGR2HSV), self.low, self.high)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _OPEN)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        s = self.section
        blobs = []
        height, width = mask.shape
        for contour in contours:
            x, y, w, h = cv2.boundingRect(contour)
            if len(contour) < 6 or x == 0 or y == 0 or x + w == width or y + h == height:
                continue  # a blob cut by the frame's edge is part of one: its centre is not the object's
            # the outline runs through the boundary pixels' centres: half a pixel inside the blob's edge
            outline = contour[:, 0, :].astype(float)
            ground = ground_polygon(self.model, outline, pose)
            if not np.all(np.isfinite(ground)):
                continue
            area, centre = area_and_centroid(ground)
            if not s.min_area_m2 <= area <= s.max_area_m2:
                continue
            hull = cv2.contourArea(cv2.convexHull(contour))
            solidity = float(cv2.contourArea(contour) / hull) if hull > 0 else 0.0
            blobs.append((area, centre, solidity))
        if not blobs:
            return []
        # one object: the largest blob of its colour (a second is another thing of that colour)
        _, centre, solidity = max(blobs, key=lambda b: b[0])
        (u, v), = self.model.ground_to_pixel(centre, pose)
        return [Found(s.object, (float(u), float(v)), min(1.0, max(0.0, solidity)))]
