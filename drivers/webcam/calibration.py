"""Per-user neutral calibration: a face at rest rarely scores 0 on every channel, so rescale from its rest values.

Capture some frames of the user's neutral face; each channel's rest value r is their median. Afterwards a score x
becomes ``clip((x − r) / (1 − r), 0, 1)``: the rest face reads 0, a full expression still reads 1. A calibration is
saved as a small JSON file keyed by ARKit name, so it survives a restart (``--calibration FILE``). The same frames
give the rest pose (:mod:`~onmodel.drivers.webcam.rest_pose`), saved beside the rest values.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from onmodel.drivers.webcam.rest_pose import RestPose
from onmodel.errors import InputFormatError
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES, INDEX, N_CHANNELS

log = logging.getLogger(__name__)

#: A channel that rests this high cannot be rescaled meaningfully; it is left as it is.
MAX_REST = 0.9


class NeutralCalibration:
    """Rest values float32[52] (ARKit order) and the rescaling they imply, and the rest pose. All-zero rest and the
    identity pose change nothing."""

    def __init__(self, rest: np.ndarray | None = None, pose: RestPose | None = None) -> None:
        rest = np.zeros(N_CHANNELS, np.float32) if rest is None else np.asarray(rest, np.float32)
        if rest.shape != (N_CHANNELS,):
            raise ValueError(f"rest values must have shape ({N_CHANNELS},), got {rest.shape}")
        self.rest = np.clip(rest, 0.0, 1.0)
        self._usable = self.rest < MAX_REST
        self.pose = pose if pose is not None else RestPose()

    @classmethod
    def from_frames(cls, frames: np.ndarray, poses: list[Pose] | None = None) -> NeutralCalibration:
        """The calibration of neutral-face weights (n_frames, 52), per-channel median, robust to a stray blink; and of
        the same frames' poses, if given."""
        frames = np.asarray(frames, np.float32)
        if frames.ndim != 2 or frames.shape[1] != N_CHANNELS or len(frames) == 0:
            raise ValueError(f"need neutral frames of shape (n, {N_CHANNELS}), got {frames.shape}")
        return cls(np.median(frames, axis=0), RestPose.from_poses(poses) if poses else None)

    def apply(self, weights: np.ndarray) -> np.ndarray:
        """Rescaled weights float32[52] for weights float32[52]."""
        w = np.asarray(weights, np.float32)
        out = w.copy()
        u = self._usable
        out[u] = np.clip((w[u] - self.rest[u]) / (1.0 - self.rest[u]), 0.0, 1.0)
        return out

    def save(self, path: str | Path) -> None:
        """Write the rest values and pose as JSON ``{"rest": {name: value}, "pose": {field: [numbers]}}``."""
        rest = {name: round(float(v), 6) for name, v in zip(ARKIT_NAMES, self.rest, strict=True)}
        Path(path).write_text(json.dumps({"rest": rest, "pose": self.pose.to_json()}, indent=1) + "\n")
        log.info("saved neutral calibration to %s", path)

    @classmethod
    def load(cls, path: str | Path) -> NeutralCalibration:
        """Read a file written by :meth:`save`; InputFormatError naming the file and field when it is malformed.

        Channels the file does not name rest at 0, and a file without a pose rests at the identity pose, so a file
        from an older version still loads.
        """
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except OSError as err:
            raise InputFormatError(f"cannot read calibration: {err.strerror}", path=path) from err
        except json.JSONDecodeError as err:
            raise InputFormatError(f"not JSON: {err.msg}", path=path, line=err.lineno) from err
        table = data.get("rest") if isinstance(data, dict) else None
        if not isinstance(table, dict):
            raise InputFormatError("expected an object with a 'rest' table", path=path, field="rest")
        rest = np.zeros(N_CHANNELS, np.float32)
        for name, value in table.items():
            if name not in INDEX:
                raise InputFormatError("unknown blendshape name", path=path, field=f"rest.{name}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise InputFormatError(f"rest value must be a number in [0, 1], got {value!r}", path=path,
                                       field=f"rest.{name}")
            rest[INDEX[name]] = value
        pose = RestPose.from_json(data["pose"], path) if "pose" in data else None
        return cls(rest, pose)
