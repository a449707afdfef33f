"""The corrected-frame subscriber over a real PUB socket: next() gives every frame in order, latest() the newest
(counting the ones it skipped), and malformed messages are counted and dropped."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
import zmq

from onmodel.errors import ConfigError
from onmodel.subscriber import FrameSubscriber
from onmodel.wire import CorrectedFrame


def _frame(seq: int) -> bytes:
    nan = np.full(4, np.nan)
    return CorrectedFrame(source="face", seq=seq, raw=np.zeros(52), corrected=np.full(52, 0.5), distance_raw=nan,
                          distance_corrected=nan).to_bytes()


@pytest.fixture
def pub_sub() -> Iterator[tuple[zmq.Socket, FrameSubscriber]]:
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    sub = FrameSubscriber(f"tcp://127.0.0.1:{port}", ctx)
    deadline = time.monotonic() + 10  # PUB drops what it sends before the subscription arrives: probe until it does
    while sub.next(timeout_s=0.05) is None:
        pub.send(_frame(0))
        assert time.monotonic() < deadline, "the subscription never arrived"
    while sub.next(timeout_s=0.1) is not None:
        pass
    sub.counts.received = sub.counts.malformed = sub.counts.skipped = 0
    yield pub, sub
    sub.close()
    pub.close()
    ctx.term()


def test_next_returns_every_frame_in_order_and_drops_malformed_ones(pub_sub: tuple[zmq.Socket, FrameSubscriber]
                                                                    ) -> None:
    pub, sub = pub_sub
    for seq in (1, 2):
        pub.send(_frame(seq))
    pub.send(b"ONMD garbage")
    pub.send(_frame(3))
    got = [sub.next(timeout_s=5) for _ in range(3)]
    assert [f.seq for f in got if f is not None] == [1, 2, 3]
    assert sub.counts.malformed == 1 and sub.counts.received == 4 and sub.counts.skipped == 0
    assert sub.next(timeout_s=0.05) is None


def test_latest_returns_only_the_newest_and_counts_the_skipped(pub_sub: tuple[zmq.Socket, FrameSubscriber]) -> None:
    pub, sub = pub_sub
    for seq in range(1, 6):
        pub.send(_frame(seq))
    time.sleep(0.2)  # all five queued before latest() drains
    newest = sub.latest(timeout_s=5)
    assert newest is not None and newest.seq == 5 and sub.counts.skipped == 4
    assert sub.latest(timeout_s=0.05) is None


def test_an_endpoint_zmq_refuses_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="cannot connect"):
        FrameSubscriber("bogus://nowhere")
