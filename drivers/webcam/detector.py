"""Face detection with MediaPipe's BlazeFace (short range).

The network sees the frame letterboxed into 128×128 (aspect kept, black bars), RGB scaled to [−1, 1], NHWC. It
answers for 896 SSD anchors: ``regressors`` (1, 896, 16) = box centre x, y, width, height and six keypoints
(x, y), all in input pixels relative to the anchor, and ``classificators`` (1, 896, 1) = face logits. The decoding
follows MediaPipe's published face detector graph: anchors from its SsdAnchorsCalculator options, sigmoid scores
above 0.5, weighted non-maximum suppression at IoU 0.3.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from onmodel.drivers.webcam.models import TfliteModel
from onmodel.drivers.webcam.roi import Roi, roi_around

INPUT_SIZE = 128
#: MediaPipe's default ``min_detection_confidence`` and ``min_suppression_threshold``.
MIN_SCORE = 0.5
NMS_IOU = 0.3
#: SsdAnchorsCalculator options of the short-range model: 4 layers with strides 8, 16, 16, 16; each layer gives two
#: anchors per cell (aspect ratio 1 and the interpolated scale). Anchors have a fixed unit size, so only their
#: centres matter, and layers of equal stride share one grid.
_STRIDES = (8, 16, 16, 16)
_ANCHORS_PER_LAYER = 2
#: Keypoint order of BlazeFace: the subject's right eye, left eye, nose tip, mouth centre, right ear, left ear.
N_KEYPOINTS = 6


def ssd_anchor_centres() -> np.ndarray:
    """Anchor centres (896, 2), normalised to the input, in the order the network emits them."""
    centres = []
    layer = 0
    while layer < len(_STRIDES):
        stride = _STRIDES[layer]
        same = sum(1 for s in _STRIDES[layer:] if s == stride)  # consecutive layers sharing this stride
        cells = -(-INPUT_SIZE // stride)
        ys, xs = np.mgrid[0:cells, 0:cells]
        grid = (np.stack([xs, ys], axis=-1).reshape(-1, 2) + 0.5) / cells
        centres.append(np.repeat(grid, same * _ANCHORS_PER_LAYER, axis=0))
        layer += same
    return np.concatenate(centres).astype(np.float32)


_ANCHORS = ssd_anchor_centres()


@dataclass(frozen=True)
class FaceDetection:
    """One face: score in [0, 1], box (xmin, ymin, xmax, ymax) and keypoints (6, 2), in image pixels."""

    score: float
    box: np.ndarray
    keypoints: np.ndarray

    def roi(self) -> Roi:
        """The landmark model's crop for this face (box scaled 1.5×, turned by the eye line)."""
        corners = self.box.reshape(2, 2)
        return roi_around(corners, self.keypoints[0], self.keypoints[1], square=False)


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    lo = np.maximum(box[:2], boxes[:, :2])
    hi = np.minimum(box[2:], boxes[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    area = np.prod(box[2:] - box[:2])
    areas = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
    return inter / np.maximum(area + areas - inter, 1e-12)


def weighted_nms(scores: np.ndarray, boxes: np.ndarray, keypoints: np.ndarray,
                 iou: float = NMS_IOU) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """MediaPipe's WEIGHTED suppression: each cluster (IoU > ``iou`` with its best box) becomes one detection whose
    box and keypoints are the score-weighted mean of the cluster's, with the best score.

    scores (n,), boxes (n, 4) as xmin, ymin, xmax, ymax, keypoints (n, k, 2); returns (score, box, keypoints) best
    first.
    """
    order = np.argsort(-scores, kind="stable")
    out = []
    while order.size:
        overlap = _iou(boxes[order[0]], boxes[order])
        cluster, order = order[overlap > iou], order[overlap <= iou]
        w = scores[cluster] / scores[cluster].sum()
        out.append((float(scores[cluster[0]]), w @ boxes[cluster], np.tensordot(w, keypoints[cluster], axes=1)))
    return out


class FaceDetector:
    """Runs BlazeFace on whole frames. ``net`` is the detector from ``load_face_models``."""

    def __init__(self, net: TfliteModel, *, min_score: float = MIN_SCORE) -> None:
        self.net = net
        self.min_score = min_score

    def detect(self, bgr: np.ndarray) -> list[FaceDetection]:
        """Faces in a BGR uint8 frame (h, w, 3), best first; empty when there is none."""
        h, w = bgr.shape[:2]
        scale = INPUT_SIZE / max(h, w)
        pad = (np.array([INPUT_SIZE, INPUT_SIZE]) - np.array([w, h]) * scale) / 2
        letterbox = np.array([[scale, 0, pad[0]], [0, scale, pad[1]]])
        tensor_image = cv2.warpAffine(bgr, letterbox, (INPUT_SIZE, INPUT_SIZE), flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        self.net.set_image(tensor_image, 1 / 127.5, -1.0)
        self.net.run()
        raw, logits = self.net.output("regressors"), self.net.output("classificators")
        raw, logits = raw.reshape(-1, 16), logits.reshape(-1)
        scores = 1 / (1 + np.exp(-np.clip(logits.astype(np.float64), -100, 100)))
        keep = scores > self.min_score
        if not keep.any():
            return []
        raw, anchors = raw[keep] / INPUT_SIZE, _ANCHORS[keep]
        centre, size = raw[:, :2] + anchors, raw[:, 2:4]
        boxes = np.hstack([centre - size / 2, centre + size / 2])
        keypoints = raw[:, 4:].reshape(-1, N_KEYPOINTS, 2) + anchors[:, None, :]
        # From the normalised letterboxed input back to frame pixels.
        return [FaceDetection(score, ((box.reshape(2, 2) * INPUT_SIZE - pad) / scale).reshape(4),
                              (kps * INPUT_SIZE - pad) / scale)
                for score, box, kps in weighted_nms(scores[keep], boxes, keypoints)]
