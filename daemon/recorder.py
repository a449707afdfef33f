"""Record frames to Live Link Face CSV as they go out, one flushed row per frame, so a crash loses nothing written.

The layout is the app's own (``Timecode,BlendShapeCount``, the 52 shapes in its header order, the 9 head/eye angle
columns in the app's radians and signs, :mod:`onmodel.livelink_pose`; 0 for a frame without a pose, as the app writes
with head rotation off), so :func:`onmodel.takes.read_take` and the replay driver read
a recording back like any take. The timecode is the frame's capture time of day (UTC) as ``HH:MM:SS:FF.mmm`` at a
nominal 60 frames per second.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TextIO

import numpy as np

from onmodel.errors import ConfigError
from onmodel.livelink_pose import livelink_angles
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES, INDEX, LIVELINK_ANGLE_COLUMNS, LIVELINK_HEADER_ORDER, LIVELINK_NAMES

log = logging.getLogger(__name__)

TIMECODE_FPS = 60
_HEADER = ("Timecode", "BlendShapeCount", *LIVELINK_HEADER_ORDER, *LIVELINK_ANGLE_COLUMNS)
# Column j of the 52 written comes from canonical channel _ORDER[j].
_ARKIT_OF = {pascal: arkit for arkit, pascal in LIVELINK_NAMES.items()}
_ORDER = np.array([INDEX[_ARKIT_OF[h]] for h in LIVELINK_HEADER_ORDER])
_NO_POSE_TAIL = "," + ",".join(["0.0000000000"] * len(LIVELINK_ANGLE_COLUMNS)) + "\n"
_BLENDSHAPE_COUNT = str(len(ARKIT_NAMES) + len(LIVELINK_ANGLE_COLUMNS))


def timecode(t_ns: int, fps: int = TIMECODE_FPS) -> str:
    """``HH:MM:SS:FF.mmm`` of a Unix time in ns: time of day (UTC), frame at ``fps``, and the frame's fraction."""
    day_ns = t_ns % (86400 * 10**9)
    seconds, rest = divmod(day_ns, 10**9)
    frame, milli = divmod(rest * fps * 1000 // 10**9, 1000)  # integers: no float rounding at frame boundaries
    hh, mm, ss = seconds // 3600, seconds // 60 % 60, seconds % 60
    return f"{hh:02d}:{mm:02d}:{ss:02d}:{frame:02d}.{milli:03d}"


class TakeRecorder:
    """Appends (52,) faces as rows of a Live Link Face CSV; each row is flushed to the OS as it is written."""

    def __init__(self, path: str | Path, new_file: bool = False) -> None:
        """Start ``path`` (replaced if it exists; with ``new_file``, ConfigError instead)."""
        self.path = Path(path)
        try:
            self._fh: TextIO | None = self.path.open("x" if new_file else "w", encoding="utf-8", newline="")
        except OSError as err:
            raise ConfigError(f"{self.path}: cannot record there: {err.strerror}") from err
        self._fh.write(",".join(_HEADER) + "\n")
        self._fh.flush()
        self.rows = 0

    def write(self, values: np.ndarray, t_ns: int, pose: Pose | None = None) -> None:
        if self._fh is None:
            raise ValueError(f"{self.path}: recorder is closed")
        cells = ",".join(f"{v:.10f}" for v in np.clip(values[_ORDER], 0.0, 1.0).tolist())
        tail = _NO_POSE_TAIL if pose is None else \
            "," + ",".join(f"{v:.10f}" for v in livelink_angles(pose)) + "\n"
        self._fh.write(f"{timecode(t_ns)},{_BLENDSHAPE_COUNT},{cells}{tail}")
        self._fh.flush()
        self.rows += 1

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            log.info("recorded %d frames to %s", self.rows, self.path)
