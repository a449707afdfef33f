"""The daemon's hot-path encoder writes exactly the bytes of ``CorrectedFrame.to_bytes``."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from onmodel.daemon.encode import CorrectedEncoder
from onmodel.wire import CorrectedFrame, Mode

_u64 = st.integers(0, 2**64 - 1)
_face = st.lists(st.floats(0, 1, width=32), min_size=52, max_size=52).map(lambda v: np.array(v, np.float32))


@settings(max_examples=200, deadline=None)
@given(seq=_u64, raw=_face, corrected=_face, n=st.integers(0, 4), mode=st.sampled_from(list(Mode)),
       alpha=st.floats(0, 1, width=32), mask=st.integers(0, 2**52 - 1), times=st.tuples(_u64, _u64, _u64),
       seed=st.integers(0, 1000))
def test_same_bytes_as_the_reference(seq: int, raw: np.ndarray, corrected: np.ndarray, n: int, mode: Mode,
                                     alpha: float, mask: int, times: tuple[int, int, int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    d_raw, d_corr = rng.random(n).astype(np.float32), rng.random(n).astype(np.float32)
    enc = CorrectedEncoder("face")
    enc.encode(1, corrected, raw, d_raw[:0], d_raw[:0], Mode.OFF, 0.0, 0, 0, 0, 0)  # a previous frame, then reuse
    ours = enc.encode(seq, raw, corrected, d_raw, d_corr, mode, alpha, mask, *times)
    ref = CorrectedFrame(source="face", seq=seq, raw=raw, corrected=corrected, distance_raw=d_raw,
                         distance_corrected=d_corr, mode=mode, alpha=alpha, mask=mask, t_capture_ns=times[0],
                         t_in_ns=times[1], t_out_ns=times[2]).to_bytes()
    assert ours == ref
