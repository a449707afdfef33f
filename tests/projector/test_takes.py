"""Readers and writer of recorded takes (onmodel.takes) on the real corpus and on good and bad files."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from onmodel.errors import InputFormatError
from onmodel.paths import bundled_takes
from onmodel.schema import ARKIT_NAMES, INDEX, LIVELINK_ANGLE_COLUMNS, LIVELINK_HEADER_ORDER, LIVELINK_NAMES
from onmodel.takes import Take, read_take, read_takes, take_csv, write_take
from tests.projector.projector_helpers import long_take


def _livelink_text(rows: np.ndarray, timecodes: list[str] | None = None) -> str:
    """A Live Link Face CSV in the app's own layout; ``rows`` is (n, 52) in canonical order."""
    canon = {LIVELINK_NAMES[n]: i for i, n in enumerate(ARKIT_NAMES)}
    header = ["Timecode", "BlendShapeCount", *LIVELINK_HEADER_ORDER, *LIVELINK_ANGLE_COLUMNS]
    lines = [",".join(header)]
    for k, row in enumerate(rows):
        tc = timecodes[k] if timecodes else f"10:00:00:{2 * k:02d}.000"
        shapes = [f"{row[canon[h]]:.10f}" for h in LIVELINK_HEADER_ORDER]
        angles = [f"{0.01 * j:.10f}" for j in range(len(LIVELINK_ANGLE_COLUMNS))]
        lines.append(",".join([tc, "61", *shapes, *angles]))
    return "\n".join(lines) + "\n"


def _arkit_text(rows: np.ndarray, header_extra: tuple[str, ...] = ("time",), order=None) -> str:
    names = list(ARKIT_NAMES) if order is None else list(order)
    lines = [",".join([*header_extra, *names])]
    for k, row in enumerate(rows):
        extra = [f"{k / 30:.6f}"] + ["note"] * (len(header_extra) - 1) if header_extra else []
        lines.append(",".join(extra + [repr(float(row[INDEX[n]])) for n in names]))
    return "\n".join(lines) + "\n"


@pytest.fixture
def rows() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform(0, 1, size=(5, 52)).round(6)


def _write(tmp_path: Path, text: str, name: str = "take.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_real_corpus_reads_with_its_frame_counts():
    takes = read_takes(bundled_takes())
    assert [p.name for p in bundled_takes()] == ["alex_rom_3.csv", "alex_rom_4.csv"]
    assert [t.n_frames for t in takes] == [4030, 3809]
    for take in takes:
        assert take.format == "livelink"
        assert take.weights.dtype == np.float32 and take.weights.shape[1] == 52
        assert take.weights.min() >= 0.0 and take.weights.max() <= 1.0
        assert take.fps == pytest.approx(30, abs=0.1)
        assert take.timecodes is not None and len(take.timecodes) == take.n_frames
        assert set(take.extra_columns) == {"BlendShapeCount", *LIVELINK_ANGLE_COLUMNS}
        assert set(take.extra_columns["BlendShapeCount"]) == {"61"}
    assert takes[0].timecodes[0] == "13:13:04:31.652"
    # First frame of alex_rom_3, JawRight (header position 17) is 0.0185036063 and JawLeft (18) is 0.
    assert takes[0].weights[0, INDEX["jawRight"]] == pytest.approx(0.0185036063)
    assert takes[0].weights[0, INDEX["jawLeft"]] == 0.0


def test_livelink_channels_are_mapped_by_name_not_position(tmp_path, rows):
    take = read_take(_write(tmp_path, _livelink_text(rows)))
    np.testing.assert_allclose(take.weights, rows, atol=1e-7)
    for name in ("jawLeft", "jawRight", "mouthLeft", "mouthRight"):
        np.testing.assert_allclose(take.weights[:, INDEX[name]], rows[:, INDEX[name]], atol=1e-7)
    assert take.timecodes == [f"10:00:00:{2 * k:02d}.000" for k in range(5)]
    assert take.extra_columns["HeadYaw"] == ["0.0000000000"] * 5


def test_arkit_csv_with_time_column_shuffled_order_and_extra_columns(tmp_path, rows):
    order = ARKIT_NAMES[::-1]
    take = read_take(_write(tmp_path, _arkit_text(rows, ("time", "comment"), order)))
    assert take.format == "arkit"
    np.testing.assert_allclose(take.weights, rows, atol=1e-7)
    assert take.timecodes[1] == f"{1 / 30:.6f}"
    assert take.fps == pytest.approx(30, rel=1e-3)
    assert take.extra_columns == {"comment": ["note"] * 5}


def test_arkit_csv_without_time_column(tmp_path, rows):
    take = read_take(_write(tmp_path, _arkit_text(rows, ())))
    assert take.timecodes is None and take.fps is None and take.extra_columns == {}
    np.testing.assert_allclose(take.weights, rows, atol=1e-7)


def test_values_are_clipped_and_counted_in_the_log(tmp_path, rows, caplog):
    rows = rows.copy()
    rows[0, 0], rows[1, 5], rows[2, 51] = -0.25, 1.5, 1.053
    with caplog.at_level(logging.INFO, logger="onmodel.takes"):
        take = read_take(_write(tmp_path, _arkit_text(rows)))
    assert take.weights[0, 0] == 0.0 and take.weights[1, 5] == 1.0 and take.weights[2, 51] == 1.0
    assert "clipped 3 of 260 values" in caplog.text


def test_round_trip_is_byte_identical_for_an_unclipped_take(tmp_path, rows):
    for name, text in (("ll.csv", _livelink_text(rows)), ("ak.csv", _arkit_text(rows, ("Time", "comment")))):
        src = _write(tmp_path, text, name)
        out = tmp_path / f"out_{name}"
        write_take(out, read_take(src))
        assert out.read_text() == text


def test_real_take_round_trip_keeps_timecodes_columns_and_values(tmp_path):
    src = bundled_takes()[0]
    take = read_take(src)
    out = tmp_path / "copy.csv"
    write_take(out, take)
    back = read_take(out)
    np.testing.assert_array_equal(back.weights, take.weights)
    assert back.timecodes == take.timecodes and back.extra_columns == take.extra_columns
    assert back.header == take.header
    # Only lines holding a value above 1 (now clipped) differ from the original.
    original, written = src.read_text().splitlines(), out.read_text().splitlines()
    assert len(original) == len(written)
    differing = [i for i, (a, b) in enumerate(zip(original, written, strict=True)) if a != b]
    assert 0 < len(differing) < 5


def test_write_with_new_weights_keeps_format_and_untouched_columns(tmp_path, rows):
    take = read_take(_write(tmp_path, _livelink_text(rows)))
    new = take.weights.copy()
    new[:, INDEX["jawOpen"]] = 0.5
    out = tmp_path / "out.csv"
    write_take(out, take, new)
    back = read_take(out)
    assert back.format == "livelink" and back.header == take.header
    np.testing.assert_allclose(back.weights, new, atol=1e-9)
    assert back.timecodes == take.timecodes and back.extra_columns == take.extra_columns
    header, first = out.read_text().splitlines()[:2]
    assert first.split(",")[header.split(",").index("JawOpen")] == "0.5000000000"


def test_weights_changed_in_place_are_written(tmp_path, rows):
    take = read_take(_write(tmp_path, _livelink_text(rows)))
    take.weights[:, INDEX["tongueOut"]] = 0.25
    write_take(tmp_path / "out.csv", take)
    assert np.all(read_take(tmp_path / "out.csv").weights[:, INDEX["tongueOut"]] == 0.25)


def test_take_built_in_memory_writes_the_livelink_layout(tmp_path, rows):
    take = Take(weights=rows.astype(np.float32), format="livelink",
                timecodes=[f"00:00:00:{k:02d}.000" for k in range(5)],
                extra_columns={"BlendShapeCount": ["61"] * 5})
    out = tmp_path / "rec.csv"
    write_take(out, take)
    header = out.read_text().splitlines()[0].split(",")
    assert header == ["Timecode", "BlendShapeCount", *LIVELINK_HEADER_ORDER]
    np.testing.assert_allclose(read_take(out).weights, take.weights, atol=1e-9)


def test_writer_rejects_wrong_shapes(tmp_path, rows):
    take = read_take(_write(tmp_path, _arkit_text(rows)))
    with pytest.raises(ValueError, match="shape"):
        write_take(tmp_path / "o.csv", take, np.zeros((4, 52)))
    with pytest.raises(ValueError, match="finite"):
        write_take(tmp_path / "o.csv", take, np.full((5, 52), np.nan))


def _lines(rows: np.ndarray) -> list[str]:
    return _arkit_text(rows).splitlines()


@pytest.mark.parametrize("case, line, field, message", [
    ("empty", 1, None, "empty file"),
    ("blank", 1, None, "empty file"),
    ("header_only", 2, None, "no frames"),
    ("no_names", 1, None, "names no blendshapes"),
    ("missing", 1, "jawOpen", "lacks 1 of the 52"),
    ("duplicate", 1, "jawOpen", "duplicate"),
    ("nan", 3, "eyeBlinkLeft", "non-finite"),
    ("inf", 4, "tongueOut", "non-finite"),
    ("text", 3, "mouthClose", "not a number: 'abc'"),
    ("empty_cell", 2, "eyeBlinkLeft", "not a number: ''"),
    ("ragged", 4, None, "54 fields, header has 53"),
])
def test_bad_files_name_file_line_and_field(tmp_path, rows, case, line, field, message):
    lines = _lines(rows)
    cells = [ln.split(",") for ln in lines]
    col = {n: i for i, n in enumerate(cells[0])}
    if case == "empty":
        text = ""
    elif case == "blank":
        text = "\n\n"
    elif case == "header_only":
        text = lines[0] + "\n"
    elif case == "no_names":
        text = "a,b,c\n1,2,3\n"
    elif case in ("missing", "duplicate"):
        cells[0][col["jawOpen"]] = "jawOpenish" if case == "missing" else "jawOpen"
        if case == "duplicate":
            cells[0][col["jawForward"]] = "jawOpen"
        text = "\n".join(",".join(c) for c in cells)
    else:
        r, name, value = {"nan": (2, "eyeBlinkLeft", "nan"), "inf": (3, "tongueOut", "inf"),
                          "text": (2, "mouthClose", "abc"), "empty_cell": (1, "eyeBlinkLeft", ""),
                          "ragged": (3, None, None)}[case]
        if name is None:
            cells[r].append("0.5")
        else:
            cells[r][col[name]] = value
        text = "\n".join(",".join(c) for c in cells)
    path = _write(tmp_path, text)
    with pytest.raises(InputFormatError, match=message) as info:
        read_take(path)
    err = info.value
    assert err.path == path and err.line == line and err.field == field
    assert str(path) in str(err)


def test_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputFormatError, match="no such file"):
        read_take(tmp_path / "nope.csv")


def test_blank_lines_are_skipped_and_line_numbers_stay_physical(tmp_path, rows):
    lines = _lines(rows)
    cells = lines[3].split(",")
    cells[5] = "oops"
    text = "\n".join([lines[0], "", lines[1], "", lines[2], cells and ",".join(cells)]) + "\n\n"
    with pytest.raises(InputFormatError) as info:
        read_take(_write(tmp_path, text))
    assert info.value.line == 6


def test_python_numeric_underscores_are_not_numbers(tmp_path, rows):
    """float('0_5') is 5.0 to Python; in a CSV it is a typo, never five."""
    cells = [ln.split(",") for ln in _lines(rows)]
    cells[2][cells[0].index("mouthClose")] = "0_5"
    path = _write(tmp_path, "\n".join(",".join(c) for c in cells))
    with pytest.raises(InputFormatError, match="not a number: '0_5'") as info:
        read_take(path)
    assert info.value.line == 3 and info.value.field == "mouthClose"


def test_a_field_over_the_csv_limit_names_file_and_line(tmp_path, rows):
    lines = _lines(rows)
    lines[3] = '"' + "x" * 200_000 + '"' + lines[3][lines[3].index(","):]
    path = _write(tmp_path, "\n".join(lines) + "\n")
    with pytest.raises(InputFormatError) as info:
        read_take(path)
    assert info.value.path == path and info.value.line == 4, str(info.value)


def test_a_huge_line_is_refused_with_bounded_memory(tmp_path):
    """A 300 MB single CSV line used to peak at 5.8 GB: the parser split it into cells before anything checked it."""
    import subprocess
    import sys

    path = tmp_path / "one_line.csv"
    with path.open("w") as fh:
        for _ in range(100):
            fh.write("0," * 500_000)  # 100 MB, one line, 50 million cells
    # the child's own peak: VmHWM belongs to the address space exec made (ru_maxrss keeps the forking parent's)
    code = ("import sys\nfrom onmodel.takes import read_take\nfrom onmodel.errors import InputFormatError\n"
            "try:\n    read_take(sys.argv[1])\nexcept InputFormatError as err:\n    print(err)\n"
            "print(next(int(ln.split()[1]) for ln in open('/proc/self/status') if ln.startswith('VmHWM')) // 1024)\n")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=300)
    message, peak_mib = out.stdout.splitlines()
    assert f"{path}:1: line longer than" in message, out.stdout + out.stderr
    assert int(peak_mib) < 200, f"peak RSS {peak_mib} MiB reading a 100 MB line"


def test_a_fifo_is_refused_without_blocking(tmp_path):
    import os

    fifo = tmp_path / "take.csv"
    os.mkfifo(fifo)
    with pytest.raises(InputFormatError, match="not a regular file"):
        read_take(fifo)


def test_take_csv_is_the_text_write_take_writes(tmp_path):
    take = read_take(bundled_takes()[0])
    weights = take.weights.copy()
    weights[::7, INDEX["jawOpen"]] = 0.25
    out = tmp_path / "copy.csv"
    write_take(out, take, weights)
    assert take_csv(take, weights) == out.read_text(encoding="utf-8")
    assert take_csv(take).splitlines()[0].split(",")[:2] == list(take.header[:2])


def test_a_bundled_take_opens_by_name_from_python_as_from_the_cli(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = bundled_takes()[0]
    by_path = read_take(first)
    for name in (first.stem, first.name):
        take = read_take(name)
        assert take.path == first
        np.testing.assert_array_equal(take.weights, by_path.weights)
    with pytest.raises(InputFormatError, match=r"nosuch: no such file, nor a bundled take of that name \(bundled: "):
        read_take("nosuch")


# -- reading large takes: streamed, bounded, one at a time --------------------------------------------------------
def test_a_long_take_is_read_in_about_its_own_size_and_the_memory_comes_back(tmp_path: Path) -> None:
    """A take's read used to hold the file as Python lists of strings: 7.5 times a 20 MB file at its peak here
    (16 times in the studio), and the memory did not all come back."""
    import subprocess
    import sys

    path = long_take(tmp_path / "long.csv", 20_000_000)
    size_mib = path.stat().st_size / (1 << 20)
    code = ("import gc, sys\nfrom onmodel.memory import rss_bytes\nfrom onmodel.takes import read_take\n"
            "before = rss_bytes()\ntake = read_take(sys.argv[1])\nprint(take.n_frames)\ndel take\ngc.collect()\n"
            "after = rss_bytes()\n"
            "peak = next(int(ln.split()[1]) for ln in open('/proc/self/status') if ln.startswith('VmHWM')) * 1024\n"
            "print((peak - before) / 2**20, (after - before) / 2**20)\n")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=300)
    frames, figures = out.stdout.splitlines()
    grew, kept = (float(x) for x in figures.split())
    assert int(frames) > 20_000, out.stderr
    assert grew < 4 * size_mib, f"reading {size_mib:.0f} MiB grew the process by {grew:.0f} MiB"
    assert kept < 0.75 * size_mib, f"{kept:.0f} MiB of the read was not given back"


def test_rows_past_the_first_chunk_keep_their_line_numbers_and_values(tmp_path: Path) -> None:
    rows = np.random.default_rng(3).uniform(0, 1, (5000, 52))
    path = _write(tmp_path, _livelink_text(rows, [f"{k}" for k in range(5000)]))
    take = read_take(path)
    np.testing.assert_allclose(take.weights, rows, atol=1e-9)
    assert take.timecodes == [f"{k}" for k in range(5000)] and take.extra_columns["BlendShapeCount"] == ["61"] * 5000
    assert take.angles is not None and take.angles.shape == (5000, 9)
    lines = path.read_text().splitlines()
    lines[4601] = lines[4601].replace(lines[4601].split(",")[5], "x", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError) as info:
        read_take(path)
    assert info.value.line == 4602 and "not a number: 'x'" in str(info.value)
    lines[4601] = lines[1]
    lines[4900] += ",1"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match="row has 64 fields, header has 63") as info:
        read_take(path)
    assert info.value.line == 4901


def test_a_take_over_the_callers_limit_is_refused_unread(tmp_path: Path) -> None:
    from onmodel.takes import MAX_TAKE_BYTES

    path = _write(tmp_path, _livelink_text(np.zeros((10, 52))))
    with pytest.raises(InputFormatError, match=f"{path.stat().st_size} bytes, more than the 1000 allowed"):
        read_take(path, max_bytes=1000)
    huge = tmp_path / "huge.csv"
    with huge.open("wb") as fh:
        fh.truncate(MAX_TAKE_BYTES + 1)  # sparse: nothing is written
    with pytest.raises(InputFormatError, match=f"more than the {MAX_TAKE_BYTES} allowed"):
        read_take(huge)
