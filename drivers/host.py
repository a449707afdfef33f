"""The driver host: runs one driver and publishes its frames on the daemon's input socket.

Everything that is not particular to a device lives here, so a driver holds only its device hooks:

* each :class:`~onmodel.drivers.base.DriverFrame` updates the host's copy of the driver's channels, and the host
  publishes that whole state as an :class:`onmodel.wire.RawFrame` (mask = the driver's channels, set mask = those
  channels when the driver's ``intent`` is "set", none when "estimated", absent when it does not say; the host's own
  sequence numbers, and the last pose the driver gave, if any) through a ZeroMQ PUB that *connects* (the daemon
  binds; ZeroMQ reconnects by itself, the host logs when the daemon comes and goes);
* ``max_rate_hz`` coalesces bursts: at most one frame per interval, always the latest state, never a stale one;
* an event-driven driver (``rate_hz`` None: MIDI faders, buttons, a controller that sends on change) is silent
  while its values hold, and the daemon takes a silent source for a lost one (stale after ``merge.stale_timeout_s``,
  0.5 s by default, then eased to neutral): so the host re-publishes the held state every ``keepalive_s`` (0.2 s)
  while the driver is silent, and the values hold as long as the driver runs; when it stops, they go stale;
* hot-plug: a ``DeviceError`` from open ("absent") or read ("unplugged") closes the driver and retries with
  exponential backoff, logging "waiting for device…" once and "device back" when it returns;
* ``DriverFrame.commands`` go to the daemon's control socket (REQ, JSON) from a background thread, so a slow or
  absent daemon never stalls the frame stream;
* :meth:`Host.run` returns when ``stop`` is set (the CLI's SIGTERM/SIGINT handlers set it) or the driver ends.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zmq
from zmq.utils.monitor import recv_monitor_message

from onmodel import rpc
from onmodel.drivers.base import Driver, DriverFrame
from onmodel.errors import DeviceError, RequestError, RequestTimeout, SecurityError
from onmodel.keys import ClientKeys
from onmodel.net import JsonRequester, is_local
from onmodel.pose import Pose
from onmodel.schema import INDEX, N_CHANNELS, mask_of
from onmodel.wire import SOURCE_ID_BYTES, RawFrame

log = logging.getLogger(__name__)

#: How long one read may block, so the host notices ``stop`` promptly even when a device is silent.
POLL_S = 0.1
_HANDSHAKE_FAILED = (zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
                     | zmq.EVENT_HANDSHAKE_FAILED_AUTH)
#: How often an event-driven driver's held state is re-published while it is silent (HostConfig.keepalive_s).
KEEPALIVE_S = 0.2
#: Frames queued for a daemon that is slow to read; beyond this the oldest matter less than dropping new ones.
SEND_HWM = 64


@dataclass
class HostConfig:
    """How the host publishes. ``max_rate_hz`` None or 0 means no limit."""

    input_endpoint: str
    control_endpoint: str | None
    source_id: str
    max_rate_hz: float | None = None
    retry_initial_s: float = 0.25
    retry_max_s: float = 5.0
    control_timeout_s: float = 2.0
    #: Between attempts to reach an absent daemon. Kept short (and each TCP attempt bounded by
    #: ``connect_timeout_ms``) so frames flow again within about half a second of a cut network link returning.
    reconnect_ivl_ms: int = 100
    reconnect_ivl_max_ms: int = 250
    connect_timeout_ms: int = 250
    #: ZMTP heartbeats: a connection whose peer stays silent past the timeout (a cut link; TCP alone would retry for
    #: minutes) is closed with the frames queued on it, which would be stale, and made again.
    heartbeat_ivl_ms: int = 250
    heartbeat_timeout_ms: int = 1000
    curve: ClientKeys | None = None
    #: Seconds added to every capture time, as a host whose clock runs that far ahead would stamp them: lets a test
    #: (or a person checking a stage) see that the daemon's per-source clock estimate takes it out again.
    clock_offset_s: float = 0.0
    #: An event-driven driver's held state is published again after this many silent seconds (0: never), so the
    #: daemon does not take the silence for a lost source; well under its default stale timeout of 0.5 s.
    keepalive_s: float = KEEPALIVE_S

    def __post_init__(self) -> None:
        if self.max_rate_hz is not None and (not math.isfinite(self.max_rate_hz) or self.max_rate_hz < 0):
            raise ValueError(f"max rate must be a non-negative number of Hz, got {self.max_rate_hz}")
        if not math.isfinite(self.clock_offset_s) or abs(self.clock_offset_s) > 86400:
            raise ValueError(f"clock offset must be a number of seconds within a day, got {self.clock_offset_s}")
        if not (math.isfinite(self.keepalive_s) and self.keepalive_s >= 0):
            raise ValueError(f"keep-alive must be a non-negative number of seconds, got {self.keepalive_s}")
        if not 0 < self.retry_initial_s <= self.retry_max_s:
            raise ValueError("retry delays must satisfy 0 < initial <= max")
        RawFrame(source=self.source_id, seq=0, weights=np.zeros(N_CHANNELS))  # the wire's rule for source ids
        remote = [ep for ep in (self.input_endpoint, self.control_endpoint) if ep and not is_local(ep)]
        if remote and self.curve is None:  # the same rule as the daemon's binds: off the machine only with CURVE
            raise SecurityError(f"refusing to send frames or commands to {', '.join(remote)} in plaintext: not a "
                                "loopback address. Give the daemon's key and ours (--curve-server-key server.key "
                                "--curve-key client.key_secret), or use a local endpoint.")


@dataclass
class HostStats:
    """Counters of one run, logged when it ends."""

    frames_read: int = 0
    frames_sent: int = 0
    frames_coalesced: int = 0  # merged into a later frame by the rate limit
    frames_dropped: int = 0  # the send queue was full
    frames_kept_alive: int = 0  # an event-driven driver's held state, published again while it was silent
    commands_sent: int = 0
    device_losses: int = 0
    last_error: str | None = field(default=None, repr=False)


def default_source_id(driver_name: str, pid: int) -> str:
    """``<driver>-<pid>``, shortened to fit the wire's source field."""
    suffix = f"-{pid}"
    return driver_name.encode("utf-8")[: SOURCE_ID_BYTES - len(suffix)].decode("utf-8", "ignore") + suffix


def control_request(command: str) -> dict[str, object]:
    """The JSON control request for a device command such as ``"mode:toggle"`` (docs/protocol.md)."""
    return rpc.request(command)


class ControlForwarder:
    """Sends device commands to the daemon's control socket (REQ/JSON) from its own thread.

    A REQ socket is lock-step: when a reply does not come within the timeout the socket is dropped and a fresh one
    made, and that command is logged as lost (a button press is not worth replaying late).
    """

    def __init__(self, ctx: zmq.Context, endpoint: str, timeout_s: float, stats: HostStats,
                 curve: ClientKeys | None = None) -> None:
        self._ctx, self._endpoint, self._timeout_ms = ctx, endpoint, int(timeout_s * 1000)
        self._curve = curve
        self._stats = stats
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="onmodel-control", daemon=True)
        self._thread.start()

    def send(self, command: str) -> None:
        self._queue.put(command)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=self._timeout_ms / 1000 + 1)

    def _run(self) -> None:
        configure = self._curve.apply if self._curve is not None else None
        with JsonRequester(self._endpoint, self._timeout_ms / 1000, self._ctx, configure) as req:
            while (command := self._queue.get()) is not None:
                try:
                    reply = req.request(control_request(command))
                except RequestError as err:
                    log.warning("control: reply to %r: %s", command, err)
                    continue
                except RequestTimeout as err:
                    log.warning("control: %s; command %r lost", err, command)
                    continue
                self._stats.commands_sent += 1
                if isinstance(reply, dict) and reply.get("ok") is False:
                    log.warning("control: daemon refused %r: %s", command, reply.get("error", reply))
                else:
                    log.info("control: %r -> %s", command, reply)


class Host:
    """Runs one driver: reads it, publishes RawFrames, survives unplugging, forwards commands."""

    def __init__(self, driver: Driver, config: HostConfig, context: zmq.Context | None = None) -> None:
        self.driver, self.config = driver, config
        self.stats = HostStats()
        self._ctx = context or zmq.Context.instance()
        self._weights = np.zeros(N_CHANNELS, np.float32)
        self._pose: Pose | None = None  # the last pose the driver gave: published with every frame, like weights
        self._seq = 0
        self._clock_offset_ns = round(config.clock_offset_s * 1e9)
        self._mask_for: tuple[tuple[str, ...], int] = ((), 0)
        self._index_cache: dict[tuple[str, ...], np.ndarray] = {}

    # -- the loop ------------------------------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> HostStats:
        """Publish until ``stop`` is set or the driver ends. Returns the run's counters."""
        pub = self._ctx.socket(zmq.PUB)
        pub.setsockopt(zmq.SNDHWM, SEND_HWM)
        pub.setsockopt(zmq.XPUB_NODROP, 1)  # a full queue raises Again, so the drop is counted, not silent
        pub.setsockopt(zmq.IMMEDIATE, 1)  # no queueing for a daemon that is not there: those frames would be stale
        pub.setsockopt(zmq.RECONNECT_IVL, self.config.reconnect_ivl_ms)
        pub.setsockopt(zmq.RECONNECT_IVL_MAX, self.config.reconnect_ivl_max_ms)
        pub.setsockopt(zmq.CONNECT_TIMEOUT, self.config.connect_timeout_ms)
        pub.setsockopt(zmq.HEARTBEAT_IVL, self.config.heartbeat_ivl_ms)
        pub.setsockopt(zmq.HEARTBEAT_TIMEOUT, self.config.heartbeat_timeout_ms)
        # ...and the kernel gives up on what it could not deliver by then, rather than sending it when the link is back:
        # frames seconds old, arriving behind newer ones on the new connection
        pub.setsockopt(zmq.TCP_MAXRT, self.config.heartbeat_timeout_ms)
        pub.setsockopt(zmq.LINGER, 500)  # let the last frames out on a clean exit, but never hang on one
        if self.config.curve is not None:
            self.config.curve.apply(pub)
        monitor = pub.get_monitor_socket(zmq.EVENT_CONNECTED | zmq.EVENT_DISCONNECTED | _HANDSHAKE_FAILED)
        pub.connect(self.config.input_endpoint)
        log.debug("publishing %s as %r to %s", self.driver.name or type(self.driver).__name__, self.config.source_id,
                 self.config.input_endpoint)
        control = (ControlForwarder(self._ctx, self.config.control_endpoint, self.config.control_timeout_s,
                                    self.stats, self.config.curve) if self.config.control_endpoint else None)
        try:
            self._serve(pub, monitor, control, stop)
        finally:
            self.driver.close()
            if control is not None:
                control.close()
            pub.disable_monitor()
            monitor.close(linger=0)
            pub.close()
            log.info("host stopped: %s", self.stats)
        return self.stats

    def _serve(self, pub: zmq.Socket, monitor: zmq.Socket, control: ControlForwarder | None,
               stop: threading.Event) -> None:
        delay = self.config.retry_initial_s
        outage_since: float | None = None
        interval = 1.0 / self.config.max_rate_hz if self.config.max_rate_hz else 0.0
        while not stop.is_set():
            try:
                self.driver.open()
            except DeviceError as err:
                if outage_since is None:
                    outage_since = time.monotonic()
                    log.warning("waiting for device… (%s)", err)
                else:
                    log.debug("device still absent, retrying in %.2f s (%s)", delay, err)
                self.stats.last_error = str(err)
                stop.wait(delay)
                delay = min(delay * 2, self.config.retry_max_s)
                continue
            if outage_since is not None:
                log.warning("device back after %.1f s", time.monotonic() - outage_since)
                outage_since = None
            else:
                log.info("device open")
            delay = self.config.retry_initial_s
            try:
                ended = self._pump(pub, monitor, control, stop, interval)
            except DeviceError as err:
                self.stats.device_losses += 1
                self.stats.last_error = str(err)
                log.warning("device lost: %s; waiting for device…", err)
                outage_since = time.monotonic()
                self.driver.close()
                stop.wait(delay)
                continue
            if ended:
                log.info("driver ended")
                return

    def _pump(self, pub: zmq.Socket, monitor: zmq.Socket, control: ControlForwarder | None,
              stop: threading.Event, interval: float) -> bool:
        """Read and publish until stop (False) or the driver's end (True). DeviceError when it is unplugged."""
        pending: DriverFrame | None = None  # read but not yet published (rate limit)
        next_send = next_monitor = 0.0
        last_sent: float | None = None  # when the state last went out (None: nothing to hold yet)
        while not stop.is_set():
            if time.monotonic() >= next_monitor:  # connection news is for the log: no need to look every frame
                self._log_connection(monitor)
                next_monitor = time.monotonic() + POLL_S
            timeout = POLL_S
            if pending is not None:
                timeout = min(timeout, max(0.0, next_send - time.monotonic()))
            try:
                frame = self.driver.read(timeout)
            except EOFError:
                if pending is not None and not stop.wait(max(0.0, next_send - time.monotonic())):
                    self._publish(pub, pending)  # the end's state goes out too, when the rate limit allows
                return True
            if frame is not None:
                self.stats.frames_read += 1
                self._apply(frame)
                if control is not None:
                    for command in frame.commands:
                        control.send(command)
                if frame.values or frame.pose is not None:
                    if pending is not None:
                        self.stats.frames_coalesced += 1
                    pending = frame
            now = time.monotonic()
            if pending is not None and now >= next_send:
                self._publish(pub, pending)
                pending = None
                last_sent, next_send = now, now + interval
            elif pending is None and last_sent is not None and self._keeps_alive() and \
                    now - last_sent >= self.config.keepalive_s:
                self._publish(pub, DriverFrame(values={}, t_capture_ns=time.time_ns()))  # the held state, now
                self.stats.frames_kept_alive += 1
                last_sent = now
        return False

    def _keeps_alive(self) -> bool:
        """Whether silence means "held" (an event-driven driver) rather than "lost" (a camera that stopped)."""
        return self.driver.rate_hz is None and self.config.keepalive_s > 0

    # -- frames --------------------------------------------------------------------------------------------------

    def _apply(self, frame: DriverFrame) -> None:
        if frame.pose is not None:
            self._pose = frame.pose
        values = frame.values
        if not values:
            return
        keys = tuple(values)
        index = self._index_cache.get(keys)
        if index is None:  # a device sends the same channels frame after frame: look their indices up once
            index = self._index_cache[keys] = np.array([INDEX[k] for k in keys], np.intp)
            if len(self._index_cache) > 1024:  # a driver that sends ever new key sets: bound the cache
                self._index_cache.clear()
        got = np.fromiter(values.values(), np.float32, len(keys))
        np.maximum(got, 0.0, out=got)  # two ufuncs cost less than np.clip's dispatch on 52 values
        self._weights[index] = np.minimum(got, 1.0, out=got)

    def _mask(self) -> int:
        channels = self.driver.channels
        if self._mask_for[0] is not channels:  # a driver may change its channels (a reloaded mapping)
            self._mask_for = (channels, mask_of(channels))
        return self._mask_for[1]

    def _set_mask(self, mask: int) -> int | None:
        intent = self.driver.intent
        return None if intent is None else mask if intent == "set" else 0

    def encode(self, frame: DriverFrame) -> bytes:
        """The wire bytes of the current state, stamped with ``frame``'s capture time; advances the sequence."""
        mask = self._mask()
        data = RawFrame(source=self.config.source_id, seq=self._seq, weights=self._weights, mask=mask,
                        t_capture_ns=frame.t_capture_ns + self._clock_offset_ns, pose=self._pose,
                        set_mask=self._set_mask(mask)).to_bytes()
        self._seq += 1
        return data

    def _publish(self, pub: zmq.Socket, frame: DriverFrame) -> None:
        data = self.encode(frame)
        try:
            pub.send(data, zmq.NOBLOCK)
        except zmq.Again:
            self.stats.frames_dropped += 1
            return
        self.stats.frames_sent += 1

    def _log_connection(self, monitor: zmq.Socket) -> None:
        while monitor.poll(0):
            event = recv_monitor_message(monitor)
            endpoint = event.get("endpoint", b"")
            where = endpoint.decode() if isinstance(endpoint, bytes) else str(endpoint)
            if event["event"] == zmq.EVENT_CONNECTED:
                log.info("connected to daemon at %s", where)
            elif event["event"] == zmq.EVENT_DISCONNECTED:
                log.warning("daemon at %s went away; reconnecting", where)
            elif event["event"] & _HANDSHAKE_FAILED:
                log.warning("daemon at %s refused the connection handshake (CURVE keys missing or not allowed?)",
                            where)
