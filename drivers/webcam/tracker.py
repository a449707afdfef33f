"""Frame-to-frame face tracking: detection only when the face is lost, otherwise the crop follows the last mesh; then
the blendshape scores and the head and eye pose of the mesh.

As MediaPipe's face landmarker does in video mode: the mesh of one frame gives the crop for the next (square, 1.5×
its box, turned by the eye line), and the detector runs only when there is no crop yet or the mesh model's face
presence falls below ``min_presence``. A tracked crop that lost the face is retried once from a fresh detection in
the same frame, so a fast move costs one detector run rather than a dropped frame.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from onmodel.drivers.webcam.blendshapes import BlendshapeModel, to_arkit
from onmodel.drivers.webcam.detector import FaceDetector
from onmodel.drivers.webcam.landmarks import FaceMesh, LandmarkModel
from onmodel.drivers.webcam.models import FaceModels
from onmodel.drivers.webcam.pose import DEFAULT_FOV_DEG, PoseEstimator
from onmodel.drivers.webcam.roi import Roi
from onmodel.pose import Pose
from onmodel.schema import INDEX

log = logging.getLogger(__name__)

#: MediaPipe's default ``min_face_presence_confidence`` / ``min_tracking_confidence``.
MIN_PRESENCE = 0.5
#: An eye whose blink score reaches this is closed: its gaze is not read (the iris is behind the lid).
CLOSED_EYE = 0.5
_BLINK_LEFT, _BLINK_RIGHT = INDEX["eyeBlinkLeft"], INDEX["eyeBlinkRight"]


@dataclass(frozen=True)
class FaceEstimate:
    """One frame's result: ARKit weights float32[52] (tongueOut 0), the head and eye pose (as the camera sees them:
    uncalibrated, unsmoothed), the mesh, and whether the detector ran for it."""

    weights: np.ndarray
    pose: Pose
    mesh: FaceMesh
    detected: bool


@dataclass
class StageTimes:
    """Seconds spent in each stage on the last frame (0 for a stage that did not run)."""

    detect: float = 0.0
    landmarks: float = 0.0
    blendshapes: float = 0.0
    pose: float = 0.0
    detections: int = 0  # detector runs so far, for stats and tests


class FaceTracker:
    """Detect, track, score and pose one face per frame. ``fov_deg``: the camera's horizontal field of view."""

    def __init__(self, models: FaceModels, *, min_presence: float = MIN_PRESENCE,
                 fov_deg: float = DEFAULT_FOV_DEG) -> None:
        self.detector = FaceDetector(models.detector)
        self.landmarks = LandmarkModel(models.landmarks)
        self.blendshapes = BlendshapeModel(models.blendshapes)
        self.pose = PoseEstimator(models.geometry, fov_deg=fov_deg)
        self.min_presence = min_presence
        self.times = StageTimes()
        self._roi: Roi | None = None

    @property
    def tracking(self) -> bool:
        """Whether the next frame starts from the previous mesh rather than a detection."""
        return self._roi is not None

    def reset(self) -> None:
        """Forget the face: the next frame runs the detector."""
        self._roi = None

    def process(self, bgr: np.ndarray) -> FaceEstimate | None:
        """Estimate the face in a BGR uint8 frame (h, w, 3); None when there is none."""
        times = self.times
        times.detect = times.landmarks = times.blendshapes = times.pose = 0.0
        mesh, detected = None, False
        if self._roi is not None:
            mesh = self._mesh(bgr, self._roi)
            if mesh.presence < self.min_presence:
                log.debug("tracked face lost (presence %.2f); detecting", mesh.presence)
                mesh = None
        if mesh is None:
            detected = True
            roi = self._detect(bgr)
            if roi is not None:
                mesh = self._mesh(bgr, roi)
                if mesh.presence < self.min_presence:
                    mesh = None
        if mesh is None:
            self._roi = None
            return None
        self._roi = mesh.next_roi()
        t0 = time.perf_counter()
        scores = self.blendshapes.run(mesh.points)
        t1 = time.perf_counter()
        weights = to_arkit(scores)
        open_eyes = (bool(weights[_BLINK_LEFT] < CLOSED_EYE), bool(weights[_BLINK_RIGHT] < CLOSED_EYE))
        pose = self.pose.estimate(mesh.points, (bgr.shape[1], bgr.shape[0]), open_eyes)
        times.blendshapes, times.pose = t1 - t0, time.perf_counter() - t1
        return FaceEstimate(weights, pose, mesh, detected)

    def _detect(self, bgr: np.ndarray) -> Roi | None:
        t0 = time.perf_counter()
        faces = self.detector.detect(bgr)
        self.times.detect += time.perf_counter() - t0
        self.times.detections += 1
        return faces[0].roi() if faces else None

    def _mesh(self, bgr: np.ndarray, roi: Roi) -> FaceMesh:
        t0 = time.perf_counter()
        mesh = self.landmarks.run(bgr, roi)
        self.times.landmarks += time.perf_counter() - t0
        return mesh
