"""What every studio page shares, and the answers to the page's messages (docs/studio.md).

:class:`Studio` holds the sliders the user set, the pins and the live embedding, and talks to the daemon and the
refinement service through :mod:`.links`; each page is one :class:`Page` with its own sender, so a slow page drops old
frames instead of holding up the others. The routes are :mod:`.app`'s, the token and origin rules :mod:`.access`'s.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from aiohttp import web

from onmodel.bookmarks import EXPORT_NAME_COLUMN
from onmodel.errors import OnmodelError, RequestError, RequestTimeout
from onmodel.logs import RateLimitedLog
from onmodel.memory import release_freed_memory
from onmodel.paths import bundled_takes
from onmodel.schema import ALL_CHANNELS_MASK, ARKIT_NAMES, INDEX, N_CHANNELS, mask_of, names_in_mask
from onmodel.takes import Take, take_csv
from onmodel.viewer.studio import timeline
from onmodel.viewer.studio.links import DaemonLink, RefineLink
from onmodel.viewer.studio.protocol import MessageError, Request, error_message, parse, slider_groups
from onmodel.viewer.studio.take_reads import TakeReads
from onmodel.viewer.studio.work import MAX_IN_FLIGHT, PageWork
from onmodel.wire import CorrectedFrame, Mode

log = logging.getLogger(__name__)
#: Pages that do not read their answers, logged once a second at most (a page can provoke it at will).
_unread = RateLimitedLog(log, "studio")

STATIC_DIR = Path(__file__).resolve().parent / "static"
#: While the user holds sliders the studio re-sends them this often, well inside the daemon's stale timeout
#: (0.5 s by default), so a held face stays and other sources do not take those channels back.
KEEPALIVE_S = 0.2
STATUS_INTERVAL_S = 1.0
#: The neighbourhood the Refine button embeds: faces sampled, map cells a side.
EMBED_SIZE, EMBED_GRID = 30, 48
PREVIEW_MUSCLES = 5
#: Requests that wait on the refinement service or the disk: answered from a task of their own, so slider messages
#: that come after them are not held up (each answer carries its id).
BACKGROUND = frozenset({"refine", "reembed", "previews", "compare_start", "load_take", "bookmark.add",
                        "bookmark.list", "bookmark.rename", "bookmark.delete"}) | timeline.BACKGROUND
#: Per-region distance used when the model's manifest has no calibrated natural threshold.
FALLBACK_THRESHOLD = 0.5
_MODE_NAMES = {Mode.OFF: "off", Mode.PROJECT: "project", Mode.BLEND: "blend", Mode.PINNED: "pinned"}


@dataclass(frozen=True)
class Threshold:
    """Per-region distance below which a face counts as natural, and where the figure comes from."""

    values: dict[str, float]
    source: str


def natural_threshold(state: dict[str, Any]) -> Threshold:
    """Per region, the distance up to which a face counts as natural, with where the figure comes from: the band the
    daemon reports for the model it runs (``get``'s ``natural_band``), else :data:`FALLBACK_THRESHOLD`."""
    regions = [str(r) for r in state.get("regions") or []]
    band = state.get("natural_band")
    if isinstance(band, dict) and regions and all(isinstance(band.get(r), int | float) for r in regions):
        return Threshold({r: float(band[r]) for r in regions},
                         f"the calibrated natural band of model {state.get('model')}")
    return Threshold({r: FALLBACK_THRESHOLD for r in regions},
                     f"fallback {FALLBACK_THRESHOLD:g} (model {state.get('model')} has no calibrated natural band)")


def frame_for(text: str, page: Page) -> str:
    """A frame's JSON text with ``input``, the id of the page's newest input it (or an earlier frame) carried: a
    field spliced onto the shared text rather than the frame encoded again per page."""
    return f'{text[:-1]}, "input": {page.acked_input}}}'


def _superseded(op: str, request_id: int | None) -> dict[str, Any]:
    """The answer to a request a newer one of the same kind replaced before it was answered."""
    return {"type": "reply", "op": op, "superseded": True, **({"id": request_id} if request_id else {})}


def _round(values: np.ndarray | list[float], digits: int = 4) -> list[float | None]:
    return [round(float(v), digits) if math.isfinite(float(v)) else None for v in values]


class Page:
    """One connected page: its socket, the newest frame it has not been sent yet, its queue of answers, and its own
    count of inputs (each page numbers its messages itself, so each is acknowledged on its own)."""

    def __init__(self, ws: web.WebSocketResponse) -> None:
        self.ws = ws
        self.outbox: asyncio.Queue[str] = asyncio.Queue(maxsize=256)
        self.frame: str | None = None
        self.wake = asyncio.Event()
        #: The id of this page's newest input the studio published, and of the newest a corrected frame carried.
        self.last_input = 0
        self.acked_input = 0
        #: The id of this page's newest message taken in: messages are handled in order, so every state sent to the
        #: page after it includes it (the page re-applies the edits it sent later on top of an older state).
        self.seen = 0
        self.work = PageWork()

    def send(self, message: dict[str, Any]) -> None:
        try:
            self.outbox.put_nowait(json.dumps(message, allow_nan=False))
        except asyncio.QueueFull:  # a page that reads nothing loses answers, never the server's memory
            _unread.warn("unread", "a page is not reading its answers: dropping one")
        self.wake.set()

    def offer_frame(self, text: str) -> None:
        self.frame = text  # only the newest counts
        self.wake.set()

    async def pump(self) -> None:
        """Send answers in order and the newest frame, until the socket closes."""
        while not self.ws.closed:
            await self.wake.wait()
            self.wake.clear()
            while not self.outbox.empty():
                await self.ws.send_str(self.outbox.get_nowait())
            if self.frame is not None:
                text, self.frame = self.frame, None
                await self.ws.send_str(text)


class Studio:
    """What every page shares, and the handlers of the page's messages."""

    def __init__(self, daemon: DaemonLink, refine: RefineLink, threshold: Threshold, bookmarks_db: str | None) -> None:
        self.daemon, self.refine, self.threshold = daemon, refine, threshold
        self.pages: set[Page] = set()
        self.values = np.zeros(N_CHANNELS, np.float32)
        self.mask = 0
        #: The channels a person holds with a slider or a pin: set (the manifold keeps them); the rest of ``mask``
        #: (a random face, a take's frame, a decoded point) is an estimate it denoises.
        self.set_mask = 0
        self.pins: dict[str, float] = {}
        self.mode = "project"
        self.alpha = 0.5
        self.frame: CorrectedFrame | None = None
        self.embedding: dict[str, Any] | None = None
        #: Whether the sliders hold a face decoded from the embedding (then a bookmark keeps it with its source).
        self.refined = False
        #: Capture time of each recent studio frame -> the newest input of each page it carried; the corrected frame
        #: that carries it repeats that capture time, which is how a page learns its input is in.
        self._inputs: dict[int, dict[Page, int]] = {}
        self.status: dict[str, Any] = {"daemon": {"up": False}, "refine": {"up": False}}
        self.bookmarks_db = bookmarks_db
        self.take_reads = TakeReads()
        self._decode_pending: tuple[Page, Request] | None = None
        self._decode_task: asyncio.Task[None] | None = None
        self.handlers: dict[str, Callable[[Page, Request], Awaitable[dict[str, Any] | None]]] = {
            "ping": self._ping, "set": self._set, "face": self._face, "release": self._release, "pin": self._pin,
            "mode": self._mode, "preset": self._preset, "load_take": self._load_take, "refine": self._refine,
            "reembed": self._reembed, "decode": self._decode, "previews": self._previews,
            "compare_start": self._compare_start, "bookmark.add": self._bookmark_add,
            "bookmark.list": self._bookmark_list, "bookmark.rename": self._bookmark_rename,
            "bookmark.delete": self._bookmark_delete,
        }
        self.timeline = timeline.Timeline(daemon, reads=self.take_reads)
        self.handlers.update(self.timeline.handlers)

    # --- the page's messages
    async def handle(self, page: Page, text: str) -> None:
        """Answer one message; every failure becomes an ``error`` message, never an exception."""
        try:
            request = parse(text)
        except MessageError as err:
            page.send(err.reply())
            return
        page.seen = max(page.seen, request.id or 0)
        if request.type in BACKGROUND:  # slow requests run beside the sliders, which must never wait on them
            handler = self.handlers[request.type]
            if not page.work.start(request.type, request.id, lambda: self.answer(page, request, handler),
                                   lambda old_id: page.send(_superseded(request.type, old_id))):
                page.send(error_message("busy", f"{MAX_IN_FLIGHT} slow requests of this page are unanswered yet: "
                                                "wait for their answers", None, request.id, request.type))
        else:
            await self.answer(page, request, self.handlers[request.type])

    def leave(self, page: Page) -> None:
        """``page`` has gone: nothing it asked for runs on (its decode waiting included)."""
        self.pages.discard(page)
        page.work.cancel()
        if self._decode_pending is not None and self._decode_pending[0] is page:
            self._decode_pending = None

    async def answer(self, page: Page, r: Request,
                     handler: Callable[[Page, Request], Awaitable[dict[str, Any] | None]]) -> None:
        """Run ``handler`` and send its reply (None: no reply) or the error it raised, in words."""
        try:
            reply = await handler(page, r)
        except MessageError as err:
            page.send(err.reply(r.type, r.id))  # a handler's refusal rarely knows the id: the request does
            return
        except RequestTimeout as err:
            code, message, field = "service_down", str(err), None
        except RequestError as err:
            code, message, field = err.code, str(err), err.field
        except OnmodelError as err:
            code, message, field = "refused", str(err), None
        except Exception as err:  # a bug of ours must not take the server down: report it, keep serving
            log.exception("studio: %s failed", r.type)
            code, message, field = "internal", f"internal error: {err!r}", None
        else:
            if reply is not None:
                page.send({"type": "reply", "op": r.type, **({"id": r.id} if r.id else {}), **reply})
            return
        page.send(error_message(code, message, field, r.id, r.type))

    async def _ping(self, page: Page, r: Request) -> dict[str, Any]:
        return {"t": r.fields.get("t")}

    async def _set(self, page: Page, r: Request) -> None:
        self.refined = False
        if r.fields.get("replace"):  # exactly these channels from now on (undo): the others are released
            self.values[:] = 0
            self.mask = self.set_mask = 0
        for name, value in r.fields["values"].items():
            self.values[INDEX[name]] = value
            if name in self.pins:
                self.pins[name] = value
        self.mask |= mask_of(r.fields["values"])
        self.set_mask |= mask_of(r.fields["values"])
        if set(r.fields["values"]) & set(self.pins):
            await self._apply_filter()
        self._publish(page, r.id)

    async def _face(self, page: Page, r: Request) -> None:
        self.refined = False
        await self.set_face(np.asarray(r.fields["face"], np.float32), page, r.id)

    async def set_face(self, face: np.ndarray, page: Page | None = None, input_id: int | None = None) -> None:
        """Drive every channel with ``face`` (a random face, a take's frame, a bookmark, a decoded point); the frame
        acknowledges ``page``'s input ``input_id`` when given."""
        self.values[:] = face
        self.mask = ALL_CHANNELS_MASK
        self.set_mask = mask_of(self.pins)
        if self.pins:
            self.pins = {name: float(face[INDEX[name]]) for name in self.pins}
            await self._apply_filter()
        self._publish(page, input_id)

    async def _release(self, page: Page, r: Request) -> dict[str, Any]:
        self.refined = False
        self.values[:] = 0
        self._publish(page, r.id)  # one last frame of zeros: the face is neutral now, not once the source goes stale
        self.mask = self.set_mask = 0
        had_pins, self.pins = bool(self.pins), {}
        if had_pins:
            await self._apply_filter()
        return self.state(page)

    async def _pin(self, page: Page, r: Request) -> dict[str, Any]:
        name = r.fields["name"]
        if r.fields["pinned"]:
            i = INDEX[name]
            if not self.mask >> i & 1 and self.frame is not None:  # pinning what another source set: keep that
                self.values[i] = self.frame.raw[i]
            self.pins[name] = float(self.values[i])
            self.mask |= 1 << i
            self.set_mask |= 1 << i
            self._publish(page, r.id)
        else:
            self.pins.pop(name, None)
        await self._apply_filter()
        return self.state(page)

    async def _mode(self, page: Page, r: Request) -> dict[str, Any]:
        self.mode = r.fields["mode"]
        self.alpha = r.fields.get("alpha", self.alpha)
        await self._apply_filter()
        return self.state(page)

    async def _apply_filter(self) -> None:
        """The daemon's mode from the page's: pins make ``project`` the daemon's ``pinned``."""
        await self.daemon.request("set_pins", pins=self.pins)
        mode = "pinned" if self.mode == "project" and self.pins else self.mode
        await self.daemon.request("set_mode", mode=mode, alpha=self.alpha)
        self.broadcast_state()

    async def _preset(self, page: Page, r: Request) -> dict[str, Any]:
        state = await self.daemon.request(f"preset:{r.fields['name']}")
        self.pins = dict(state.get("pins") or {}) if state.get("mode") == "pinned" else {}
        self.mode = "project" if state.get("mode") == "pinned" else str(state.get("mode"))
        self.alpha = float(state.get("alpha", self.alpha))
        self.broadcast_state()
        return self.state(page)

    async def _load_take(self, page: Page, r: Request) -> dict[str, Any]:
        path, row = Path(r.fields["path"]).expanduser(), r.fields.get("row", 0)
        take = await self.take_reads.read(path)
        n = len(take.weights)
        if not -n <= row < n:
            raise MessageError("bad_field", f"{path}: row {row} is out of range (the take has {n} frames, rows "
                                            f"0..{n - 1}, or negative from the end)", "row", r.id)
        face = np.clip(take.weights[row], 0, 1)
        del take  # only the row is kept: the rest goes back before the face is sent
        # the read ran in a worker thread, whose malloc arena keeps what it freed unless told to hand it back
        await asyncio.to_thread(release_freed_memory)
        self.refined = False
        await self.set_face(face, page, r.id)
        return {"path": str(path), "row": row, "frames": n, **self.state(page)}

    # --- refinement
    def current_face(self) -> np.ndarray:
        """The face the page shows: the daemon's corrected face, or the sliders before any frame came."""
        return self.frame.corrected.copy() if self.frame is not None else self.values.copy()

    async def _refine(self, page: Page, r: Request) -> dict[str, Any]:
        face = np.asarray(r.fields["face"], np.float32) if "face" in r.fields else self.current_face()
        reply = await self.refine.request("embed", face=face.tolist(), size=EMBED_SIZE, grid=EMBED_GRID)
        return self._take_embedding(reply)

    async def _reembed(self, page: Page, r: Request) -> dict[str, Any]:
        fields = {"point": r.fields["point"]} if "point" in r.fields else {}
        reply = await self.refine.request("reembed", embedding=self._embedding_id(r), size=EMBED_SIZE,
                                          grid=EMBED_GRID, **fields)
        return self._take_embedding(reply)

    def _take_embedding(self, reply: dict[str, Any]) -> dict[str, Any]:
        keep = ("embedding", "parent", "x0", "x0_point", "original", "extent", "grid", "regions", "active", "map",
                "timings")
        self.embedding = {k: reply.get(k) for k in keep}
        self.embedding["samples"] = [{k: s.get(k) for k in ("point", "kind", "projected", "axis")}
                                     for s in reply.get("samples", [])]
        return self.embedding

    def _embedding_id(self, r: Request) -> str:
        if self.embedding is None:
            raise MessageError("no_embedding", "nothing to refine yet: press Refine first", None, r.id)
        return str(self.embedding["embedding"])

    async def _decode(self, page: Page, r: Request) -> None:
        """Decodes run one at a time; while one runs, only the newest waiting point is kept (a drag outpaces them)."""
        self._embedding_id(r)
        if self._decode_pending is not None:
            old_page, old = self._decode_pending
            old_page.send(_superseded("decode", old.id))
        self._decode_pending = (page, r)
        if self._decode_task is None or self._decode_task.done():
            self._decode_task = asyncio.create_task(self._decode_worker())

    async def _decode_worker(self) -> None:
        while self._decode_pending is not None:
            page, r = self._decode_pending
            self._decode_pending = None
            await self.answer(page, r, self._decode_one)

    async def _decode_one(self, page: Page, r: Request) -> dict[str, Any]:
        reply = await self.refine.request("decode", embedding=self._embedding_id(r), point=r.fields["point"])
        weights = np.clip(np.asarray(reply["weights"], np.float32), 0, 1)
        await self.set_face(weights, page, r.id)
        self.refined = True
        return {k: reply.get(k) for k in ("point", "weights", "distance", "regions", "inside")}

    async def _previews(self, page: Page, r: Request) -> dict[str, Any]:
        fields = {"point": r.fields["point"]} if "point" in r.fields else {}
        reply = await self.refine.request("previews", embedding=self._embedding_id(r), top=PREVIEW_MUSCLES, **fields)
        return {"point": reply.get("point"),
                "previews": [{k: p.get(k) for k in ("angle", "point", "weights", "distance", "changes", "label")}
                             for p in reply.get("previews", [])]}

    async def _compare_start(self, page: Page, r: Request) -> dict[str, Any]:
        reply = await self.refine.request("compare", embedding=self._embedding_id(r), show=r.fields["show"])
        return {"showing": reply.get("showing"), "weights": reply.get("weights")}

    # --- bookmarks (the refinement service's store, the one `onmodel refine bookmark` uses)
    async def _bookmark_add(self, page: Page, r: Request) -> dict[str, Any]:
        if self.embedding is not None and self.refined:
            fields: dict[str, Any] = {"embedding": self.embedding["embedding"]}  # the refined face, its source kept
        else:
            fields = {"weights": self.current_face().tolist(),
                      "source": (self.frame.raw if self.frame is not None else self.values).tolist()}
        mark = (await self.refine.request("bookmark.add", name=r.fields["name"], **fields))["bookmark"]
        await self.broadcast_bookmarks()
        return {"bookmark": mark}

    async def _bookmark_list(self, page: Page, r: Request) -> dict[str, Any]:
        return {"bookmarks": await self.bookmarks()}

    async def _bookmark_rename(self, page: Page, r: Request) -> dict[str, Any]:
        mark = await self.refine.request("bookmark.rename", bookmark=r.fields["bookmark"], name=r.fields["name"])
        await self.broadcast_bookmarks()
        return {"bookmark": mark["bookmark"]}

    async def _bookmark_delete(self, page: Page, r: Request) -> dict[str, Any]:
        mark = await self.refine.request("bookmark.delete", bookmark=r.fields["bookmark"])
        await self.broadcast_bookmarks()
        return {"bookmark": mark["bookmark"]}

    async def bookmarks(self) -> list[dict[str, Any]]:
        return list((await self.refine.request("bookmark.list"))["bookmarks"])

    async def broadcast_bookmarks(self) -> None:
        self.broadcast({"type": "bookmarks", "bookmarks": await self.bookmarks()})

    async def bookmarks_csv(self) -> bytes:
        """Every bookmark as an ARKit CSV with a ``bookmark`` name column, as ``onmodel refine bookmark export``."""
        marks = await self.bookmarks()
        if not marks:
            raise MessageError("no_bookmarks", "no bookmarks to export yet")
        take = Take(weights=np.asarray([m["weights"] for m in marks], np.float32), format="arkit",
                    extra_columns={EXPORT_NAME_COLUMN: [m["name"] for m in marks]})
        return take_csv(take).encode()

    # --- what goes to the daemon and back
    def _publish(self, page: Page | None, input_id: int | None) -> None:
        if page is not None and input_id:
            page.last_input = input_id
        if not self.mask:
            return
        t = self.daemon.publish(self.values, self.mask, self.set_mask)
        self._inputs[t] = {p: p.last_input for p in self.pages if p.last_input}
        if len(self._inputs) > 256:
            self._inputs.pop(next(iter(self._inputs)))

    def state(self, page: Page) -> dict[str, Any]:
        """What the page's sliders, pins and mode show now, with the newest of ``page``'s messages it includes."""
        return {"values": _round(self.values), "driven": list(names_in_mask(self.mask)), "pins": self.pins,
                "mode": self.mode, "alpha": self.alpha,
                "embedding": self.embedding["embedding"] if self.embedding else None, "seen": page.seen}

    def broadcast_state(self) -> None:
        for page in list(self.pages):
            page.send({"type": "state", **self.state(page)})

    def broadcast(self, message: dict[str, Any]) -> None:
        for page in list(self.pages):
            page.send(message)

    def frame_message(self, frame: CorrectedFrame) -> str:
        """The frame as JSON text without ``input``, which :func:`frame_for` adds per page; marks the inputs the
        frame carried as acknowledged."""
        for page, acked in self._inputs.pop(frame.t_capture_ns, {}).items():
            page.acked_input = max(page.acked_input, acked)
        n = frame.n_regions
        regions = self.status["daemon"].get("regions") or list(self.threshold.values)
        return json.dumps({
            "type": "frame", "seq": frame.seq, "mode": _MODE_NAMES.get(frame.mode, "project"),
            "alpha": round(float(frame.alpha), 4), "raw": _round(frame.raw), "corrected": _round(frame.corrected),
            "distance_raw": dict(zip(regions, _round(frame.distance_raw[:n]), strict=False)),
            "distance_corrected": dict(zip(regions, _round(frame.distance_corrected[:n]), strict=False)),
            "mask": list(names_in_mask(frame.mask)),
            "latency_ms": round((frame.t_out_ns - frame.t_capture_ns) / 1e6, 3) if frame.t_capture_ns else None,
        }, allow_nan=False)

    async def frames_loop(self) -> None:
        while True:
            frame = await self.daemon.latest_frame()
            self.frame = frame
            text = self.frame_message(frame)
            for page in list(self.pages):
                page.offer_frame(frame_for(text, page))

    async def keepalive_loop(self) -> None:
        while True:
            await asyncio.sleep(KEEPALIVE_S)
            self._publish(None, None)

    async def status_loop(self) -> None:
        """Poll the daemon (mode, live sources) and the refinement service; tell the pages when anything changed."""
        while True:
            got, daemon = await self._daemon_status()
            status = {"daemon": daemon, "refine": await self._refine_status()}
            if status != self.status:
                came_back = status["refine"]["up"] and not self.status["refine"]["up"]
                if got is not None and daemon.get("model") != self.status["daemon"].get("model"):
                    self.threshold = natural_threshold(got)  # a reload (or another daemon): its model's band
                self.status = status
                self.broadcast({"type": "status", **status, "threshold": self.threshold_message()})
                if came_back:
                    await self.broadcast_bookmarks()
            await asyncio.sleep(STATUS_INTERVAL_S)

    async def _daemon_status(self) -> tuple[dict[str, Any] | None, dict[str, Any]]:
        """The daemon's ``get`` reply (None when it does not answer) and what the pages are told of it."""
        try:
            got = await self.daemon.request("get")
            stats = await self.daemon.request("stats")
        except (RequestTimeout, RequestError) as err:
            return None, {"up": False, "error": str(err)}
        sources = [{"name": name, "rate_hz": s.get("rate_hz"), "stale": s.get("stale"), "channels": s.get("channels")}
                   for name, s in sorted((stats.get("sources") or {}).items())]
        return got, {"up": True, "mode": got.get("mode"), "alpha": got.get("alpha"), "pins": got.get("pins"),
                     "preset": got.get("preset"), "presets": got.get("presets"), "regions": got.get("regions"),
                     "model": got.get("model"), "sources": sources}

    async def _refine_status(self) -> dict[str, Any]:
        try:
            pong = await self.refine.request("ping", timeout_s=2.0)
        except (RequestTimeout, RequestError) as err:
            return {"up": False, "error": str(err)}
        self.bookmarks_db = str(pong.get("bookmarks_db") or self.bookmarks_db)
        return {"up": True, "model": pong.get("model_version"), "bookmarks_db": self.bookmarks_db}

    def hello(self, page: Page) -> dict[str, Any]:
        return {"type": "hello", "channels": list(ARKIT_NAMES), "groups": slider_groups(),
                "threshold": self.threshold_message(),
                "train_command": self.train_command(), "takes": [str(p) for p in bundled_takes()],
                **self.status, "state": self.state(page),
                "embedding": self.embedding}

    def threshold_message(self) -> dict[str, Any]:
        return {"values": self.threshold.values, "source": self.threshold.source}

    def train_command(self) -> str:
        """Train a model with the bookmarks and load it into this daemon: works pasted in any directory (the
        database's path is absolute, ``ctl reload`` sends the caller's ``my-model`` as an absolute path, and a
        daemon off the default endpoint is named)."""
        import shlex

        from onmodel.paths import default_control_endpoint

        db = f" {shlex.quote(str(Path(self.bookmarks_db).absolute()))}" if self.bookmarks_db else ""
        control = self.daemon.endpoints["control"]
        where = "" if control == default_control_endpoint() else f" --control {shlex.quote(control)}"
        return f"onmodel train -o my-model --with-bookmarks{db} && onmodel ctl{where} reload my-model"
