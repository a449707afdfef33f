"""The refinement service (``onmodel refine serve``): embeddings, decoding, previews and bookmarks over ZeroMQ REQ/REP.

Requests and replies are :mod:`onmodel.rpc`'s: ``{"op": ..., ...}`` in, ``{"ok": true, ...}`` or
``{"ok": false, "error": {"code", "message", "field"}}`` out. docs/protocol.md ("Refinement service") lists the
operations. :class:`RefineService` maps a request to a reply through the core dispatcher and knows nothing of
sockets; :func:`serve` is the thin ZeroMQ loop around it. No request can kill the service: bad input gets a
structured error, and an unexpected exception is logged and answered with ``internal``.

State: at most ``max_embeddings`` live embeddings (least recently used dropped first), each with its "current"
face (the last point decoded), its "original" face (where the chain of re-embeddings started) and which of the
two the "compare with the original" toggle shows.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from onmodel import rpc
from onmodel.bookmarks import Bookmark, BookmarkError, BookmarkStore, NameTaken, StorageError, UnknownBookmark
from onmodel.buffer_guard import CHECK_S, BufferGuard
from onmodel.errors import RequestError
from onmodel.memory import release_freed_memory, rss_bytes
from onmodel.net import bind_all
from onmodel.projector.distances import ManifoldLike, distances
from onmodel.refine.embedding import EmbedConfig, Embedding, embed
from onmodel.refine.previews import previews
from onmodel.refine.sampling import MIN_SIZE, Kind
from onmodel.refine.thumbnails import THUMB_SIZE, Thumbnailer, png_base64
from onmodel.schema import ARKIT_NAMES, check_face, has_booleans

log = logging.getLogger(__name__)

PROTOCOL = "onmodel-refine"
#: Memory (over the service's size once answering) ZeroMQ may hold for a peer's unfinished multipart request before
#: that peer's connection is dropped (``peers_dropped`` in stats; ``socket_resets`` where none can be named): no
#: socket option bounds a message's parts.
MAX_BUFFERED_BYTES = 256 << 20
#: The socket's limit on one message part (ZMQ_MAXMSGSIZE).
MAX_PART_BYTES = 64 << 20
#: Live embeddings kept by default.
MAX_EMBEDDINGS = 16
#: Bounds on the request options, so one request cannot stall the service for long.
MAX_SIZE = 240
GRID_RANGE = (8, 128)
MAX_POINTS = 16384
THUMB_RANGE = (16, 512)
#: Latent coordinates beyond this are refused: a GPLVM map spans a few units, and much larger values overflow the
#: rounding of a reply (1e308 * 1e6 is inf) long before they mean anything.
MAX_LATENT = 1e6

#: Error codes of the protocol: the core's, and the service's own.
ERROR_CODES = rpc.COMMON_ERROR_CODES + ("bad_face", "unknown_embedding", "unknown_bookmark", "bookmark_exists",
                                        "storage_full", "storage_read_only", "storage_damaged", "storage_failed")


@dataclass
class Session:
    """One live embedding and what the person has done with it."""

    id: str
    embedding: Embedding
    config: EmbedConfig
    original: np.ndarray  # (52,) where this chain of re-embeddings started
    parent: str | None
    current_point: np.ndarray  # (2,)
    current: np.ndarray  # (52,)
    showing: str = "current"


def _floats(a: Any, digits: int = 6) -> Any:
    """Nested lists of rounded Python floats (JSON-friendly, and short on the wire)."""
    return np.round(np.asarray(a, dtype=np.float64), digits).tolist()


# -- request fields ----------------------------------------------------------------------------------------------
def _face(req: dict[str, Any], key: str) -> np.ndarray:
    if key not in req:
        raise RequestError("bad_face", f"missing {key!r}: 52 weights in ARKit order", key)
    try:
        return check_face(req[key], key)
    except ValueError as err:
        raise RequestError("bad_face", str(err), key) from None


def _latent(value: Any, key: str, what: str) -> np.ndarray:
    """``value`` as float64 latent coordinates, each finite and within ±MAX_LATENT; bad_argument otherwise."""
    if has_booleans(value):
        raise RequestError("bad_argument", f"{key!r} must be {what} of numbers, not booleans", key)
    try:
        p = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise RequestError("bad_argument", f"{key!r} must be {what}", key) from None
    if not np.all(np.isfinite(p)) or np.any(np.abs(p) > MAX_LATENT):
        raise RequestError("bad_argument", f"{key!r}: latent coordinates must be finite and within "
                                           f"±{MAX_LATENT:g}", key)
    return p


def _point(req: dict[str, Any], key: str = "point") -> np.ndarray:
    p = _latent(req.get(key), key, "a latent point [u, v]")
    if p.shape != (2,):
        raise RequestError("bad_argument", f"{key!r} must be two finite numbers [u, v]", key)
    return p


def _points(req: dict[str, Any]) -> np.ndarray:
    p = _latent(req.get("points"), "points", "a list of [u, v]")
    if p.ndim != 2 or p.shape[1] != 2 or not 1 <= len(p) <= MAX_POINTS:
        raise RequestError("bad_argument", f"'points' must be 1 to {MAX_POINTS} finite [u, v] pairs", "points")
    return p


def _int(req: dict[str, Any], key: str, default: int, lo: int, hi: int) -> int:
    v = req.get(key, default)
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise RequestError("bad_argument", f"{key!r} must be an integer in [{lo}, {hi}]", key)
    return v


def _flag(req: dict[str, Any], key: str, default: bool) -> bool:
    v = req.get(key, default)
    if not isinstance(v, bool):  # 0, "no" or [] are not false here: say so rather than guess
        raise RequestError("bad_argument", f"{key!r} must be true or false", key)
    return v


def _str(req: dict[str, Any], key: str, default: str | None = None) -> str:
    v = req.get(key, default)
    if not isinstance(v, str):
        raise RequestError("bad_argument", f"{key!r} must be a string", key)
    return v


def _bookmark_ref(req: dict[str, Any]) -> int | str:
    v = req.get("bookmark")
    if isinstance(v, bool) or not isinstance(v, (int, str)):
        raise RequestError("bad_argument", "'bookmark' must be a bookmark id or name", "bookmark")
    return v


@contextmanager
def _bookmark_errors() -> Iterator[None]:
    """The store's refusals as protocol errors."""
    try:
        yield
    except UnknownBookmark as err:
        raise RequestError("unknown_bookmark", str(err), "bookmark") from None
    except NameTaken as err:
        raise RequestError("bookmark_exists", str(err), "name") from None
    except BookmarkError as err:
        raise RequestError("bad_argument", str(err), "name") from None
    except StorageError as err:  # the database, not the request: said as it is, the service keeps serving
        raise RequestError(err.code, str(err)) from None


class RefineService:
    """The refinement service's state and operations, without transport. ``handle(request) -> reply``."""

    def __init__(self, manifold: ManifoldLike, store: BookmarkStore, *, max_embeddings: int = MAX_EMBEDDINGS,
                 defaults: EmbedConfig | None = None, thumbnailer: Thumbnailer | None = None) -> None:
        self.manifold = manifold
        self.store = store
        self.max_embeddings = max(1, int(max_embeddings))
        self.defaults = defaults or EmbedConfig()
        self.thumbnailer = thumbnailer or Thumbnailer()
        self._sessions: OrderedDict[str, Session] = OrderedDict()
        self._ids = itertools.count(1)
        #: Connections dropped because their peer streamed an unfinished message past the memory budget.
        self.peers_dropped = 0
        #: Times the socket was reset because an unfinished message held too much memory and no peer could be named.
        self.socket_resets = 0
        self._ops: dict[str, rpc.Handler] = {
            "ping": self.op_ping, "stats": self.op_stats,
            "embed": self.op_embed, "reembed": self.op_reembed, "close": self.op_close,
            "decode": self.op_decode, "previews": self.op_previews, "compare": self.op_compare,
            "bookmark.add": self.op_bookmark_add, "bookmark.list": self.op_bookmark_list,
            "bookmark.rename": self.op_bookmark_rename, "bookmark.delete": self.op_bookmark_delete,
        }

        self.rpc = rpc.Dispatcher("refine", self._ops)

    @property
    def operations(self) -> tuple[str, ...]:
        """The ``op`` names this service answers."""
        return self.rpc.operations

    @property
    def requests(self) -> Counter[str]:
        return self.rpc.requests

    @property
    def errors(self) -> Counter[str]:
        return self.rpc.errors

    def handle_bytes(self, data: bytes) -> bytes:
        """One raw request message to one raw reply message; never raises."""
        reply = self.rpc.handle_bytes(data)
        assert reply is not None, "no refine operation defers its reply"
        return reply

    def handle(self, req: Any) -> dict[str, Any]:
        """One decoded request to its reply; never raises."""
        reply = self.rpc.handle(req)
        assert reply is not None, "no refine operation defers its reply"
        return reply

    def close(self) -> None:
        self.thumbnailer.close()

    # -- embeddings ----------------------------------------------------------------------------------------------
    def _config(self, req: dict[str, Any], base: EmbedConfig) -> EmbedConfig:
        return replace(base, size=_int(req, "size", base.size, MIN_SIZE, MAX_SIZE),
                       seed=_int(req, "seed", base.seed, 0, 2**32 - 1),
                       grid=_int(req, "grid", base.grid, *GRID_RANGE))

    def _session(self, req: dict[str, Any]) -> Session:
        sid = req.get("embedding")
        session = self._sessions.get(sid) if isinstance(sid, str) else None
        if session is None:
            raise RequestError("unknown_embedding", f"no live embedding {sid!r} (closed, never made, or dropped "
                                                    f"as the oldest of {self.max_embeddings})", "embedding")
        self._sessions.move_to_end(session.id)
        return session

    def _new_session(self, x0: np.ndarray, config: EmbedConfig, original: np.ndarray, parent: str | None,
                     use_bookmarks: bool) -> Session:
        with _bookmark_errors():
            marks = self.store.frames() if use_bookmarks else None
        emb = embed(x0, self.manifold, config, bookmarks=marks)
        sid = f"e{next(self._ids)}"
        session = Session(id=sid, embedding=emb, config=config, original=original, parent=parent,
                          current_point=emb.x0_point, current=emb.x0.copy())
        self._sessions[sid] = session
        while len(self._sessions) > self.max_embeddings:
            old, _ = self._sessions.popitem(last=False)
            log.info("dropped embedding %s (more than %d live)", old, self.max_embeddings)
        return session

    def _describe(self, s: Session, with_map: bool) -> dict[str, Any]:
        emb, hood = s.embedding, s.embedding.neighbourhood
        out: dict[str, Any] = {
            "embedding": s.id, "parent": s.parent, "model_version": emb.model_version,
            "x0": _floats(emb.x0), "x0_point": _floats(emb.x0_point), "original": _floats(s.original),
            "extent": _floats(emb.extent), "grid": emb.grid, "regions": list(emb.regions),
            "active": [ARKIT_NAMES[i] for i in hood.active],
            "samples": [{"point": _floats(emb.latent[j]), "kind": Kind(int(hood.kind[j])).name,
                         "projected": bool(hood.projected[j]), "origin": int(hood.origin[j]),
                         "axis": ARKIT_NAMES[hood.axis[j]] if hood.axis[j] >= 0 else None,
                         "weights": _floats(hood.faces[j])} for j in range(len(hood))],
            "timings": {"sample": emb.timings.sample, "fit": emb.timings.fit, "map": emb.timings.map},
        }
        if with_map:
            out["map"] = {"distance": _floats(emb.distance_map, 5), "min": float(emb.distance_map.min()),
                          "max": float(emb.distance_map.max()), "confidence": _floats(emb.confidence_map, 3),
                          "rows": "v", "columns": "u"}
        return out

    def op_embed(self, req: dict[str, Any]) -> dict[str, Any]:
        face = _face(req, "face")
        config = self._config(req, self.defaults)
        s = self._new_session(face, config, original=face, parent=None,
                              use_bookmarks=_flag(req, "bookmarks", True))
        return self._describe(s, _flag(req, "map", True))

    def op_reembed(self, req: dict[str, Any]) -> dict[str, Any]:
        parent = self._session(req)
        point = _point(req) if "point" in req else parent.current_point
        x0 = parent.embedding.decode(point)
        s = self._new_session(x0, self._config(req, parent.config), original=parent.original, parent=parent.id,
                              use_bookmarks=_flag(req, "bookmarks", True))
        return self._describe(s, _flag(req, "map", True))

    def op_close(self, req: dict[str, Any]) -> dict[str, Any]:
        s = self._session(req)
        del self._sessions[s.id]
        return {"embedding": s.id, "closed": True}

    def op_decode(self, req: dict[str, Any]) -> dict[str, Any]:
        s = self._session(req)
        if "points" in req:
            faces = s.embedding.decode(_points(req))
            total, _ = distances(self.manifold, faces)
            return {"embedding": s.id, "weights": _floats(faces), "distance": _floats(total)}
        point = _point(req)
        face = s.embedding.decode(point)
        total, per = distances(self.manifold, face[None, :])
        s.current_point, s.current, s.showing = point, face, "current"
        return {"embedding": s.id, "point": _floats(point), "weights": _floats(face), "distance": float(total[0]),
                "regions": {r: float(d) for r, d in zip(s.embedding.regions, per[0], strict=True)},
                "inside": s.embedding.contains(point)}

    def op_previews(self, req: dict[str, Any]) -> dict[str, Any]:
        s = self._session(req)
        point = _point(req) if "point" in req else s.current_point
        top = _int(req, "top", 5, 1, 52)
        found = previews(s.embedding, point, top=top)
        items = [{"angle": p.angle, "point": _floats(p.point), "weights": _floats(p.weights),
                  "distance": p.distance, "changes": [{"name": c.name, "delta": round(c.delta, 6)}
                                                      for c in p.changes], "label": p.label()} for p in found]
        out: dict[str, Any] = {"embedding": s.id, "point": _floats(point), "previews": items}
        if _flag(req, "thumbnails", False):
            size = _int(req, "thumb_size", THUMB_SIZE, *THUMB_RANGE)
            if size != self.thumbnailer.size:
                self.thumbnailer.close()
                self.thumbnailer = Thumbnailer(size)
            images = self.thumbnailer.images(np.stack([p.weights for p in found]))
            for item, img in zip(items, images, strict=True):
                item["thumbnail"] = png_base64(img)
            out["thumbnail_kind"] = self.thumbnailer.kind
        return out

    def op_compare(self, req: dict[str, Any]) -> dict[str, Any]:
        s = self._session(req)
        show = _str(req, "show", "toggle")
        if show not in ("toggle", "original", "current"):
            raise RequestError("bad_argument", "'show' is 'toggle', 'original' or 'current'", "show")
        s.showing = ("original" if s.showing == "current" else "current") if show == "toggle" else show
        face = s.original if s.showing == "original" else s.current
        return {"embedding": s.id, "showing": s.showing, "weights": _floats(face)}

    # -- bookmarks -----------------------------------------------------------------------------------------------
    def _bookmark_json(self, b: Bookmark) -> dict[str, Any]:
        return {**b.to_json(), "weights": _floats(b.weights),
                "source": None if b.source is None else _floats(b.source)}

    def op_bookmark_add(self, req: dict[str, Any]) -> dict[str, Any]:
        name = None if req.get("name") is None else _str(req, "name")
        if "weights" in req:
            weights = _face(req, "weights")
            source = _face(req, "source") if req.get("source") is not None else None
        else:
            s = self._session(req)
            weights = s.embedding.decode(_point(req)) if "point" in req else s.current
            source = s.original
        with _bookmark_errors():
            b = self.store.add(weights, name, source=source, model_version=str(self.manifold.version))
        return {"bookmark": self._bookmark_json(b)}

    def op_bookmark_list(self, req: dict[str, Any]) -> dict[str, Any]:
        with _bookmark_errors():
            return {"bookmarks": [self._bookmark_json(b) for b in self.store.list()]}

    def op_bookmark_rename(self, req: dict[str, Any]) -> dict[str, Any]:
        ref, name = _bookmark_ref(req), _str(req, "name")
        with _bookmark_errors():
            return {"bookmark": self._bookmark_json(self.store.rename(ref, name))}

    def op_bookmark_delete(self, req: dict[str, Any]) -> dict[str, Any]:
        ref = _bookmark_ref(req)
        with _bookmark_errors():
            return {"bookmark": self._bookmark_json(self.store.delete(ref))}

    # -- introspection -------------------------------------------------------------------------------------------
    def op_ping(self, req: dict[str, Any]) -> dict[str, Any]:
        return {"protocol": PROTOCOL, "model_version": str(self.manifold.version),
                "bookmarks_db": str(self.store.path)}

    def op_stats(self, req: dict[str, Any]) -> dict[str, Any]:
        return {"requests": dict(self.requests), "errors": dict(self.errors),
                "embeddings": list(self._sessions), "max_embeddings": self.max_embeddings,
                "peers_dropped": self.peers_dropped, "socket_resets": self.socket_resets}


def default_endpoint() -> str:
    """The service's local socket: ``ipc://$XDG_RUNTIME_DIR/onmodel/refine``."""
    from onmodel.paths import local_endpoint

    return local_endpoint("refine")


def serve(service: RefineService, endpoint: str, stop: threading.Event | None = None,
          ready: Callable[[str], None] | None = None) -> None:
    """Answer requests on a REP socket bound at ``endpoint`` until ``stop`` is set.

    ``ready(endpoint)`` is called once the socket is bound (with the port filled in for ``tcp://...:*``).
    """
    import zmq

    stop = stop or threading.Event()
    ctx = zmq.Context()

    def configured(sock: zmq.Socket) -> zmq.Socket:
        sock.setsockopt(zmq.LINGER, 0)
        # far past the request limit, so a request up to 64 MiB still gets its too_large reply; the peer of a larger
        # part is dropped by ZeroMQ (unanswered), and the memory guard bounds what many parts can hold
        sock.setsockopt(zmq.MAXMSGSIZE, MAX_PART_BYTES)
        return sock

    buffers = BufferGuard(MAX_BUFFERED_BYTES)
    sock = configured(ctx.socket(zmq.REP))
    monitor = buffers.watch(sock)
    bound = ""
    try:
        bound = bind_all(sock, [endpoint])[0]  # ConfigError where another service answers: never take its socket
        log.info("refinement service on %s (model %s)", bound, service.manifold.version)
        if ready is not None:
            ready(bound)
        buffers.reset_done()  # bound and ready: today's size is the baseline
        while not stop.is_set():
            action = buffers.check()
            if action == "dropped":
                service.peers_dropped += 1
                log.warning("dropped the connection of a peer streaming an unfinished multipart request")
            elif action == "reset":  # no peer to name: close the socket, which frees what it held
                buffers.peers.forget()
                sock.close(linger=0)
                time.sleep(0.05)
                release_freed_memory()
                sock = configured(ctx.socket(zmq.REP))
                monitor = buffers.watch(sock)
                sock.bind(bound)  # our own path, just closed
                service.socket_resets += 1
                buffers.reset_done()
            # a new connection (its monitor) wakes the loop too: a refused process is dropped at once
            readable, _, _ = zmq.select([sock, monitor], [], [], CHECK_S)
            if sock not in readable:
                continue
            before = rss_bytes()
            parts = sock.recv_multipart()
            t0 = time.perf_counter()
            if len(parts) != 1:
                reply = rpc.encode_reply(service.rpc.refused(RequestError("bad_json", "a request is one message part")))
            else:
                reply = service.handle_bytes(parts[0])
            sock.send(reply)
            buffers.memory.absorb(rss_bytes() - before)  # what answering cost is the service's own, not a peer's
            log.debug("request answered in %.1f ms", 1e3 * (time.perf_counter() - t0))
    finally:
        buffers.peers.forget()  # a monitor socket left open hangs Context.term
        sock.close()
        ctx.term()
        service.close()
        if bound.startswith("ipc://"):  # bound by us (a refused bind leaves ``bound`` empty)
            Path(bound[len("ipc://"):]).unlink(missing_ok=True)  # ZeroMQ leaves the socket file behind


def open_service(model: str | Path | None = None, db: str | Path | None = None,
                 max_embeddings: int = MAX_EMBEDDINGS) -> RefineService:
    """The service on the model bundle at ``model`` (default: the bundled one) and the bookmark database ``db``."""
    import GPy  # noqa: F401 - imported now (3 s) so the first embed request is as quick as the others

    from onmodel.projector.manifold import Manifold

    return RefineService(Manifold.load(model), BookmarkStore(db), max_embeddings=max_embeddings)
