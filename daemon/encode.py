"""The daemon's hot-path encoder of corrected frames: one preallocated record of ``wire.CORRECTED_DTYPE``.

``CorrectedFrame(...).to_bytes()`` validates and copies every field into a fresh record (about 13 us a frame);
the daemon's frames are valid by construction and share a fixed header, so it fills the per-frame fields of one
record in place (about 4 us). Same dtype, same bytes: ``tests/daemon/test_daemon_encode.py`` checks it against
``CorrectedFrame.to_bytes`` on random frames.
"""

from __future__ import annotations

import numpy as np

from onmodel.schema import SCHEMA_ARKIT52
from onmodel.wire import CORRECTED_DTYPE, MAGIC, MAX_REGIONS, VERSION, Kind, Mode


class CorrectedEncoder:
    """Encodes the corrected frames of one output stream (``source`` fixed)."""

    def __init__(self, source: str) -> None:
        self._rec = np.zeros((), CORRECTED_DTYPE)
        self._rec["magic"] = MAGIC
        self._rec["version"] = VERSION
        self._rec["kind"] = int(Kind.CORRECTED)
        self._rec["schema"] = SCHEMA_ARKIT52
        self._rec["source"] = source.encode("utf-8")
        self._nan = np.full(MAX_REGIONS, np.nan, np.float32)

    def encode(self, seq: int, raw: np.ndarray, corrected: np.ndarray, distance_raw: np.ndarray,
               distance_corrected: np.ndarray, mode: Mode, alpha: float, mask: int, t_capture_ns: int, t_in_ns: int,
               t_out_ns: int) -> bytes:
        """The frame's bytes. ``raw``/``corrected`` (52,) float32; distances (n_regions,) with n_regions <= 4."""
        rec, n = self._rec, distance_raw.shape[0]
        rec["seq"] = seq
        rec["t_capture_ns"] = t_capture_ns
        rec["mask"] = mask
        rec["mode"] = mode
        rec["n_regions"] = n
        rec["alpha"] = alpha
        rec["t_in_ns"] = t_in_ns
        rec["t_out_ns"] = t_out_ns
        d_raw, d_corr = rec["distance_raw"], rec["distance_corrected"]
        d_raw[:] = self._nan
        d_corr[:] = self._nan
        d_raw[:n] = distance_raw
        d_corr[:n] = distance_corrected
        rec["raw"] = raw
        rec["corrected"] = corrected
        return rec.tobytes()
