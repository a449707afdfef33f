"""The rotated face rectangle the landmark model looks at, and the affine maps between image and crop.

MediaPipe's face landmarker crops the face with a rectangle turned so that the line between two eye points lies
along the crop's x axis (keypoints 0 → 1 of the detector, landmarks 33 → 263 of the mesh: the subject's right eye,
on the image's left, towards the subject's left eye), scaled 1.5× around the box of those points. Everything here is
in image pixels, y down; an angle is positive clockwise on screen, as MediaPipe's ``NormalizedRect.rotation``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: MediaPipe scales the face box by this much, in both axes, before cropping (RectTransformationCalculator).
ROI_SCALE = 1.5


@dataclass(frozen=True)
class Roi:
    """A rotated rectangle in image pixels: centre, size along its own axes, rotation in radians."""

    cx: float
    cy: float
    width: float
    height: float
    angle: float = 0.0

    def crop_to_image(self, size: int) -> np.ndarray:
        """The 2×3 affine matrix taking pixel (u, v) of a ``size``×``size`` crop to image pixels."""
        c, s = math.cos(self.angle), math.sin(self.angle)
        rot = np.array([[c, -s], [s, c]])
        lin = rot @ np.diag([self.width / size, self.height / size])
        offset = np.array([self.cx, self.cy]) - rot @ np.array([self.width / 2, self.height / 2])
        return np.hstack([lin, offset[:, None]])


def eye_line_angle(start: np.ndarray, end: np.ndarray) -> float:
    """The rotation that brings the vector ``start`` → ``end`` (image pixels, shape (2,)) onto the +x axis."""
    angle = -math.atan2(-(end[1] - start[1]), end[0] - start[0])
    return (angle + math.pi) % (2 * math.pi) - math.pi


def roi_around(points: np.ndarray, start: np.ndarray, end: np.ndarray, *, square: bool) -> Roi:
    """The crop for a face whose points (shape (n, 2), pixels) span a box, turned by the eye line start → end.

    As MediaPipe does: the axis-aligned box of the points gives centre and size, the eye line the rotation, and the
    size is scaled by :data:`ROI_SCALE`; ``square`` makes both sides the longer one (the tracking crop).
    """
    lo, hi = points.min(axis=0), points.max(axis=0)
    width, height = (hi - lo) * ROI_SCALE
    if square:
        width = height = max(width, height)
    centre = (lo + hi) / 2
    return Roi(float(centre[0]), float(centre[1]), float(width), float(height), eye_line_angle(start, end))
