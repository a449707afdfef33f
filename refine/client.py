"""A Python client for the refinement service (``onmodel refine serve``).

    with RefineClient() as rc:
        e = rc.embed(face)                       # face: 52 weights in ARKit order
        hit = rc.decode(e["embedding"], e["x0_point"])
        for p in rc.previews(e["embedding"])["previews"]:
            print(p["label"])
        rc.bookmark_add(embedding=e["embedding"], name="softer smile")

Replies are the protocol's JSON objects (docs/protocol.md, "Refinement service") as dicts. An error reply raises
:class:`RefineServiceError` (a :class:`~onmodel.errors.RequestError`) with its ``code``; no reply within ``timeout``
raises :class:`~onmodel.errors.RequestTimeout`, after which the client opens a fresh socket (a REQ socket that missed
its reply cannot send again).
"""

from __future__ import annotations

import logging
from types import TracebackType
from typing import Any

import numpy as np

from onmodel import rpc
from onmodel.errors import RequestError
from onmodel.net import JsonRequester

log = logging.getLogger(__name__)


class RefineServiceError(RequestError):
    """The service refused a request; ``code`` is the protocol's error code (``bad_face``, ``unknown_embedding``...)."""

    def __str__(self) -> str:
        return f"{self.code}: {self.message}"


def _plain(value: Any) -> Any:
    """numpy arrays and scalars as plain lists and numbers, for JSON."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


class RefineClient:
    """A REQ connection to the refinement service at ``endpoint`` (default: the service's local socket)."""

    def __init__(self, endpoint: str | None = None, timeout: float = 10.0) -> None:
        from onmodel.refine.service import default_endpoint

        self.endpoint = endpoint or default_endpoint()
        self.timeout = timeout
        self._req = JsonRequester(self.endpoint, timeout, peer="the refinement service",
                                  hint="is `onmodel refine serve` running?")

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        """Send ``{"op": op, **fields}`` and return the reply; RefineServiceError on an error reply."""
        msg = rpc.request(op, **{k: _plain(v) for k, v in fields.items() if v is not None})
        return rpc.check_reply(self._req.request(msg, self.timeout), RefineServiceError)

    def send_raw(self, data: bytes) -> dict[str, Any]:
        """Send one raw message (for tests and tools) and return the decoded reply, ``ok`` true or false."""
        reply: dict[str, Any] = self._req.request_bytes(data, self.timeout)
        return reply

    def close(self) -> None:
        """Close the socket; safe to call twice."""
        self._req.close()

    def __enter__(self) -> RefineClient:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- the protocol's operations -------------------------------------------------------------------------------
    def ping(self) -> dict[str, Any]:
        return self.request("ping")

    def stats(self) -> dict[str, Any]:
        return self.request("stats")

    def embed(self, face: Any, *, size: int | None = None, seed: int | None = None, grid: int | None = None,
              bookmarks: bool | None = None, map: bool | None = None) -> dict[str, Any]:
        """A new embedding around ``face`` (52,); the reply holds its id, samples, x0's point and the map."""
        return self.request("embed", face=np.asarray(face, dtype=np.float64), size=size, seed=seed, grid=grid,
                            bookmarks=bookmarks, map=map)

    def reembed(self, embedding: str, point: Any = None, *, size: int | None = None, seed: int | None = None,
                grid: int | None = None, map: bool | None = None) -> dict[str, Any]:
        """A new embedding around the face decoded at ``point`` (default: the current point) of ``embedding``."""
        return self.request("reembed", embedding=embedding, point=None if point is None else np.asarray(point),
                            size=size, seed=seed, grid=grid, map=map)

    def decode(self, embedding: str, point: Any) -> dict[str, Any]:
        """The face at latent ``point`` [u, v] (it becomes the embedding's current face)."""
        return self.request("decode", embedding=embedding, point=np.asarray(point, dtype=np.float64))

    def decode_many(self, embedding: str, points: Any) -> np.ndarray:
        """(n, 52) faces at latent ``points`` (n, 2); does not move the current point."""
        reply = self.request("decode", embedding=embedding, points=np.asarray(points, dtype=np.float64))
        return np.asarray(reply["weights"], dtype=np.float32)

    def previews(self, embedding: str, point: Any = None, *, top: int | None = None,
                 thumbnails: bool | None = None, thumb_size: int | None = None) -> dict[str, Any]:
        """Five previews from ``point`` (default: the current point), with ranked muscle changes."""
        return self.request("previews", embedding=embedding, point=None if point is None else np.asarray(point),
                            top=top, thumbnails=thumbnails, thumb_size=thumb_size)

    def compare(self, embedding: str, show: str = "toggle") -> dict[str, Any]:
        """Flip (or set: ``"original"``/``"current"``) which face the compare toggle shows; returns that face."""
        return self.request("compare", embedding=embedding, show=show)

    def close_embedding(self, embedding: str) -> dict[str, Any]:
        return self.request("close", embedding=embedding)

    def bookmark_add(self, weights: Any = None, *, name: str | None = None, source: Any = None,
                     embedding: str | None = None, point: Any = None) -> dict[str, Any]:
        """Keep ``weights`` (52,), or the face at ``point`` (default: current) of ``embedding``; returns it."""
        return self.request("bookmark.add", name=name, embedding=embedding,
                            weights=None if weights is None else np.asarray(weights, dtype=np.float64),
                            source=None if source is None else np.asarray(source, dtype=np.float64),
                            point=None if point is None else np.asarray(point, dtype=np.float64))["bookmark"]

    def bookmark_list(self) -> list[dict[str, Any]]:
        return self.request("bookmark.list")["bookmarks"]

    def bookmark_rename(self, bookmark: int | str, name: str) -> dict[str, Any]:
        return self.request("bookmark.rename", bookmark=bookmark, name=name)["bookmark"]

    def bookmark_delete(self, bookmark: int | str) -> dict[str, Any]:
        return self.request("bookmark.delete", bookmark=bookmark)["bookmark"]
