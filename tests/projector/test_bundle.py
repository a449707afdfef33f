"""The model bundle: round trip and every check a loader makes (onmodel.projector.bundle)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from onmodel.errors import BundleError
from onmodel.projector.bundle import (
    DEFAULT_MODEL_DIR,
    MANIFEST_FILE,
    WEIGHTS_FILE,
    RegionSpec,
    load_bundle,
    region_specs,
    save_bundle,
)
from onmodel.schema import ARKIT_NAMES, DEFAULT_REGIONS
from tests.projector.projector_helpers import default_specs, random_weights, write_bundle


def test_round_trip_keeps_weights_and_manifest(tmp_path):
    specs = default_specs()
    weights = random_weights(specs, seed=3)
    path = save_bundle(tmp_path / "m", specs, weights, DEFAULT_REGIONS["gaze"],
                       corpus=[{"file": "a.csv", "sha256": "ab" * 32, "frames": 10}],
                       training={"seed": 3, "loss": np.float32(0.25), "widths": np.array([7, 4, 7])},
                       metrics={"top": {"mse": 0.01}})
    manifest, loaded = load_bundle(path)
    assert manifest["format"] == "onmodel-manifold" and manifest["format_version"] == 1
    assert manifest["channels"] == list(ARKIT_NAMES)
    assert [r["name"] for r in manifest["regions"]] == ["top", "bottom"]
    top = manifest["regions"][0]
    assert top["hidden"] == [7, 4, 7] and top["encoder_layers"] == 2
    assert top["layers"][0] == {"in": 15, "out": 7, "activation": "relu"}
    assert top["layers"][-1] == {"in": 7, "out": 15, "activation": "sigmoid"}
    assert manifest["training"]["loss"] == 0.25 and manifest["training"]["widths"] == [7, 4, 7]
    assert len(manifest["weights_sha256"]) == 64 and manifest["onmodel_version"]
    for name in ("top", "bottom"):
        assert len(loaded[name]) == 4
        for (w, b), (w0, b0) in zip(loaded[name], weights[name], strict=True):
            assert w.dtype == np.float32 and b.dtype == np.float32
            np.testing.assert_array_equal(w, w0)
            np.testing.assert_array_equal(b, b0)
    assert region_specs(manifest) == specs


def test_npz_has_the_agreed_keys_and_no_pickles(bundle_dir):
    with np.load(bundle_dir / WEIGHTS_FILE, allow_pickle=False) as npz:
        keys = set(npz.files)
        assert npz["top.0.weight"].shape == (15, 7) and npz["bottom.3.bias"].shape == (29,)
    assert keys == {f"{r}.{i}.{k}" for r in ("top", "bottom") for i in range(4) for k in ("weight", "bias")}


def test_default_model_dir_is_inside_the_package():
    assert DEFAULT_MODEL_DIR.parts[-3:] == ("projector", "models", "default")


def _edit_manifest(path, **changes):
    manifest = json.loads((path / MANIFEST_FILE).read_text())
    manifest.update(changes)
    (path / MANIFEST_FILE).write_text(json.dumps(manifest))
    return manifest


def _rewrite_weights(path, **arrays):
    """Replace arrays in weights.npz and re-sign it, so only the content check can catch the change."""
    import hashlib
    with np.load(path / WEIGHTS_FILE) as npz:
        data = {k: npz[k] for k in npz.files}
    data.update(arrays)
    for k in [k for k, v in arrays.items() if v is None]:
        del data[k]
    np.savez(path / WEIGHTS_FILE, **data)
    _edit_manifest(path, weights_sha256=hashlib.sha256((path / WEIGHTS_FILE).read_bytes()).hexdigest())


@pytest.mark.parametrize("damage, message", [
    (lambda p: shutil.rmtree(p), "no such model directory"),
    (lambda p: (p / MANIFEST_FILE).unlink(), "manifest.json: missing"),
    (lambda p: (p / WEIGHTS_FILE).unlink(), "weights.npz: missing"),
    (lambda p: (p / MANIFEST_FILE).write_text("{not json"), "not valid JSON"),
    (lambda p: (p / MANIFEST_FILE).write_text("[1, 2]"), "not a JSON object"),
    (lambda p: _edit_manifest(p, format="something-else"), "format is 'something-else'"),
    (lambda p: _edit_manifest(p, format_version=2), "format_version 2 is not supported"),
    (lambda p: _edit_manifest(p, schema="mediapipe"), "schema 'mediapipe'"),
    (lambda p: _edit_manifest(p, channels=list(ARKIT_NAMES[::-1])), "not the 52 ARKit names"),
    (lambda p: _edit_manifest(p, weights_file="../../etc/passwd"), "plain file name"),
    (lambda p: _edit_manifest(p, passthrough=["eyeLookDownLeft"]), "neither projected nor passed through"),
    (lambda p: _edit_manifest(p, passthrough=[*DEFAULT_REGIONS["gaze"], "jawOpen"]), "'jawOpen' is in both"),
    (lambda p: _edit_manifest(p, passthrough=[*DEFAULT_REGIONS["gaze"], "jawOpened"]), "unknown channel"),
    (lambda p: (p / WEIGHTS_FILE).write_bytes((p / WEIGHTS_FILE).read_bytes()[:-10] + b"x" * 10), "sha256"),
    (lambda p: _rewrite_weights(p, **{"top.1.weight": np.zeros((7, 5), np.float32)}), "shape"),
    (lambda p: _rewrite_weights(p, **{"top.1.bias": np.full(4, np.nan, np.float32)}), "non-finite"),
    (lambda p: _rewrite_weights(p, **{"bottom.2.bias": None}), "missing array 'bottom.2.bias'"),
    (lambda p: _rewrite_weights(p, **{"gaze.0.weight": np.zeros((8, 8), np.float32)}), "does not describe"),
    (lambda p: _rewrite_weights(p, **{"top.0.weight": np.zeros((15, 7), np.int32)}), "dtype int32"),
])
def test_damaged_bundles_fail_with_a_clear_bundle_error(bundle_dir, damage, message):
    damage(bundle_dir)
    with pytest.raises(BundleError, match=message) as info:
        load_bundle(bundle_dir)
    assert str(bundle_dir) in str(info.value)


def test_object_arrays_are_never_unpickled(bundle_dir):
    # An npz whose member needs pickle: loading must refuse, not execute.
    data = {"top.0.weight": np.array([object()] * 3, dtype=object)}
    np.savez(bundle_dir / WEIGHTS_FILE, **data)
    import hashlib
    _edit_manifest(bundle_dir, weights_sha256=hashlib.sha256((bundle_dir / WEIGHTS_FILE).read_bytes()).hexdigest())
    with pytest.raises(BundleError, match="without pickle"):
        load_bundle(bundle_dir)


@pytest.mark.parametrize("edit, message", [
    (lambda r: r["layers"][1].update({"in": 6}), "do not chain"),
    (lambda r: r.update({"hidden": [7, 5, 7]}), "does not match the layers"),
    (lambda r: r.update({"encoder_layers": 4}), "encoder_layers 4"),
    (lambda r: r["layers"][3].update({"activation": "softmax"}), "activation 'softmax'"),
    (lambda r: r["layers"][0].update({"out": "7"}), "not a positive integer"),
])
def test_inconsistent_region_descriptions_are_rejected(bundle_dir, edit, message):
    manifest = json.loads((bundle_dir / MANIFEST_FILE).read_text())
    edit(manifest["regions"][0])
    (bundle_dir / MANIFEST_FILE).write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match=message):
        load_bundle(bundle_dir)


def test_save_refuses_weights_that_do_not_fit_and_writes_nothing(tmp_path):
    specs = default_specs()
    weights = random_weights(specs)
    weights["top"][0] = (np.zeros((15, 6), np.float32), np.zeros(6, np.float32))
    with pytest.raises(BundleError, match="shape"):
        save_bundle(tmp_path / "m", specs, weights, DEFAULT_REGIONS["gaze"], [], {}, {})
    assert not (tmp_path / "m").exists()
    with pytest.raises(BundleError, match="no weights for region 'bottom'"):
        save_bundle(tmp_path / "m", specs, {"top": random_weights(specs)["top"]}, DEFAULT_REGIONS["gaze"], [], {}, {})


def test_regions_of_any_depth_and_encoder_split(tmp_path):
    specs = [RegionSpec("top", DEFAULT_REGIONS["top"], (5,), encoder_layers=1),
             RegionSpec("bottom", DEFAULT_REGIONS["bottom"], (16, 10, 6, 10, 16))]
    path = write_bundle(tmp_path / "deep", specs)
    manifest, weights = load_bundle(path)
    assert [len(weights[r]) for r in ("top", "bottom")] == [2, 6]
    assert manifest["regions"][1]["encoder_layers"] == 3


def test_bundle_files_are_readable_by_others(bundle_dir):
    # Written through temporary files (mkstemp makes 0600): a model is meant to be shared and committed.
    for name in (MANIFEST_FILE, WEIGHTS_FILE):
        assert (bundle_dir / name).stat().st_mode & 0o644 == 0o644


def _resign(path):
    import hashlib
    _edit_manifest(path, weights_sha256=hashlib.sha256((path / WEIGHTS_FILE).read_bytes()).hexdigest())


def test_a_huge_member_is_refused_before_it_is_read(bundle_dir):
    """A 1 MB bundle holding a 1 GiB member (zeros compress well) used to peak at 1 GiB before it was rejected."""
    import subprocess
    import sys
    import zipfile

    with zipfile.ZipFile(bundle_dir / WEIGHTS_FILE, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open("extra.npy", "w", force_zip64=True) as member:
            header = np.lib.format.header_data_from_array_1_0(np.zeros(0, np.float32))
            header["shape"] = (1 << 28,)
            np.lib.format.write_array_header_1_0(member, header)
            chunk = bytes(1 << 24)
            for _ in range(64):
                member.write(chunk)
    _resign(bundle_dir)
    assert (bundle_dir / WEIGHTS_FILE).stat().st_size < 4 << 20
    # the child's own peak: VmHWM belongs to the address space exec made (ru_maxrss keeps the forking parent's)
    code = ("import sys\nfrom onmodel.projector.bundle import load_bundle\n"
            "from onmodel.errors import BundleError\ntry:\n    load_bundle(sys.argv[1])\n"
            "except BundleError as err:\n    print(err)\n"
            "print(next(int(ln.split()[1]) for ln in open('/proc/self/status') if ln.startswith('VmHWM')) // 1024)\n")
    out = subprocess.run([sys.executable, "-c", code, str(bundle_dir)], capture_output=True, text=True, timeout=300)
    message, peak_mib = out.stdout.splitlines()
    assert "does not describe: extra" in message, out.stdout + out.stderr
    assert int(peak_mib) < 200, f"peak RSS {peak_mib} MiB"


def test_a_member_larger_than_its_manifest_shape_is_refused_unread(bundle_dir):
    import zipfile

    with np.load(bundle_dir / WEIGHTS_FILE) as npz:
        data = {k: npz[k] for k in npz.files}
    data["top.0.bias"] = np.zeros(1 << 20, np.float32)
    np.savez(bundle_dir / WEIGHTS_FILE, **data)
    _resign(bundle_dir)
    with pytest.raises(BundleError, match="top.0.bias is .* bytes, more than the manifest allows"):
        load_bundle(bundle_dir)
    with zipfile.ZipFile(bundle_dir / WEIGHTS_FILE, "w") as zf:
        zf.writestr("top.0.weight", b"not an array")
    _resign(bundle_dir)
    with pytest.raises(BundleError, match="member 'top.0.weight' is not a .npy array"):
        load_bundle(bundle_dir)


def test_a_deeply_nested_manifest_is_a_bundle_error(bundle_dir):
    (bundle_dir / MANIFEST_FILE).write_text('{"corpus": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(BundleError, match="nested too deeply"):
        load_bundle(bundle_dir)


def test_only_regular_files_are_read(bundle_dir):
    import os

    (bundle_dir / WEIGHTS_FILE).unlink()
    (bundle_dir / WEIGHTS_FILE).symlink_to("/dev/zero")
    with pytest.raises(BundleError, match="weights.npz: not a regular file"):
        load_bundle(bundle_dir)
    (bundle_dir / MANIFEST_FILE).unlink()
    os.mkfifo(bundle_dir / MANIFEST_FILE)
    with pytest.raises(BundleError, match="manifest.json: not a regular file"):
        load_bundle(bundle_dir)
