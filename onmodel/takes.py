"""Recorded takes: read and write blendshape CSVs in the two formats onmodel meets.

* Live Link Face CSV (Epic's iPhone app): ``Timecode,BlendShapeCount,`` then the 52 shapes in PascalCase (with the
  app's JawRight-before-JawLeft and MouthRight-before-MouthLeft order), then head/eye angles.
* Plain CSV with ARKit camelCase headers, optionally with a time column (``time``, ``timecode``, ``timestamp``...).

Columns are mapped by name, never by position. Columns other than the weights (``BlendShapeCount``, the head/eye
angles, anything else) are kept verbatim so a take written back keeps them; the nine angles are also read as numbers
(``Take.angles``). Weights are clipped to [0, 1]. Anything malformed raises :class:`~onmodel.errors.InputFormatError`
naming the file, line and field.

numpy only: drivers use this module too, and drivers never import the projector.
"""

from __future__ import annotations

import csv
import io
import itertools
import logging
import math
import re
import threading
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, TextIO

import numpy as np

from onmodel.errors import InputFormatError
from onmodel.files import open_regular
from onmodel.memory import release_freed_memory
from onmodel.paths import bundled_takes
from onmodel.schema import ARKIT_NAMES, LIVELINK_ANGLE_COLUMNS, LIVELINK_HEADER_ORDER, LIVELINK_NAMES, N_CHANNELS

log = logging.getLogger(__name__)

TakeFormat = Literal["livelink", "arkit"]

#: The Live Link Face timecode column.
LIVELINK_TIMECODE = "Timecode"
#: Names (case-insensitive) taken as the time column of a plain ARKit CSV.
ARKIT_TIME_COLUMNS = ("time", "timecode", "timestamp", "time_s", "seconds", "t")

_FORMAT_NAMES: dict[str, tuple[str, ...]] = {
    "livelink": tuple(LIVELINK_NAMES[n] for n in ARKIT_NAMES),
    "arkit": ARKIT_NAMES,
}
#: Takes larger than this are refused before reading (over 3 hours of Live Link Face at 60 fps).
MAX_TAKE_BYTES = 512 << 20
#: Rows parsed at a time: each chunk's text becomes numbers and is let go before the next is read.
_CHUNK_ROWS = 2048
#: One parse at a time in a process: parsing holds the GIL throughout, so two at once take as long as one after the
#: other, hold twice the memory, and starve every other thread meanwhile (the studio's frames, for one).
_PARSE_LOCK = threading.Lock()
#: No row of a take is near this long (a Live Link Face row is about 700 characters); a longer line is refused
#: before the CSV parser splits it into millions of cells.
MAX_LINE_CHARS = 1 << 16
_TIMECODE_RE = re.compile(r"^(\d+):(\d{2}):(\d{2})[:;.](\d+)(?:\.(\d+))?$")


@dataclass
class Take:
    """One recorded take.

    ``weights`` is (n_frames, 52) float32 in canonical ARKit order, clipped to [0, 1]. ``timecodes`` and
    ``extra_columns`` hold text exactly as read. ``header`` is the column order of the source file (None for a take
    built in memory: the writer then uses the format's usual layout). ``source_values`` is (n_frames, 52) float64 as
    read (clipped), so that a writer puts back untouched values digit for digit rather than re-rounded via float32.
    """

    weights: np.ndarray
    format: TakeFormat
    path: Path | None = None
    timecodes: list[str] | None = None
    extra_columns: dict[str, list[str]] = field(default_factory=dict)
    fps: float | None = None
    header: tuple[str, ...] | None = None
    source_values: np.ndarray | None = field(default=None, repr=False)
    #: (n_frames, 9) float64 of a Live Link Face take's head and eye angle columns (radians, the app's order
    #: ``LIVELINK_ANGLE_COLUMNS``), None when the file lacks them. The columns stay in ``extra_columns`` verbatim.
    angles: np.ndarray | None = field(default=None, repr=False)

    @property
    def n_frames(self) -> int:
        return int(self.weights.shape[0])

    def time_column(self) -> str | None:
        """Name of the column that holds ``timecodes`` (None when the take has none)."""
        if self.timecodes is None:
            return None
        if self.header is not None:
            found = _find_time_column(self.header, self.format)
            if found is not None:
                return found
        return LIVELINK_TIMECODE if self.format == "livelink" else "time"


def resolve_take(take: str | Path) -> Path:
    """``take`` as a file when one is there, else the bundled take of that name (``alex_rom_3``, with or without
    ``.csv``), as the command line finds them from any directory. InputFormatError naming both when it is neither."""
    path = Path(take)
    if path.exists() or path.parent != Path("."):
        return path  # a path: read_take reports a missing or malformed file
    bundled = {p.stem: p for p in bundled_takes()}
    found = bundled.get(path.stem if path.suffix == ".csv" else str(take))
    if found is None:
        raise InputFormatError(f"no such file, nor a bundled take of that name (bundled: "
                               f"{', '.join(bundled) or 'none'})", path=path)
    return found


def read_take(path: str | Path, max_bytes: int = MAX_TAKE_BYTES) -> Take:
    """Read one take, sniffing its format from the header. ``path`` is a CSV file or the name of a bundled take
    (:func:`resolve_take`). InputFormatError on anything malformed, and for a file over ``max_bytes`` before a byte
    is read.

    The parse streams: rows are turned into numbers a chunk at a time, so what it holds is the take's arrays and
    verbatim columns (about twice the file's size for a Live Link Face take) rather than the file as Python lists of
    strings. One take is parsed at a time in a process (see :data:`_PARSE_LOCK`); what the parse freed is handed back
    to the system when it ends.
    """
    path = resolve_take(path)
    if not path.exists():
        raise InputFormatError("no such file", path=path)
    fd = open_regular(path, lambda problem: InputFormatError(problem, path=path), max_bytes)
    with _PARSE_LOCK:
        try:
            with open(fd, newline="", encoding="utf-8-sig") as fh:
                return _parse(_numbered_rows(fh, path), path)
        except UnicodeDecodeError as err:
            raise InputFormatError(f"not UTF-8 text (byte {err.start})", path=path) from err
        except OSError as err:
            raise InputFormatError(f"cannot read: {err.strerror}", path=path) from err
        finally:
            release_freed_memory()


def _parse(rows: Iterator[tuple[int, list[str]]], path: Path) -> Take:
    """The take in ``rows`` (line number, cells), its header first, parsed :data:`_CHUNK_ROWS` rows at a time."""
    first = next(rows, None)
    if first is None:
        raise InputFormatError("empty file: expected a header row of blendshape names", path=path, line=1)
    header_line, header_cells = first
    header = tuple(h.strip() for h in header_cells)
    fmt = _sniff(header, path, header_line)
    columns = {name: i for i, name in enumerate(header)}
    names = _FORMAT_NAMES[fmt]
    weight_at = [columns[n] for n in names]
    angle_at = ([columns[c] for c in LIVELINK_ANGLE_COLUMNS]
                if fmt == "livelink" and all(c in columns for c in LIVELINK_ANGLE_COLUMNS) else None)
    time_col = _find_time_column(header, fmt)
    timecodes: list[str] | None = [] if time_col is not None else None
    time_at = columns[time_col] if time_col is not None else -1
    extra: dict[str, list[str]] = {h: [] for h in header if h not in set(names) and h != time_col}
    extra_at = [(extra[h], columns[h]) for h in extra]
    value_chunks: list[np.ndarray] = []
    angle_chunks: list[np.ndarray] = []
    while chunk := list(itertools.islice(rows, _CHUNK_ROWS)):
        for line, row in chunk:
            if len(row) != len(header):
                raise InputFormatError(f"row has {len(row)} fields, header has {len(header)}", path=path, line=line)
        value_chunks.append(_parse_numbers([[row[i] for i in weight_at] for _, row in chunk], names, chunk, path))
        if angle_at is not None:
            angle_chunks.append(_parse_numbers([[row[i] for i in angle_at] for _, row in chunk],
                                               LIVELINK_ANGLE_COLUMNS, chunk, path))
        if timecodes is not None:
            timecodes.extend(row[time_at] for _, row in chunk)
        for kept, i in extra_at:
            kept.extend(row[i] for _, row in chunk)
    if not value_chunks:
        raise InputFormatError("no frames after the header", path=path, line=header_line + 1)
    values = np.concatenate(value_chunks)
    del value_chunks
    n_clipped = int(np.count_nonzero((values < 0.0) | (values > 1.0)))
    if n_clipped:
        log.info("%s: clipped %d of %d values to [0, 1]", path, n_clipped, values.size)
    np.clip(values, 0.0, 1.0, out=values)
    angles = np.concatenate(angle_chunks) if angle_at is not None else None
    return Take(weights=values.astype(np.float32), format=fmt, path=path, timecodes=timecodes, extra_columns=extra,
                fps=_fps(timecodes) if timecodes else None, header=header,
                source_values=values, angles=angles)


def read_takes(paths: Iterable[str | Path]) -> list[Take]:
    """Read several takes (see :func:`read_take`)."""
    return [read_take(p) for p in paths]


def write_take(path: str | Path, take: Take, weights: np.ndarray | None = None) -> None:
    """Write ``take`` in the format it was read in, with its timecodes and untouched columns.

    ``weights`` (n_frames, 52) overrides ``take.weights``. Values equal (as float32) to what was read are written
    from ``source_values``, so a channel the caller did not change comes back exactly as it was read.
    """
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        _write_csv(fh, take, weights)


def take_csv(take: Take, weights: np.ndarray | None = None) -> str:
    """The text :func:`write_take` would write, for a caller that sends it rather than saves it."""
    out = io.StringIO(newline="")
    _write_csv(out, take, weights)
    return out.getvalue()


def _write_csv(fh: TextIO, take: Take, weights: np.ndarray | None) -> None:
    new = np.asarray(take.weights if weights is None else weights, dtype=np.float32)
    n = take.n_frames
    if new.shape != (n, N_CHANNELS):
        raise ValueError(f"weights must have shape ({n}, {N_CHANNELS}), got {new.shape}")
    if not np.all(np.isfinite(new)):
        raise ValueError("weights must be finite")
    values = np.clip(new, 0.0, 1.0).astype(np.float64)
    if take.source_values is not None and take.source_values.shape == new.shape:
        # Compared with the source itself, not take.weights, which a caller may have changed in place.
        untouched = new == take.source_values.astype(np.float32)
        values[untouched] = take.source_values[untouched]
    if take.timecodes is not None and len(take.timecodes) != n:
        raise ValueError(f"take has {len(take.timecodes)} timecodes for {n} frames")
    for name, col in take.extra_columns.items():
        if len(col) != n:
            raise ValueError(f"extra column {name!r} has {len(col)} values for {n} frames")

    names = _FORMAT_NAMES[take.format]
    header = take.header if take.header is not None else _default_header(take)
    time_col = take.time_column()
    fmt = "%.10f" if take.format == "livelink" else "%r"  # the app's fixed 10 decimals; shortest round trip else
    text = [[fmt % v for v in row] for row in values.tolist()]
    position = {n: j for j, n in enumerate(names)}
    columns: list[Sequence[str]] = []
    for h in header:
        if h in take.extra_columns:
            columns.append(take.extra_columns[h])
        elif h == time_col and take.timecodes is not None:
            columns.append(take.timecodes)
        elif h in position:
            columns.append([r[position[h]] for r in text])
        else:
            raise ValueError(f"header column {h!r} has no data in the take")
    writer = csv.writer(fh, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(zip(*columns, strict=True))


def _bounded_lines(fh: TextIO, path: Path) -> Iterator[str]:
    """The lines of ``fh``, refusing one longer than MAX_LINE_CHARS before it is held whole."""
    for number in itertools.count(1):
        line = fh.readline(MAX_LINE_CHARS + 1)
        if not line:
            return
        if len(line) > MAX_LINE_CHARS:
            raise InputFormatError(f"line longer than {MAX_LINE_CHARS} characters: not a take", path=path,
                                   line=number)
        yield line


def _numbered_rows(fh: TextIO, path: Path) -> Iterator[tuple[int, list[str]]]:
    """(line number, row) for each non-blank row; line numbers are 1-based physical lines where the row ends."""
    reader = csv.reader(_bounded_lines(fh, path))
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as err:  # e.g. a field over the parser's limit: say where
            raise InputFormatError(f"malformed CSV: {err}", path=path, line=reader.line_num) from err
        if row and any(cell.strip() for cell in row):
            yield reader.line_num, row


def _sniff(header: tuple[str, ...], path: Path, line: int) -> TakeFormat:
    seen = set(header)
    dupes = sorted({h for h in header if header.count(h) > 1})
    if dupes:
        raise InputFormatError(f"duplicate columns {', '.join(dupes)}", path=path, line=line, field=dupes[0])
    hits = {fmt: sum(n in seen for n in names) for fmt, names in _FORMAT_NAMES.items()}
    fmt: TakeFormat = "livelink" if hits["livelink"] >= hits["arkit"] else "arkit"
    if hits[fmt] == 0:
        raise InputFormatError("header names no blendshapes: expected Live Link Face (PascalCase, e.g. "
                               "'EyeBlinkLeft') or ARKit (camelCase, e.g. 'eyeBlinkLeft') column names",
                               path=path, line=line)
    missing = [n for n in _FORMAT_NAMES[fmt] if n not in seen]
    if missing:
        kind = "Live Link Face" if fmt == "livelink" else "ARKit"
        raise InputFormatError(f"{kind} header lacks {len(missing)} of the 52 channels: {', '.join(missing)}",
                               path=path, line=line, field=missing[0])
    return fmt


def _find_time_column(header: Sequence[str], fmt: TakeFormat) -> str | None:
    if fmt == "livelink":
        return LIVELINK_TIMECODE if LIVELINK_TIMECODE in header else None
    for h in header:
        if h.lower() in ARKIT_TIME_COLUMNS:
            return h
    return None


def _parse_numbers(cells: list[list[str]], names: tuple[str, ...], data: list[tuple[int, list[str]]],
                   path: Path) -> np.ndarray:
    """(n_frames, len(names)) float64 from text; the first bad cell is reported by line and column name.

    Numbers are CSV numbers: Python's ``0_5`` (which float() reads as 5.0) is not one.
    """
    try:
        if any("_" in cell for row in cells for cell in row):
            raise ValueError("an underscore in a number")
        values = np.array(cells, dtype=np.float64)
    except ValueError:
        for (line, _), row in zip(data, cells, strict=True):
            for name, cell in zip(names, row, strict=True):
                try:
                    if "_" in cell:
                        raise ValueError(cell)
                    float(cell)
                except ValueError:
                    raise InputFormatError(f"not a number: {cell!r}", path=path, line=line, field=name) from None
        raise  # pragma: no cover - numpy and float() disagree only on exotic input
    bad = np.argwhere(~np.isfinite(values))
    if bad.size:
        r, c = bad[0]
        raise InputFormatError(f"non-finite value {cells[r][c]!r}", path=path, line=data[r][0], field=names[c])
    return values


def _timecode_seconds(tc: str) -> tuple[int, int] | None:
    """(whole seconds, frame) of an ``HH:MM:SS:FF[.mmm]`` timecode, None if it is not one."""
    m = _TIMECODE_RE.match(tc.strip())
    if not m:
        return None
    hh, mm, ss, ff = (int(g) for g in m.groups()[:4])
    return hh * 3600 + mm * 60 + ss, ff


def _fps(timecodes: list[str]) -> float | None:
    """Frame rate from the timecodes: seconds as numbers, or SMPTE-style timecodes; None when they do not tell."""
    try:
        seconds = np.array([float(t) for t in timecodes])
    except ValueError:
        seconds = None
    if seconds is not None:
        steps = np.diff(seconds)
        if steps.size == 0 or not np.all(np.isfinite(steps)) or np.median(steps) <= 0:
            return None
        return float(1.0 / np.median(steps))
    parsed = [_timecode_seconds(t) for t in timecodes]
    if any(p is None for p in parsed):
        return None
    # The timecode's own frame base (24, 30, 60...) is not written down, so count frames between the first and the
    # last change of the whole second instead: robust to any base, exact when no frame was dropped.
    whole = [p[0] for p in parsed if p is not None]
    changes = [i for i in range(1, len(whole)) if whole[i] != whole[i - 1]]
    if len(changes) < 2 or whole[changes[-1]] <= whole[changes[0]]:
        return None
    fps = (changes[-1] - changes[0]) / (whole[changes[-1]] - whole[changes[0]])
    return float(round(fps, 3)) if math.isfinite(fps) else None


def _default_header(take: Take) -> tuple[str, ...]:
    """Column layout for a take built in memory: the way Live Link Face or a plain ARKit CSV lays it out."""
    time_col = take.time_column()
    head = [time_col] if time_col is not None else []
    extras = list(take.extra_columns)
    if take.format == "livelink":
        lead = [c for c in extras if c == "BlendShapeCount"]
        rest = [c for c in extras if c != "BlendShapeCount"]
        return tuple(head + lead + list(LIVELINK_HEADER_ORDER) + rest)
    return tuple(head + list(ARKIT_NAMES) + extras)
