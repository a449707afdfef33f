"""The studio's take timeline (docs/studio.md, "Take timeline"): a page opens a recorded take, scrubs it, pins frames
and exports the cleaned take, and records the live corrected stream to a new take.

Each page has its own open take (:class:`TakeSession`). The whole take is corrected by
:func:`onmodel.projector.cleanup.project_take`, the code ``onmodel project`` runs, in a worker thread so the
sliders never wait on it; a page gets the distance curve decimated for plotting (the largest distance of each bin,
so no spike is lost) and frames on demand. The export is the CSV ``onmodel project`` writes for the same pins, and
its reply carries that command line.
"""

from __future__ import annotations

import asyncio
import shlex
import weakref
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from onmodel.errors import RequestError, RequestTimeout
from onmodel.paths import bundled_takes, data_dir
from onmodel.pins import Pin, pin_spec
from onmodel.projector.bundle import DEFAULT_MODEL_DIR
from onmodel.projector.cleanup import project_take
from onmodel.projector.manifold import Manifold
from onmodel.takes import Take, take_csv
from onmodel.viewer.studio.links import DaemonLink
from onmodel.viewer.studio.protocol import MessageError, Request
from onmodel.viewer.studio.take_reads import TakeReads

#: Points of the distance curve a page is sent, at most (a plot is a few hundred to a couple of thousand pixels).
CURVE_POINTS = 1500
#: Frames one ``take.frames`` request may ask for (about four seconds at 60 fps: playback asks ahead in chunks).
MAX_FRAMES_PER_REQUEST = 240
WORST_FRAMES = 10
#: The frame rate of a take whose timecodes do not tell one: Live Link Face's and the daemon recorder's.
DEFAULT_FPS = 60.0
#: Distance up to which a face counts as natural, per region, for a model without a calibrated band.
FALLBACK_BAND = 0.5
#: An export past this size is refused in words (the reply is one WebSocket message), pointing at the command.
MAX_EXPORT_CHARS = 64 << 20
#: The timeline's messages that read files or project a whole take: answered beside the sliders, never before them.
BACKGROUND = frozenset({"take.open", "take.pin", "take.unpin", "take.export", "take.record"})

Handler = Callable[[Any, Request], Awaitable[dict[str, Any] | None]]


@dataclass(frozen=True)
class Fix:
    """Pins the user set over frames ``first..last`` (both included): one entry of the timeline's list."""

    first: int
    last: int
    pins: dict[str, float]

    def expanded(self) -> list[Pin]:
        return [Pin(name, value, (self.first, self.last)) for name, value in self.pins.items()]


def _rounded(values: np.ndarray, digits: int = 4) -> list[Any]:
    return np.round(values.astype(np.float64), digits).tolist()


class TakeSession:
    """One page's open take: the take, the model, the fixes, and the corrected take with both distances."""

    def __init__(self, take: Take, label: str, manifold: Manifold) -> None:
        self.take, self.label, self.manifold = take, label, manifold
        self.fixes: list[Fix] = []
        band = manifold.natural_band()
        self.band = np.full(len(manifold.regions), FALLBACK_BAND, np.float32) if band is None else band
        self.fps, self.fps_source = (take.fps, "timecodes") if take.fps else (DEFAULT_FPS, "default")
        self.corrected, self.before, self.after = self._project(self.fixes)

    @property
    def n(self) -> int:
        return self.take.n_frames

    def pins(self, fixes: list[Fix] | None = None) -> list[Pin]:
        """The fixes as ``onmodel project`` pins, in the order they were made (the later holds where they overlap)."""
        return [pin for fix in (self.fixes if fixes is None else fixes) for pin in fix.expanded()]

    def _project(self, fixes: list[Fix]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return project_take(self.manifold, self.take.weights, self.pins(fixes))

    def refix(self, fixes: list[Fix]) -> None:
        """Correct the take again under ``fixes`` (in a worker thread: a whole take costs milliseconds to seconds)."""
        self.corrected, self.before, self.after = self._project(fixes)
        self.fixes = fixes

    def check_frame(self, frame: int, field: str) -> None:
        if not 0 <= frame < self.n:
            raise MessageError("bad_field", f"{self.label}: frame {frame} is out of range (the take has {self.n} "
                                            f"frames, 0..{self.n - 1})", field)

    # --- what a page is sent
    def summary(self) -> dict[str, Any]:
        regions = list(self.manifold.regions)
        return {"take": self.label, "path": str(self.take.path), "frames": self.n, "fps": self.fps,
                "fps_source": self.fps_source, "format": self.take.format, "model": self.manifold.version,
                "regions": regions, "band": dict(zip(regions, _rounded(self.band), strict=True)),
                "curve": self.curve(), "worst": self.worst(),
                "fixes": [{"first": f.first, "last": f.last, "pins": f.pins} for f in self.fixes],
                "command": self.command()}

    def curve(self, points: int = CURVE_POINTS) -> dict[str, Any]:
        """Per region, the raw and corrected distance of each of ``points`` bins of frames (its largest value)."""
        starts = np.linspace(0, self.n, min(points, self.n) + 1).astype(int)[:-1]
        regions = self.manifold.regions
        return {"starts": starts.tolist(),
                "raw": {r: _rounded(np.maximum.reduceat(self.before[:, i], starts)) for i, r in enumerate(regions)},
                "corrected": {r: _rounded(np.maximum.reduceat(self.after[:, i], starts))
                              for i, r in enumerate(regions)}}

    def worst(self, k: int = WORST_FRAMES) -> list[dict[str, Any]]:
        """The ``k`` frames furthest off the manifold before correction (distance over the band, largest region),
        a second apart at least, so one bad moment is one entry."""
        score = (self.before / self.band).max(axis=1)
        gap = max(1, round(self.fps))
        picked: list[int] = []
        for i in np.argsort(-score, kind="stable").tolist():
            if all(abs(i - j) >= gap for j in picked):
                picked.append(i)
                if len(picked) == k:
                    break
        return [{"frame": i, "score": round(float(score[i]), 3)} for i in picked]

    def frames(self, start: int, count: int) -> list[dict[str, Any]]:
        self.check_frame(start, "start")
        stop = min(self.n, start + max(1, min(count, MAX_FRAMES_PER_REQUEST)))
        regions = self.manifold.regions
        raw, corrected = _rounded(self.take.weights[start:stop]), _rounded(self.corrected[start:stop])
        before, after = _rounded(self.before[start:stop]), _rounded(self.after[start:stop])
        codes = self.take.timecodes
        return [{"frame": start + k, "raw": raw[k], "corrected": corrected[k],
                 "distance_raw": dict(zip(regions, before[k], strict=True)),
                 "distance_corrected": dict(zip(regions, after[k], strict=True)),
                 "timecode": codes[start + k] if codes else None} for k in range(stop - start)]

    def export_name(self) -> str:
        return f"{Path(self.label).stem}.clean.csv"

    def command(self) -> str:
        """The ``onmodel project`` command that writes the same file as the export."""
        model = self.manifold.path
        default = model is None or Path(model).resolve() == DEFAULT_MODEL_DIR.resolve()
        words = ["onmodel", "project", str(self.take.path), "-o", self.export_name(),
                 *([] if default else ["--model", str(model)])]
        for pin in self.pins():
            words += ["--pin", pin_spec(pin)]
        return shlex.join(words)

    def export(self) -> str:
        return take_csv(self.take, self.corrected)


class Timeline:
    """The timeline's message handlers (``take.*``); each page's open take, forgotten with the page."""

    def __init__(self, daemon: DaemonLink, recordings: Path | None = None, reads: TakeReads | None = None) -> None:
        self.daemon = daemon
        self.reads = reads or TakeReads()
        self.recordings = recordings or data_dir() / "takes"
        self.sessions: weakref.WeakKeyDictionary[Any, TakeSession] = weakref.WeakKeyDictionary()
        self._locks: weakref.WeakKeyDictionary[Any, asyncio.Lock] = weakref.WeakKeyDictionary()
        self._models: dict[str, Manifold] = {}
        self.recording: Path | None = None
        self.handlers: dict[str, Handler] = {
            "take.open": self._open, "take.frames": self._frames, "take.pin": self._pin, "take.unpin": self._unpin,
            "take.export": self._export, "take.record": self._record,
        }

    def resolve(self, name: str) -> Path:
        """A bundled take or a recording by name (``alex_rom_3``, with or without ``.csv``), else a path."""
        for path in [*bundled_takes(), *sorted(self.recordings.glob("*.csv"))]:
            if name in (path.name, path.stem):
                return path
        return Path(name).expanduser()

    async def _model(self) -> Manifold:
        """The model the daemon runs (its ``get`` names the directory); the bundled one if the daemon is away."""
        try:
            path = (await self.daemon.request("get")).get("model_path")
        except (RequestTimeout, RequestError):
            path = None
        key = str(path or DEFAULT_MODEL_DIR)
        if key not in self._models:
            self._models[key] = await asyncio.to_thread(Manifold.load, key)
        return self._models[key]

    def _session(self, page: Any, r: Request) -> TakeSession:
        session = self.sessions.get(page)
        if session is None:
            raise MessageError("no_take", "no take is open: open one first (a bundled take by name, or a path)")
        return session

    def _lock(self, page: Any) -> asyncio.Lock:
        return self._locks.setdefault(page, asyncio.Lock())

    async def open(self, page: Any, path: Path, label: str) -> dict[str, Any]:
        manifold = await self._model()
        take = await self.reads.read(path)
        async with self._lock(page):
            session = await asyncio.to_thread(TakeSession, take, label, manifold)
            self.sessions[page] = session
        return session.summary()

    async def _open(self, page: Any, r: Request) -> dict[str, Any]:
        name = r.fields["take"]
        return await self.open(page, self.resolve(name), name)

    async def _frames(self, page: Any, r: Request) -> dict[str, Any]:
        session = self._session(page, r)
        return {"frames": session.frames(r.fields["start"], r.fields.get("count", 1))}

    async def _pin(self, page: Any, r: Request) -> dict[str, Any]:
        session = self._session(page, r)
        first, last = r.fields["first"], r.fields.get("last", r.fields["first"])
        session.check_frame(first, "first")
        session.check_frame(last, "last")
        if last < first:
            raise MessageError("bad_field", f"the range ends (frame {last}) before it starts (frame {first})", "last")
        return await self._refix(page, session, [*session.fixes, Fix(first, last, dict(r.fields["pins"]))])

    async def _unpin(self, page: Any, r: Request) -> dict[str, Any]:
        session = self._session(page, r)
        index = r.fields["fix"]
        if not 0 <= index < len(session.fixes):
            raise MessageError("bad_field", f"no fix {index}: the take has {len(session.fixes)} fixes", "fix")
        return await self._refix(page, session, session.fixes[:index] + session.fixes[index + 1:])

    async def _refix(self, page: Any, session: TakeSession, fixes: list[Fix]) -> dict[str, Any]:
        async with self._lock(page):
            await asyncio.to_thread(session.refix, fixes)
        return session.summary()

    async def _export(self, page: Any, r: Request) -> dict[str, Any]:
        session = self._session(page, r)
        async with self._lock(page):
            text = await asyncio.to_thread(session.export)
        if len(text) > MAX_EXPORT_CHARS:
            raise MessageError("too_large", f"the cleaned take is {len(text) >> 20} MiB, over the page's "
                                            f"{MAX_EXPORT_CHARS >> 20} MiB: run {session.command()}")
        return {"csv": text, "filename": session.export_name(), "frames": session.n, "command": session.command()}

    async def _record(self, page: Any, r: Request) -> dict[str, Any]:
        """Start recording the corrected stream (the daemon's recorder), or stop and open what it recorded."""
        if r.fields["on"]:
            self.recordings.mkdir(parents=True, exist_ok=True)
            path = self.recordings / datetime.now(UTC).strftime("take-%Y%m%d-%H%M%S-%f.csv")
            reply = await self.daemon.request("record_start", path=str(path))
            self.recording = Path(reply["record"])
            return {"recording": str(self.recording)}
        stopped = await self.daemon.request("record_stop")
        self.recording = None
        path = Path(stopped["record"])
        return {"recorded": str(path), "recorded_frames": stopped.get("frames"),
                **await self.open(page, path, path.name)}

