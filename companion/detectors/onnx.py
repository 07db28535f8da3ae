"""An ONNX model run by OpenCV's DNN module; the user supplies the file, nothing is downloaded.

The model takes the frame resized to ``size`` (w × h), RGB scaled to 0..1, NCHW, and returns one
score map (1×1×H×W, 0..1, any resolution): how much each place looks like the object. The
object is the blob of scores above ``score`` around the peak; its pixel is that blob's
score-weighted centroid, scaled to the frame (a blob the frame's edge cuts is left for the next frame), and its confidence the peak score.
"""

from __future__ import annotations

import cv2
import numpy as np

from gammawatch.camera import CameraModel, Pose
from gammawatch.config import OnnxSection
from gammawatch.errors import ConfigError

from ..detector import Found


class OnnxDetector:
    def __init__(self, section: OnnxSection, model: CameraModel) -> None:
        self.section = section
        try:
            self.net = cv2.dnn.readNetFromONNX(section.model)
        except cv2.error as exc:
            raise ConfigError(f"detector.model: OpenCV cannot load {section.model}: {exc}") from None

    def detect(self, frame: np.ndarray, pose: Pose) -> list[Found]:
        s = self.section
        blob = cv2.dnn.blobFromImage(frame, 1.0 / 255.0, s.size, swapRB=True)
        self.net.setInput(blob)
        scores = np.asarray(self.net.forward(), dtype=np.float32)
        if scores.ndim != 4 or scores.shape[:2] != (1, 1):
            raise ValueError(f"the model's output is {scores.shape}, not a score map 1×1×H×W")
        heat = scores[0, 0]
        peak = np.unravel_index(int(np.argmax(heat)), heat.shape)
        best = float(heat[peak])
        if not best >= s.score:  # NaN scores find nothing
            return []
        _, labels = cv2.connectedComponents((heat >= s.score).astype(np.uint8))
        blob = labels == labels[peak]
        if blob[0].any() or blob[-1].any() or blob[:, 0].any() or blob[:, -1].any():
            return []  # cut by the frame's edge: its centre is not the object's
        weights = np.where(blob, heat, 0.0)
        rows, cols = np.indices(heat.shape)
        total = weights.sum()
        # score-map cell centres to frame pixels: the map covers the frame edge to edge
        height, width = frame.shape[:2]
        u = ((cols * weights).sum() / total + 0.5) * width / heat.shape[1] - 0.5
        v = ((rows * weights).sum() / total + 0.5) * height / heat.shape[0] - 0.5
        return [Found(s.object, (float(u), float(v)), min(best, 1.0))]
