"""The daemon's loop: drain the input socket, merge the newest frame of each source, correct it, publish it.

One thread does all the frame work; nothing blocks it but ``poll``. Each tick:

1. drain up to ``input_hwm`` messages (or for ``DRAIN_BUDGET_NS``) without blocking, decoding and validating each,
   keeping only the newest valid frame of each source (latest wins: older ones are counted as ``superseded``), so
   at any overload the work per tick is bounded and latency with it;
2. merge, filter and send one corrected frame (ZeroMQ PUB, then OSC, then the recorders);
3. answer at most one control request.

While frames arrive at a steady rate (:mod:`onmodel.daemon.cadence`), the poll also wakes shortly before the next
one is due and, if it has not come, rehearses the frame path on the last frame (``prewarm``): decode, merge, filter
and encode into scratch, nothing kept, nothing sent, so the frame that follows finds the caches warm. It then waits
for that frame in a receive on the input socket alone, which wakes sooner than the poll.

Malformed input is counted by reason and dropped, with a rate-limited log line; the loop never dies of input.
Signal handlers (installed by the CLI) only set :attr:`DaemonService.stop` or :attr:`DaemonService.reload`.
A model reload loads in a background thread and is swapped in between two frames, so no frame is dropped.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import select
import threading
import time
from pathlib import Path
from typing import Any, cast

import numpy as np
import zmq

from onmodel.buffer_guard import BufferGuard
from onmodel.daemon.cadence import Cadence
from onmodel.daemon.clock import SourceClocks
from onmodel.daemon.config import DaemonConfig
from onmodel.daemon.control import ControlError, ControlHandler
from onmodel.daemon.endpoints import Curve, check_binds, resolved, start_curve
from onmodel.daemon.filter import FrameFilter
from onmodel.daemon.livelink import LiveLinkSender
from onmodel.daemon.merge import Merger
from onmodel.daemon.osc_out import OscSender
from onmodel.daemon.pose_filter import SmoothedPose
from onmodel.daemon.recorder import TakeRecorder
from onmodel.daemon.response import Responses
from onmodel.daemon.stats import DaemonStats, RateMeter
from onmodel.errors import ConfigError, ProtocolError
from onmodel.logs import RateLimitedLog
from onmodel.memory import release_freed_memory
from onmodel.net import bind_all
from onmodel.paths import TCP_ONLY_WITH_FLAG
from onmodel.projector.manifold import Manifold
from onmodel.wire import (
    RAW_LAYOUTS,
    RAW_SIZES,
    RawFrame,
    decode_source,
    encode_corrected,
    raw_batch_checks,
)

log = logging.getLogger(__name__)

#: Messages larger than this make ZeroMQ drop the sending peer's connection (bounded memory); messages between
#: wire.MAX_MESSAGE_BYTES and this are received, counted as ``oversized`` and dropped.
SOCKET_MAX_MESSAGE_BYTES = 64 * 1024
#: Poll timeout when idle: how soon a stop request is noticed at the latest.
IDLE_POLL_MS = 50
#: Capture times further than this from the daemon's clock, once the source's clock offset is taken out
#: (:mod:`onmodel.daemon.clock`), are not believed (a broken or unset driver clock): the receive time stands in for
#: them, and they are counted as ``bad_timestamps``.
CLOCK_TOLERANCE_NS = 3600 * 10**9
#: Longest a tick spends draining input before it sends a frame: under a flood a frame still goes out at least once
#: per budget plus one frame's work, whatever the input holds. The output rate is one frame per tick, so under
#: overload it follows how the ticks fall (docs/protocol.md, "Overload"), not a fixed clock.
DRAIN_BUDGET_NS = 1_000_000
#: After a rehearsal the loop waits for the expected frame on the input socket alone, for at most this long (ms): the
#: rehearsal runs 2-3 ms before the frame is due, and a wait on one descriptor wakes faster than a poll over every
#: socket (about 0.1 ms less at 60 Hz, measured on two bare hops). Control requests wait as long at most.
AWAIT_FRAME_MS = 6
#: That wait is made of naps of at most this long (s), each followed, when it ends with no frame, by another
#: rehearsal: the frame path costs 1.3-1.4x its warm CPU after half a millisecond off the CPU, 3x after one and 5-8x
#: after two or more (measured on the 2-core benchmark machine), so a rehearsal 2-3 ms ahead alone leaves it cold.
NAP_S = 0.0004
#: Output rate while a stale source eases to neutral without input.
EASE_TICK_HZ = 60.0
#: Up to this many messages in a drain are decoded one by one; more are validated together first
#: (:func:`raw_batch_checks`). A frame or two is what a tick holds at device rates, and decoding it directly skips the
#: batch's dozen numpy calls, each slow on a cache gone cold between frames (300 us measured at 60 Hz, against 50).
DECODE_EACH_UP_TO = 4


#: A reload that has not finished by then is abandoned (the old model keeps serving) and its request answered.
RELOAD_TIMEOUT_S = 30.0


def _out_of_range(w: np.ndarray) -> bool:
    """Some weight outside [0, 1] (they are finite: the decoder refuses NaN and infinities)."""
    return bool(w.min() < 0.0 or w.max() > 1.0)


class Reload:
    """One model load in a background thread, with a deadline. The result is the Manifold or the error."""

    def __init__(self, path: str | None, timeout_s: float = RELOAD_TIMEOUT_S) -> None:
        self.path = path
        self._deadline = time.monotonic() + timeout_s
        self._outcome: list[Manifold | Exception] = []  # filled by the thread; a late one lands here, unread
        self._thread = threading.Thread(target=self._load, name="onmodel-reload", daemon=True)
        self._thread.start()

    def _load(self) -> None:
        try:
            self._outcome.append(Manifold.load(self.path))
        except Exception as err:  # reported to the requester, the old model keeps serving
            self._outcome.append(err)

    def settled(self) -> bool:
        """Finished, or past its deadline."""
        return bool(self._outcome) or time.monotonic() > self._deadline

    def result(self) -> Manifold | Exception:
        if self._outcome:
            return self._outcome[0]
        return TimeoutError(f"loading {self.path} took more than {RELOAD_TIMEOUT_S:g} s (abandoned)")


class DaemonService:
    """The projection daemon. ``open()`` binds, ``run()`` serves until :attr:`stop` is set, ``close()`` cleans up."""

    def __init__(self, config: DaemonConfig, manifold: Manifold | None = None) -> None:
        self.config = config.validate()
        manifold = manifold if manifold is not None else Manifold.load(config.model)
        self.filter = FrameFilter(manifold, config.filter, config.smoothing)
        self.merger = Merger(config.merge)
        self.counters = DaemonStats()
        self.clocks = SourceClocks(limit=2 * config.merge.max_sources, max_offset_ns=CLOCK_TOLERANCE_NS)
        self.received = RateMeter()
        self.responses = Responses(config.responses)
        self.osc = OscSender(config.osc, len(manifold.regions), self.responses)
        self.livelink = LiveLinkSender(config.livelink, self.responses)
        self._pose_smoothing = SmoothedPose()
        self.recorders = {kind: TakeRecorder(path) for kind, path in
                          (("corrected", config.record.corrected), ("raw", config.record.raw)) if path}
        self.stop = threading.Event()
        self.reload = threading.Event()
        self.control = ControlHandler(self, config.presets)
        self.bound: dict[str, list[str]] = {}
        self._ctx: zmq.Context | None = None
        self._curve: Curve | None = None
        self._sockets: dict[str, zmq.Socket] = {}
        self._poller = zmq.Poller()
        self._buffers = BufferGuard(config.endpoints.max_buffered_mib << 20)
        self._seq = 0
        self._started_ns = time.time_ns()
        self._drop_log = RateLimitedLog(log, "dropped input")
        self._loading: Reload | None = None
        self._reply_pending = False
        self._stream = config.stream
        self._cadence = Cadence() if config.prewarm else None
        self._last_frame: bytes | None = None  # the newest valid message: what a rehearsal decodes
        self._input_fd = -1  # the input socket's descriptor (zmq.FD), set with the socket

    # --- lifecycle
    def open(self) -> None:
        """Bind the three sockets (SecurityError for a plaintext non-loopback bind, ConfigError if one fails)."""
        needs_curve = check_binds(self.config.endpoints)
        self._ctx = zmq.Context()
        try:
            if needs_curve:
                self._curve = start_curve(self._ctx, self.config.endpoints)
            self._make_sockets({role: resolved(self.config.endpoints, role) for role in ("input", "output", "control")})
        except BaseException:
            self.close()
            raise
        gc.freeze()  # what start-up allocated is permanent: keep it out of every later collection's scan (tail latency)
        self._buffers.reset_done()  # what start-up allocated is the baseline
        log.info("serving model %s; input %s; output %s; control %s", self.filter.manifold.version,
                 self.bound["input"], self.bound["output"], self.bound["control"])
        if not self.served()["tcp"]:
            log.info("no TCP endpoints: %s (clients in other languages can connect to the ipc paths above)",
                     TCP_ONLY_WITH_FLAG)

    def _make_sockets(self, endpoints: dict[str, list[str]]) -> None:
        """Create, configure and bind the input, output and control sockets (registered with the poller)."""
        ep = self.config.endpoints
        self._sockets["input"] = self._socket(zmq.SUB, rcvhwm=ep.input_hwm)
        self._sockets["input"].setsockopt(zmq.SUBSCRIBE, b"")
        self._sockets["output"] = self._socket(zmq.PUB, sndhwm=ep.output_hwm)
        self._sockets["control"] = self._socket(zmq.REP)
        monitors = []
        for role, sock in self._sockets.items():
            monitors.append(self._buffers.watch(sock))
            self.bound[role] = bind_all(sock, endpoints[role])
        self._poller = zmq.Poller()
        self._poller.register(self._sockets["input"], zmq.POLLIN)
        self._input_fd = cast(int, self._sockets["input"].getsockopt(zmq.FD))
        self._poller.register(self._sockets["control"], zmq.POLLIN)
        for monitor in monitors:  # a new connection wakes the loop: one from a refused process is dropped at once
            self._poller.register(monitor, zmq.POLLIN)

    def _watch_memory(self) -> None:
        """Past the memory budget, drop the connection of the peer streaming into ZeroMQ, or reset every socket where
        no peer can be named (:class:`BufferGuard`)."""
        action = self._buffers.check()
        if action == "dropped":
            self.counters.peers_dropped += 1
            self._drop_log.warn("peer_dropped", "dropped the connection of a peer streaming an unfinished multipart "
                                                "message past endpoints.max_buffered_mib "
                                                f"({self.config.endpoints.max_buffered_mib} MiB)", time.time_ns())
        elif action == "reset":
            self._reset_sockets()

    def _reset_sockets(self) -> None:
        """Close every socket (libzmq frees what peers' unfinished messages held), bind the same endpoints again.

        Drivers and subscribers reconnect by themselves; a control request in flight gets no reply (its client times
        out), and a reload's reply, if one is pending, is not sent.
        """
        endpoints = {role: list(eps) for role, eps in self.bound.items()}
        self._buffers.peers.forget()
        for sock in self._sockets.values():
            sock.close(linger=0)
        self._sockets.clear()
        time.sleep(0.05)  # let the I/O thread finish closing, so the ports and ipc paths are free again
        release_freed_memory()
        self._reply_pending = False
        self._make_sockets(endpoints)
        self.counters.socket_resets += 1
        self._buffers.reset_done()
        log.warning("sockets reset and bound again (%d so far); memory now %d MiB", self.counters.socket_resets,
                    self._buffers.memory.baseline >> 20)

    def _socket(self, kind: int, rcvhwm: int | None = None, sndhwm: int | None = None) -> zmq.Socket:
        """A socket with its options set; closed again if one is refused (a socket left open hangs ``ctx.term``)."""
        assert self._ctx is not None
        sock = self._ctx.socket(kind)
        try:
            sock.setsockopt(zmq.LINGER, 0)
            sock.setsockopt(zmq.MAXMSGSIZE, SOCKET_MAX_MESSAGE_BYTES)
            if rcvhwm is not None:
                sock.setsockopt(zmq.RCVHWM, rcvhwm)
            if sndhwm is not None:
                sock.setsockopt(zmq.SNDHWM, sndhwm)
            if self._curve is not None:
                self._curve.apply(sock)
        except (zmq.ZMQError, TypeError, ValueError, OverflowError) as err:
            sock.close(linger=0)
            raise ConfigError(f"socket option refused (high-water marks {rcvhwm or sndhwm}): {err}") from err
        return sock

    def close(self) -> None:
        """Close sockets, then the context (never the other way round), the OSC socket and the recorders."""
        self._buffers.peers.forget()
        for sock in self._sockets.values():
            sock.close(linger=0)
        self._sockets.clear()
        if self._curve is not None:
            self._curve.stop()
            self._curve = None
        if self._ctx is not None:
            self._ctx.term()
            self._ctx = None
        for endpoints in self.bound.values():
            for ep in endpoints:  # ZeroMQ leaves ipc socket files behind; a restart would find them stale anyway
                if ep.startswith("ipc://"):
                    Path(ep[len("ipc://"):]).unlink(missing_ok=True)
        self.bound.clear()
        self.osc.close()
        self.livelink.close()
        for rec in self.recorders.values():
            rec.close()

    def __enter__(self) -> DaemonService:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the loop
    def run(self) -> None:
        """Serve until :attr:`stop` is set."""
        while not self.stop.is_set():
            self._watch_memory()
            inp, ctl = self._sockets["input"], self._sockets["control"]
            if self.reload.is_set():
                self.reload.clear()
                if self._loading is None:
                    self.request_reload(None)
                else:
                    log.warning("reload requested while one is in progress: ignored")
            if self._loading is not None and self._loading.settled():
                self._finish_reload()
            timeout = self._poll_timeout_ms()
            rehearse_ns = None if self._cadence is None else self._cadence.due_ns()
            if rehearse_ns is not None:  # whole milliseconds, rounded up: never a busy loop before it
                timeout = min(timeout, max(0, math.ceil((rehearse_ns - time.time_ns()) / 1e6)))
            events = dict(self._poller.poll(int(timeout)))
            now = time.time_ns()
            if inp in events:
                self._tick(now)
            elif self.merger.easing(now):
                self._emit(now, now, now)
            elif rehearse_ns is not None and now >= rehearse_ns:
                self._prewarm(inp, now)
            if ctl in events and not self._reply_pending:
                self._serve_control(ctl)
        log.info("stopping: %d frames in, %d out", self.received.total, self.counters.frames_out.total)

    def _poll_timeout_ms(self) -> float:
        now = time.time_ns()
        timeout: float = IDLE_POLL_MS
        if self._loading is not None:
            timeout = 5.0
        if self.merger.easing(now):
            timeout = min(timeout, 1000.0 / EASE_TICK_HZ)
        elif self.config.merge.stale_policy == "ease" and (t := self.merger.next_stale_ns()) is not None:
            timeout = min(timeout, max(0.0, (t - now) / 1e6) + 1.0)
        return timeout

    def _prewarm(self, inp: zmq.Socket, now: int) -> None:
        """Rehearse for the expected frame, then wait for it: counted once per expected frame in ``prewarmed``,
        however often the wait rehearses again."""
        assert self._cadence is not None  # due only with prewarm on
        self._cadence.rehearsed()
        self.counters.prewarmed += 1
        self._rehearse(now)
        self._await_frame(inp)

    def _await_frame(self, inp: zmq.Socket) -> None:
        """Wait for the frame a rehearsal expects (at most :data:`AWAIT_FRAME_MS`) and serve it at once; the wait naps
        at most :data:`NAP_S` at a time on the input socket's descriptor and rehearses again after each nap that
        brought no frame, so the frame path is never long off the CPU.

        ZeroMQ's descriptor only signals that the socket's state may have changed: ``EVENTS`` says whether a message
        is there, and reading it re-arms the descriptor, so it is read before every nap."""
        deadline = time.monotonic_ns() + AWAIT_FRAME_MS * 1_000_000
        while True:
            if cast(int, inp.getsockopt(zmq.EVENTS)) & zmq.POLLIN:
                self._tick(time.time_ns())
                return
            left = deadline - time.monotonic_ns()
            if left <= 0:
                return  # it did not come: back to the poll over every socket
            if not select.select((self._input_fd,), (), (), min(NAP_S, left / 1e9))[0]:
                self._rehearse(time.time_ns())

    def _tick(self, now: int) -> None:
        """Drain the input socket and send one frame for what it held.

        Every message is validated first (:meth:`_newest_valid`), so each bad one is counted under its own reason
        and only valid frames compete: the newest valid frame of each source wins (older valid ones are
        ``superseded``), and a flood of unknown ids never displaces a known source.
        """
        sock = self._sockets["input"]
        batch: list[bytes] = []  # messages the size of a raw frame, validated together below
        n = 0
        cap, deadline = self.config.endpoints.input_hwm, time.perf_counter_ns() + DRAIN_BUDGET_NS
        # EVENTS before each recv: an empty socket answers a flag, where recv(NOBLOCK) would raise (several us)
        while n < cap and cast(int, sock.getsockopt(zmq.EVENTS)) & zmq.POLLIN:
            if n & 15 == 15 and time.perf_counter_ns() > deadline:
                break  # a flood: send what we have now, drain the rest next tick (output keeps its rate)
            msg = sock.recv()
            n += 1
            self._take(sock, msg, batch, now)
        newest = self._newest_valid(batch, now)
        drained = time.time_ns()  # every frame of this drain had arrived by now: the clocks' receipt time
        t_capture = 0
        # known sources first: a new one may evict a stale source, never one that has just spoken again
        arrived = list(newest.values())
        if len(arrived) > 1:
            arrived.sort(key=lambda fc: fc[0].source not in self.merger)
        for frame, count in arrived:
            self._clamp(frame)
            if not self.merger.update(frame.source, frame.weights, frame.mask, frame.seq, now, received=count,
                                      pose=frame.pose, set_mask=frame.set_mask):
                self._drop("source_cap", f"new source {frame.source!r}: {len(self.merger)} sources tracked "
                                         "(merge.max_sources)", now, count)
                continue
            if count > 1:  # counted once the merger has taken them, so the per-source counts add up to this
                self.counters.drops["superseded"] += count - 1
            self.clocks.observe(frame.source, frame.t_capture_ns, drained)
            captured = self._believable(self.clocks.to_local(frame.source, frame.t_capture_ns), now)
            t_capture = max(t_capture, captured)
            if "raw" in self.recorders:
                self.recorders["raw"].write(frame.weights, captured, frame.pose)
        if t_capture:
            # received by the end of the drain: a frame captured while the tick drained is still "in" before t_in
            self._emit(now, max(now, t_capture, time.time_ns()), t_capture)
        self.received.add(n, now)  # the input's stats after the frame has gone out: nothing before the send needs them
        self.counters.drained(n)
        if t_capture and self._cadence is not None:
            self._cadence.arrived(now)

    def _take(self, sock: zmq.Socket, msg: bytes, batch: list[bytes], now: int) -> None:
        """One received message: a frame-sized one joins ``batch``; the rest of a multipart message is dropped unread,
        a message of the wrong size counted under the reason decoding names."""
        if sock.getsockopt(zmq.RCVMORE):
            while sock.getsockopt(zmq.RCVMORE):
                sock.recv(copy=False)  # dropped unread: no copy of what may be megabytes
            self._drop("multipart", "multipart message: a frame is one single-part message", now)
        elif len(msg) in RAW_SIZES:
            batch.append(msg)
        else:
            self._parse(msg, now)  # the wrong size for a frame: decoding names the reason

    def _newest_valid(self, batch: list[bytes], now: int) -> dict[str, tuple[RawFrame, int]]:
        """Source -> (its newest valid frame, how many valid frames it sent) among ``batch``, in arrival order.

        Every message is validated, each bad one counted under its own reason, so only valid frames compete. A few
        messages are decoded whole; a flood is validated at once (a fraction of a microsecond each) and only the
        frames kept are decoded in full. Sources the merger already tracks always get in; at most ``max_sources``
        new ones do.
        """
        if not batch:
            return {}
        decoded: list[RawFrame | None] | None = None
        if len(batch) <= DECODE_EACH_UP_TO:
            decoded = [self._parse(msg, now) for msg in batch]
            sources = [None if f is None else f.source for f in decoded]
        else:
            sources = self._batch_sources(batch, now)
        seen: dict[str, tuple[int, int]] = {}  # source -> (index of its newest valid frame, valid frames)
        new_sources = 0
        for i, source in enumerate(sources):
            if source is None:
                continue
            got = seen.get(source)
            if got is None and source not in self.merger:
                if new_sources >= self.config.merge.max_sources:
                    self._drop("source_cap", "more new sources in one tick than merge.max_sources", now)
                    continue
                new_sources += 1
            seen[source] = (i, got[1] + 1 if got else 1)
        newest = {}
        for source, (i, count) in seen.items():
            frame = decoded[i] if decoded is not None else self._parse(batch[i], now)
            if frame is not None:  # always: it passed the same checks above
                newest[source] = (frame, count)
                self._last_frame = batch[i]
        return newest

    def _batch_sources(self, batch: list[bytes], now: int) -> list[str | None]:
        """Each message's source id, None for one that fails a check (counted under its reason): the checks of
        :func:`raw_batch_checks`, a layout (with or without a pose block, a set mask) at a time."""
        ok = np.zeros(len(batch), bool)
        padded = [b""] * len(batch)
        for size, (pose, set_mask) in RAW_LAYOUTS.items():
            at = [i for i, msg in enumerate(batch) if len(msg) == size]
            if at:
                frames, good = raw_batch_checks(b"".join(batch[i] for i in at), pose=pose, set_mask=set_mask)
                ok[at] = good
                for i, source in zip(at, frames["source"].tolist(), strict=True):
                    padded[i] = source
        sources: list[str | None] = []
        for i, msg in enumerate(batch):
            if not ok[i]:
                self._parse(msg, now)  # decoding names the reason, and counts it
                sources.append(None)
                continue
            try:
                sources.append(decode_source(padded[i]))
            except ProtocolError as err:
                self._drop(err.reason, str(err), now)
                sources.append(None)
        return sources

    def _parse(self, msg: bytes, now: int) -> RawFrame | None:
        """The frame in ``msg``, or None (counted and logged under the reason) when it is not a valid one."""
        try:
            return RawFrame.from_bytes(msg)
        except ProtocolError as err:
            self._drop(err.reason, str(err), now)
        except ValueError as err:  # a check the decoder missed: still the input's fault, never the daemon's end
            self._drop("malformed", str(err), now)
        return None

    def _clamp(self, frame: RawFrame) -> None:
        """Finite weights out of [0, 1] are clamped in place, the frame kept and counted."""
        w = frame.weights
        if _out_of_range(w):
            np.clip(w, 0.0, 1.0, out=w)
            self.counters.clamped_frames += 1

    def _believable(self, t_capture: int, now: int) -> int:
        if abs(t_capture - now) <= CLOCK_TOLERANCE_NS:
            return t_capture
        self.counters.bad_timestamps += 1
        return now

    def _drop(self, reason: str, message: str, now: int, frames: int = 1) -> None:
        self.counters.drops[reason] += frames
        self._drop_log.warn(reason, message, now)

    def _emit(self, now: int, t_in: int, t_capture: int) -> None:
        x, mask, set_mask = self.merger.merged_with_intent(now)
        c = self.filter(x, now / 1e9, set_mask)
        pose = self._pose_smoothing(self.merger.merged_pose(now), self.filter.smoothing, now / 1e9)
        self._seq += 1
        t_out = time.time_ns()
        data = encode_corrected(self.config.stream, self._seq, c.raw, c.corrected, c.distance_raw,
                                c.distance_corrected, c.mode, c.alpha, mask, t_capture, t_in, t_out, pose=pose,
                                set_mask=c.set_mask)
        self._sockets["output"].send(data, zmq.NOBLOCK, copy=False)
        if self.osc.send(c.corrected, c.distance_raw, c.distance_corrected, pose, t_capture):
            self._drop_log.warn("osc", "OSC send failed (is the receiver running?)", now)
        self.livelink.send(c.corrected, pose, t_capture)
        if "corrected" in self.recorders:
            self.recorders["corrected"].write(c.corrected, t_capture, pose)
        natural_raw = self.filter.natural(c.distance_raw)
        if natural_raw is not None:
            self.counters.natural.add(natural_raw, bool(self.filter.natural(c.distance_corrected)))
        self.counters.frames_out.add(1, t_out)
        self.counters.processing.add(t_out - t_in)
        self.counters.end_to_end.add(t_out - t_capture)

    def _rehearse(self, now: int) -> None:
        """The frame path on the last frame received, into scratch: the drain's socket check, decode, range check,
        merge, filter and encode, as :meth:`_tick` runs them, with every result dropped and no state touched (sources,
        smoothing, sequence numbers, counters, recorders, outputs). The pose is left out: its smoothing keeps state,
        and most sources send none."""
        assert self._last_frame is not None  # due only after a frame went out
        self._sockets["input"].getsockopt(zmq.EVENTS)
        _out_of_range(RawFrame.from_bytes(self._last_frame).weights)
        x, mask, set_mask = self.merger.merged_with_intent(now, keep=False)
        c = self.filter(x, now / 1e9, set_mask, keep=False)
        encode_corrected(self.config.stream, self._seq + 1, c.raw, c.corrected, c.distance_raw, c.distance_corrected,
                         c.mode, c.alpha, mask, now, now, now, set_mask=c.set_mask)

    def _serve_control(self, sock: zmq.Socket) -> None:
        try:
            data = sock.recv(zmq.NOBLOCK)
        except zmq.Again:
            return
        while sock.getsockopt(zmq.RCVMORE):  # REP must still answer once: ignore extra parts
            sock.recv()
        reply = self.control.handle_bytes(data)
        if reply is None:
            self._reply_pending = True
            self._poller.unregister(sock)  # no new request until the deferred reply is sent
        else:
            sock.send(reply)

    # --- reload
    def request_reload(self, model: str | None) -> None:
        """Load ``model`` (default: the configured one) in a background thread; swapped in between frames."""
        if self._loading is not None:
            raise ControlError("a reload is already in progress", code="busy")
        path = model if model is not None else self.config.model
        self._loading = Reload(path)
        log.info("reloading model from %s", path or "the bundled default")

    def _finish_reload(self) -> None:
        assert self._loading is not None
        loaded, self._loading = self._loading.result(), None
        old = self.filter.manifold.version
        if isinstance(loaded, Manifold):
            try:
                self.filter.swap_model(loaded)
            except ValueError as err:
                loaded = err
        if isinstance(loaded, Manifold):
            self.osc.set_regions(len(loaded.regions))
            self.counters.natural.clear()
            log.info("model reloaded: %s -> %s", old, loaded.version)
            reply: dict[str, Any] | ControlError = {"model": loaded.version, "previous": old}
        else:
            log.error("model reload failed, still serving %s: %s", old, loaded)
            reply = ControlError(f"reload failed, still serving {old}: {loaded}", "model", code="reload_failed")
        if self._reply_pending:
            ctl = self._sockets["control"]
            ctl.send(self.control.rpc.deferred_reply(reply))
            self._reply_pending = False
            self._poller.register(ctl, zmq.POLLIN)

    # --- what the control channel reports
    def stats(self) -> dict[str, Any]:
        now = time.time_ns()
        return {"uptime_s": round((now - self._started_ns) / 1e9, 3), "frames_in": self.received.total,
                "rate_in_hz": round(self.received.rate(now), 1), "sources": self.clocks.report(self.merger.report(now)),
                "forgotten_sources": dict(self.merger.forgotten),
                **self.counters.report(now), "peers_refused": self._buffers.peers.refused,
                "osc_errors": self.osc.errors,
                "model": self.filter.manifold.version,
                "udp_targets": self.osc.report() + self.livelink.report(),
                "curve_refused": self._curve.clients.refused if self._curve is not None else 0}

    def start_recording(self, path: str) -> dict[str, Any]:
        if "corrected" in self.recorders:
            raise ControlError(f"already recording the corrected frames to {self.recorders['corrected'].path} "
                               "(record_stop first)", "path", code="busy")
        self.recorders["corrected"] = TakeRecorder(path, new_file=True)
        log.info("recording the corrected frames to %s", path)
        return {"record": str(path)}

    def stop_recording(self) -> dict[str, Any]:
        recorder = self.recorders.pop("corrected", None)
        if recorder is None:
            raise ControlError("not recording the corrected frames (record_start first)", code="not_recording")
        recorder.close()
        return {"record": str(recorder.path), "frames": recorder.rows}

    def served(self) -> dict[str, Any]:
        tcp = any(ep.startswith("tcp://") for eps in self.bound.values() for ep in eps)
        return {"endpoints": self.bound, "tcp": tcp, "osc": [f"{t.host}:{t.port}" for t in self.config.osc],
                "livelink": [f"{t.host}:{t.port}" for t in self.config.livelink]}

    def info(self) -> dict[str, Any]:
        path = self.filter.manifold.path
        return {"stream": self._stream, "endpoints": self.bound, "pid": os.getpid(),
                "model_path": None if path is None else str(Path(path).resolve()),
                "osc": [f"{t.host}:{t.port}" for t in self.config.osc],
                "livelink": [f"{t.host}:{t.port} ({t.subject})" for t in self.config.livelink],
                "record": {k: str(r.path) for k, r in self.recorders.items()}, **self.response_report()}

    def response_report(self) -> dict[str, Any]:
        """The responses, and which one each output target sends through (``ctl get``)."""
        uses = {f"{kind} {t.host}:{t.port}": t.response for kind, targets in
                (("osc", self.config.osc), ("livelink", self.config.livelink)) for t in targets}
        return {"responses": self.responses.report(), "target_responses": uses}
