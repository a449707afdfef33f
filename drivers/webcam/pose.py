"""Head and eye pose from the 478-point mesh: a perspective-n-point fit of MediaPipe's canonical face, iris rays.

Head: OpenCV's ``solvePnP`` fits the canonical face's rigid landmarks (the 33 that MediaPipe's own Procrustes fit
uses: forehead, nose, eye corners, cheekbones; jaw and lips move with expressions and are left out) to their image
positions through a pinhole camera of a given field of view. Only the mesh's x and y are used: they are what the
landmark model measures in the image; its z is a relative depth on x's scale, estimated, not seen. Every frame is
solved afresh with SQPnP, which finds the global optimum without a starting guess in about 20 µs here (six times
less than refining the last frame's fit with Levenberg-Marquardt, to within a few tenths of a degree of it).

Eyes: the iris centre (landmark 468, the subject's right eye; 473, the left) is measured against the midpoint of
the same eye's two corners, which stay put when the eye turns or the lids move (the middle of the lid opening does
not: the upper lid follows the gaze up and down). Both are carried into the face frame on the plane of the eye
opening (each pixel's camera ray meets that plane as the fitted head holds it), and an iris that sits a distance
(x, y) off the midpoint has turned the eyeball of radius r by yaw = asin(x / (r·cos pitch)), pitch = asin(−y / r).
The head pose is taken out this way, so an eye's rotation is relative to the head, as :class:`~onmodel.pose.Pose`
wants, and a head turn is not read as a glance. Where the iris sits at rest against the corners differs from face
to face; the rest pose calibration takes that out.

Frames: OpenCV's camera looks along +z with +y down the image; :mod:`onmodel.pose`'s frame looks back at the camera
with +y up, so the camera axes are turned by diag(1, −1, −1) (which also keeps the subject's left, the image's right,
at +x: the camera faces the subject, so no mirror is involved). ``head_position`` is in metres in that frame: the
camera at the origin, a face in front of it at negative z.
"""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np

from onmodel.drivers.webcam.geometry import CanonicalFace
from onmodel.pose import Pose, quaternion_from_euler, quaternion_from_matrix

#: Assumed horizontal field of view of a webcam when none is given (laptop and USB webcams span about 55–78°).
DEFAULT_FOV_DEG = 60.0
#: Iris centres and each eye's corners (outer, inner) on the 478-point mesh: the subject's right eye, then the left.
RIGHT_IRIS, LEFT_IRIS = 468, 473
RIGHT_CORNERS, LEFT_CORNERS = (33, 133), (263, 362)
#: The radius the iris centre turns on: an adult eyeball's (about 12 mm).
EYEBALL_RADIUS = 0.012
#: From OpenCV's camera axes (x right, y down, z forward) to the pose frame's (x right, y up, z back to the camera).
_FLIP = np.diag([1.0, -1.0, -1.0])
_RIGHT_CORNERS, _LEFT_CORNERS = np.array(RIGHT_CORNERS), np.array(LEFT_CORNERS)

log = logging.getLogger(__name__)


def camera_matrix(size: tuple[int, int], fov_deg: float) -> np.ndarray:
    """The pinhole intrinsics (3, 3) of a ``size`` = (width, height) image with horizontal field of view ``fov_deg``,
    square pixels and the principal point at the centre."""
    w, h = size
    f = (w / 2) / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])


class PoseEstimator:
    """Head rotation and position and both eyes' rotations, one mesh at a time."""

    def __init__(self, face: CanonicalFace, *, fov_deg: float = DEFAULT_FOV_DEG) -> None:
        if not 1.0 <= fov_deg <= 170.0:
            raise ValueError(f"field of view must be between 1 and 170 degrees, got {fov_deg}")
        self.fov_deg = fov_deg
        self._ids = face.rigid_ids
        self._model = np.ascontiguousarray(face.vertices[face.rigid_ids])
        # Where the plane of each eye's opening passes: its corners' midpoint on the canonical face.
        self._openings = {"right": face.vertices[list(RIGHT_CORNERS)].mean(axis=0),
                          "left": face.vertices[list(LEFT_CORNERS)].mean(axis=0)}
        self._size: tuple[int, int] | None = None
        self._k: np.ndarray = np.eye(3)
        self._k_inv: np.ndarray = np.eye(3)
        self._last = Pose()

    def estimate(self, points: np.ndarray, size: tuple[int, int], open_eyes: tuple[bool, bool] = (True, True)
                 ) -> Pose:
        """The pose for a mesh (478, 2 or 3) in pixels of a ``size`` = (width, height) image. An eye that is not
        open (``open_eyes``: the subject's left, right) keeps its last rotation: behind a closed lid the iris
        estimate wanders (a blink reads as a glance down by 10° and more)."""
        if size != self._size:
            self._size, self._k = size, camera_matrix(size, self.fov_deg)
            self._k_inv = np.linalg.inv(self._k)
        image = np.ascontiguousarray(points[self._ids, :2], np.float64)
        ok, rvec, tvec = cv2.solvePnP(self._model, image, self._k, None, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:  # degenerate points (never seen from the mesh model): keep the last pose rather than fail
            log.debug("no head pose fits this mesh; keeping the last")
            return self._last
        rotation = cv2.Rodrigues(rvec)[0]  # canonical face → OpenCV camera
        translation = tvec[:, 0]
        left, right = self._last.left_eye, self._last.right_eye
        if open_eyes[0]:
            left = self._eye(points, LEFT_IRIS, _LEFT_CORNERS, self._openings["left"], rotation, translation)
        if open_eyes[1]:
            right = self._eye(points, RIGHT_IRIS, _RIGHT_CORNERS, self._openings["right"], rotation, translation)
        position = _FLIP @ translation
        self._last = Pose(quaternion_from_matrix(_FLIP @ rotation), (position[0], position[1], position[2]), left,
                          right)
        return self._last

    def _eye(self, points: np.ndarray, iris: int, corners: np.ndarray, opening: np.ndarray, rotation: np.ndarray,
             translation: np.ndarray) -> tuple[float, float, float, float]:
        """The rotation of one eye: its iris and its corners' midpoint, carried onto the plane of its opening."""
        pixels = np.ones((2, 3))
        pixels[0, :2] = points[iris, :2]
        pixels[1, :2] = points[corners, :2].mean(axis=0)
        rays = pixels @ self._k_inv.T  # camera rays (2, 3), not normalised
        normal = rotation[:, 2]  # the face's forward axis, camera frame
        on_plane = rays * (float(normal @ (rotation @ opening + translation)) / (rays @ normal))[:, None]
        x, y, _ = rotation.T @ (on_plane[0] - on_plane[1])  # iris off the corners' midpoint, face frame
        pitch = math.asin(max(-1.0, min(1.0, -y / EYEBALL_RADIUS)))
        yaw = math.asin(max(-1.0, min(1.0, x / (EYEBALL_RADIUS * math.cos(pitch)))))
        return quaternion_from_euler(yaw, pitch, 0.0)
