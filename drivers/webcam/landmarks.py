"""The 478-point face mesh model (MediaPipe's face landmarks detector).

The network sees a 256×256 crop of the face (a rotated :class:`~onmodel.drivers.webcam.roi.Roi`, edges replicated),
RGB in [0, 1], NHWC. It answers 1434 values, 478 × (x, y, z) in crop pixels, and a face-presence logit. The points
are mapped back to image pixels here; z is scaled like x (its sign: smaller is nearer the camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from onmodel.drivers.webcam.models import TfliteModel
from onmodel.drivers.webcam.roi import Roi, roi_around

INPUT_SIZE = 256
N_LANDMARKS = 478
#: Mesh points that turn the tracking crop: the outer corners of the subject's right eye (33) and left eye (263).
EYE_LINE = (33, 263)
_OUTPUTS = ("Identity", "Identity_1")  # landmarks (1, 1, 1, 1434), presence logit (1, 1, 1, 1)


@dataclass(frozen=True)
class FaceMesh:
    """Landmarks (478, 3) in image pixels (x, y; z on x's scale) and the face-presence probability in [0, 1]."""

    points: np.ndarray
    presence: float

    def next_roi(self) -> Roi:
        """The crop for the next frame, from these points (MediaPipe's tracking rect: square, 1.5× the box)."""
        xy = self.points[:, :2]
        return roi_around(xy, xy[EYE_LINE[0]], xy[EYE_LINE[1]], square=True)


class LandmarkModel:
    """Runs the mesh model on a crop of a frame. ``net`` is the landmark net from ``load_face_models``."""

    def __init__(self, net: TfliteModel) -> None:
        self.net = net

    def run(self, bgr: np.ndarray, roi: Roi) -> FaceMesh:
        """The mesh inside ``roi`` of a BGR uint8 frame (h, w, 3)."""
        to_image = roi.crop_to_image(INPUT_SIZE)
        crop = cv2.warpAffine(bgr, to_image, (INPUT_SIZE, INPUT_SIZE),
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        self.net.set_image(crop, 1 / 255.0)
        self.net.run()
        raw, logit = self.net.output(_OUTPUTS[0]), self.net.output(_OUTPUTS[1])
        local = raw.reshape(N_LANDMARKS, 3).astype(np.float64)
        points = np.empty_like(local)
        points[:, :2] = local[:, :2] @ to_image[:, :2].T + to_image[:, 2]
        points[:, 2] = local[:, 2] * roi.width / INPUT_SIZE
        presence = float(1 / (1 + np.exp(-float(logit.reshape(-1)[0]))))
        return FaceMesh(points, presence)
