"""Rig bundles get the checks model bundles get (:mod:`onmodel.npz`): a regular file, every member's size checked from
its headers before it is read, caps on counts. Each case used to crash, hang or take gigabytes in ``onmodel rig``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import urllib.error
import urllib.request
import zipfile
from pathlib import Path

import numpy as np
import pytest

from onmodel.errors import BundleError
from onmodel.viewer.rig import DEFAULT_RIG, MAX_COORDINATE_CM, MAX_NAME_CHARS, MAX_SHAPES, Rig

#: The child's own peak: VmHWM belongs to the address space exec made (ru_maxrss keeps the forking parent's).
PEAK_MIB = "next(int(ln.split()[1]) for ln in open('/proc/self/status') if ln.startswith('VmHWM')) // 1024"


def _arrays() -> dict[str, np.ndarray]:
    with np.load(DEFAULT_RIG) as data:
        return {k: data[k] for k in data.files}


def _write_npz(path: Path, arrays: dict[str, np.ndarray], *, huge: tuple[str, tuple[int, ...], np.dtype] | None = None,
               ) -> Path:
    """An npz of ``arrays``; with ``huge`` = (key, shape, dtype) that member's header declares ``shape`` and its data
    is zeros, deflated as they stream (a bomb: a few MB of file)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key, value in arrays.items():
            if huge is not None and key == huge[0]:
                continue
            with zf.open(f"{key}.npy", "w") as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
        if huge is not None:
            key, shape, dtype = huge
            with zf.open(f"{key}.npy", "w", force_zip64=True) as member:
                header = np.lib.format.header_data_from_array_1_0(np.zeros(0, dtype))
                header["shape"] = shape
                np.lib.format.write_array_header_2_0(member, header)
                left, chunk = int(np.prod(shape)) * np.dtype(dtype).itemsize, bytes(16 << 20)
                while left > 0:
                    member.write(chunk[:left])
                    left -= len(chunk)
    return path


def _rig_info(path: Path, timeout_s: float = 120) -> tuple[int, str, int]:
    """``onmodel rig info PATH`` in a child: (exit status, stderr, the child's peak resident MiB)."""
    code = ("import sys\nfrom onmodel.cli import main\nrc = main(['rig', 'info', sys.argv[1]])\n"
            f"print({PEAK_MIB}, file=sys.stderr)\nsys.exit(rc)\n")
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=timeout_s)
    *lines, peak = done.stderr.strip().splitlines() or ["", "0"]
    return done.returncode, "\n".join(lines), int(peak) if peak.isdigit() else -1


def test_a_header_declaring_a_trillion_elements_is_refused_unread(tmp_path: Path) -> None:
    """It used to end in numpy's _ArrayMemoryError traceback."""
    arrays = _arrays()
    path = tmp_path / "trillion.npz"
    with zipfile.ZipFile(_write_npz(path, {k: v for k, v in arrays.items() if k != "shape_deltas"}), "a") as zf:
        with zf.open("shape_deltas.npy", "w") as member:
            header = np.lib.format.header_data_from_array_1_0(np.zeros(0, np.float16))
            header["shape"] = (333_333_333_334, 3)
            np.lib.format.write_array_header_1_0(member, header)
            member.write(bytes(1024))
    rc, err, peak = _rig_info(path)
    assert rc == 2 and "Traceback" not in err, err
    assert f"{path}: not a readable rig bundle (shape_deltas has shape (333333333334, 3)" in err, err
    assert peak < 200, f"peak RSS {peak} MiB"


@pytest.mark.slow
def test_a_deflate_bomb_is_refused_from_its_zip_header(tmp_path: Path) -> None:
    """600 MB of zeros deflated to under a megabyte: it used to be inflated and accepted (2.35 GiB for 4.5 MB)."""
    path = _write_npz(tmp_path / "bomb.npz", _arrays(), huge=("shape_deltas", (100_000_000, 3), np.float16))
    assert path.stat().st_size < 4 << 20
    rc, err, peak = _rig_info(path, timeout_s=300)
    assert rc == 2 and "Traceback" not in err, err
    assert "shape_deltas is 600000" in err and "more than a rig bundle allows" in err, err
    assert peak < 200, f"peak RSS {peak} MiB"


def test_two_hundred_thousand_identity_shapes_are_refused(tmp_path: Path) -> None:
    """They used to end in MemoryError, building a 200,000-row evaluation matrix."""
    arrays = _arrays()
    n, n_vertices = 200_000, len(arrays["neutral"])
    arrays |= {"identity_names": np.array([f"i{k}" for k in range(n)]), "identity_offsets": np.arange(n + 1),
               "identity_vertices": (np.arange(n) % n_vertices).astype(np.int32),
               "identity_deltas": np.full((n, 3), 0.1, np.float16)}
    rc, err, peak = _rig_info(_write_npz(tmp_path / "identities.npz", arrays))
    assert rc == 2 and "Traceback" not in err, err
    assert "identity_" in err and "more than a rig bundle allows" in err, err
    # within the archive's limits, the count itself is refused before any matrix is built
    arrays = _arrays()
    n = MAX_SHAPES + 1
    arrays |= {"identity_names": np.array(["i"] * n), "identity_offsets": np.zeros(n + 1, np.int64)}
    with pytest.raises(BundleError, match=f"identity_names: {n} shapes, more than the {MAX_SHAPES}"):
        Rig(arrays)


def test_a_fifo_rig_is_refused_at_once(tmp_path: Path) -> None:
    """``rig info`` used to wait for ever for a writer."""
    fifo = tmp_path / "rig.npz"
    os.mkfifo(fifo)
    rc, err, _ = _rig_info(fifo, timeout_s=60)
    assert rc == 2 and f"{fifo}: not a readable rig bundle (not a regular file)" in err, err
    zero = tmp_path / "zero.npz"
    zero.symlink_to("/dev/zero")
    with pytest.raises(BundleError, match="not a regular file"):
        Rig.load(zero)


@pytest.mark.parametrize(("key", "edit", "message"), [
    ("neutral", lambda a: a.astype(np.float64) * 0 + 1e300, "neutral hold values beyond"),
    ("shape_deltas", lambda a: np.where(a == 0, 0.0, 1e300), "shape_deltas hold values beyond"),
    ("part_triangle_ranges", lambda a: a[:, ::-1], "part_triangle_ranges must give one [start, end) triangle range "
                                                  "per part, start <= end"),
    ("part_names", lambda a: np.array([n + "x" * 1000 for n in a]),
     f"part_names: a name longer than {MAX_NAME_CHARS} characters"),
])
def test_malformed_rigs_are_one_clear_error_in_rig_export(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          key: str, edit, message: str) -> None:
    """Each of these used to end ``onmodel rig export`` in a traceback (float32 overflow, negative sizes...)."""
    from onmodel.cli import main

    arrays = _arrays()
    arrays[key] = edit(arrays[key])
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    assert main(["rig", "export", str(path), "-o", str(tmp_path / "out.glb")]) == 2
    err = capsys.readouterr().err
    assert f"{path}: {message}" in err and "Traceback" not in err, err
    assert not (tmp_path / "out.glb").exists()
    assert MAX_COORDINATE_CM < 1e30  # far inside float32


@pytest.mark.slow
@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT])
def test_studio_with_a_fifo_rig_answers_face_glb_and_stops_on_a_signal(tmp_path: Path, stop: signal.Signals) -> None:
    """It used to block a thread on the FIFO: /face.glb never answered, and SIGTERM or SIGINT could not stop it."""
    from tests.viewer.studio.helpers import Studio

    fifo = tmp_path / "rig.npz"
    os.mkfifo(fifo)
    studio = Studio(tmp_path, "--rig", str(fifo)).start()
    try:
        with pytest.raises(urllib.error.HTTPError) as info:
            urllib.request.urlopen(f"{studio.base}/face.glb?token={studio.token}", timeout=60)
        assert info.value.code == 500 and "not a regular file" in info.value.read().decode()
        assert studio.proc is not None
        studio.proc.send_signal(stop)
        assert studio.proc.wait(timeout=60) == 0, "".join(studio.output)
    finally:
        studio.stop()
