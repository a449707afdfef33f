"""The blendshape model: 146 mesh points → 52 scores, mapped onto the canonical ARKit vector.

MediaPipe's face blendshapes graph feeds the model a fixed subset of the 478 mesh points, x and y in image pixels
(shape (1, 146, 2)); it answers 52 scores in [0, 1]: ``_neutral`` and then 51 ARKit names
(:data:`onmodel.schema.MEDIAPIPE_NAMES`). ARKit's ``tongueOut`` has no MediaPipe score and is always 0 here.

Side convention: MediaPipe's "Left" is the subject's left, as ARKit's (``eyeBlinkLeft`` closes the subject's left eye,
which a camera sees on the image's right); the tests check it on the rig's left-only shapes. No swap is needed.
"""

from __future__ import annotations

import numpy as np

from onmodel.drivers.webcam.models import TfliteModel
from onmodel.schema import ARKIT_NAMES, INDEX, MEDIAPIPE_NAMES

#: Mesh indices the model reads, in its input order (MediaPipe's face_blendshapes_graph, kLandmarksSubsetIdxs).
LANDMARK_SUBSET: tuple[int, ...] = (
    0, 1, 4, 5, 6, 7, 8, 10, 13, 14, 17, 21, 33, 37, 39, 40, 46, 52, 53, 54, 55, 58, 61, 63, 65, 66, 67, 70, 78, 80,
    81, 82, 84, 87, 88, 91, 93, 95, 103, 105, 107, 109, 127, 132, 133, 136, 144, 145, 146, 148, 149, 150, 152, 153,
    154, 155, 157, 158, 159, 160, 161, 162, 163, 168, 172, 173, 176, 178, 181, 185, 191, 195, 197, 234, 246, 249, 251,
    263, 267, 269, 270, 276, 282, 283, 284, 285, 288, 291, 293, 295, 296, 297, 300, 308, 310, 311, 312, 314, 317, 318,
    321, 323, 324, 332, 334, 336, 338, 356, 361, 362, 365, 373, 374, 375, 377, 378, 379, 380, 381, 382, 384, 385, 386,
    387, 388, 389, 390, 397, 398, 400, 402, 405, 409, 415, 454, 466, 468, 469, 470, 471, 472, 473, 474, 475, 476, 477,
)
_SUBSET = np.asarray(LANDMARK_SUBSET)
_OUTPUT = "StatefulPartitionedCall:0"
#: For each MediaPipe score after ``_neutral``, its position in the canonical vector.
_TO_ARKIT = np.array([INDEX[name] for name in MEDIAPIPE_NAMES[1:]])


def to_arkit(scores: np.ndarray) -> np.ndarray:
    """MediaPipe's 52 scores (``_neutral`` first) → float32[52] in ARKit order; tongueOut 0, ``_neutral`` dropped."""
    out = np.zeros(len(ARKIT_NAMES), np.float32)
    out[_TO_ARKIT] = scores[1:]
    return out


class BlendshapeModel:
    """Runs the blendshape model. ``net`` is the blendshape net from ``load_face_models``."""

    def __init__(self, net: TfliteModel) -> None:
        self.net = net

    def run(self, points: np.ndarray) -> np.ndarray:
        """Scores (52,) in MediaPipe's order for a mesh (478, 2 or 3) in image pixels."""
        self.net.input()[0] = points[_SUBSET, :2]
        self.net.run()
        return self.net.output(_OUTPUT).reshape(-1)
