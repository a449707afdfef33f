"""The model bundle: a directory with ``manifest.json`` and ``weights.npz`` (:func:`save_bundle` writes the format).

Saving needs numpy only (the trainer converts its torch tensors first); loading needs numpy only and never unpickles.
For region ``R`` and layer ``i`` the npz holds ``R.i.weight`` float32 (in, out) — forward is ``x @ W + b`` — and
``R.i.bias`` float32 (out,). A region's latent code is the activation after its first ``encoder_layers`` layers.
Everything a loader checks fails with :class:`~onmodel.errors.BundleError` naming the file and the problem.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onmodel import __version__
from onmodel.errors import BundleError
from onmodel.files import open_regular, read_regular
from onmodel.npz import read_npz
from onmodel.schema import ARKIT_NAMES, INDEX

FORMAT = "onmodel-manifold"
FORMAT_VERSION = 1
SCHEMA = "arkit52"
MANIFEST_FILE = "manifest.json"
WEIGHTS_FILE = "weights.npz"
#: The committed default model, loaded when no model is named.
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent / "models" / "default"

#: Bundles are small (the default is 20 kB): larger files are refused before they are read.
MAX_MANIFEST_BYTES = 16 << 20
MAX_WEIGHTS_BYTES = 256 << 20

#: Activations the run time implements: ReLU (or identity) hidden layers, a sigmoid output keeping weights in (0, 1).
HIDDEN_ACTIVATIONS = frozenset({"relu", "linear"})
OUTPUT_ACTIVATIONS = frozenset({"sigmoid"})
#: The trust-region gates the run time implements (the manifest's ``projection.gate``).
GATES = ("soft", "ramp")

#: Per region: [(W (in, out), b (out,)), ...] in forward order.
Weights = dict[str, list[tuple[np.ndarray, np.ndarray]]]


@dataclass(frozen=True)
class RegionSpec:
    """One projected region: its channels (ARKit names), hidden widths and activations.

    The layers are ``len(channels) -> hidden[0] -> ... -> hidden[-1] -> len(channels)``; the latent code is the
    output of layer ``encoder_layers - 1`` (default: the middle hidden layer, e.g. 4 for widths 7-4-7).
    """

    name: str
    channels: tuple[str, ...]
    hidden: tuple[int, ...]
    encoder_layers: int | None = None
    hidden_activation: str = "relu"
    output_activation: str = "sigmoid"

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if self.encoder_layers is None:
            object.__setattr__(self, "encoder_layers", len(self.hidden) // 2 + 1)

    def layers(self) -> list[dict[str, Any]]:
        """The manifest's ``layers`` list: ``[{"in": .., "out": .., "activation": ..}, ...]``."""
        dims = [len(self.channels), *self.hidden, len(self.channels)]
        acts = [self.hidden_activation] * len(self.hidden) + [self.output_activation]
        return [{"in": a, "out": b, "activation": f} for a, b, f in zip(dims[:-1], dims[1:], acts, strict=True)]

    def to_manifest(self) -> dict[str, Any]:
        return {"name": self.name, "channels": list(self.channels), "hidden": list(self.hidden),
                "encoder_layers": self.encoder_layers, "layers": self.layers()}


def save_bundle(path: str | Path, regions: Sequence[RegionSpec], weights: Mapping[str, Sequence[tuple[Any, Any]]],
                passthrough: Iterable[str], corpus: list[dict[str, Any]], training: dict[str, Any],
                metrics: dict[str, Any], projection: dict[str, Any] | None = None) -> Path:
    """Write a bundle directory (created if needed) and return its path; the result passes :func:`load_bundle`.

    ``projection``: the run-time operator's trust region (see manifold.TrustRegion); None for the autoencoders alone.

    ``weights[region]`` lists (W (in, out), b (out,)) per layer, numpy arrays or anything ``np.asarray`` takes.
    """
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    for spec in regions:
        if spec.name not in weights:
            raise BundleError(f"{path}: no weights for region {spec.name!r}")
        for i, (w, b) in enumerate(weights[spec.name]):
            arrays[f"{spec.name}.{i}.weight"] = np.ascontiguousarray(w, dtype=np.float32)
            arrays[f"{spec.name}.{i}.bias"] = np.ascontiguousarray(b, dtype=np.float32)
    manifest: dict[str, Any] = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "schema": SCHEMA, "channels": list(ARKIT_NAMES),
        "regions": [spec.to_manifest() for spec in regions], "passthrough": list(passthrough),
        "weights_file": WEIGHTS_FILE, "weights_sha256": "",
        "corpus": corpus, "training": training, "metrics": metrics,
        **({"projection": projection} if projection is not None else {}),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"), "onmodel_version": __version__,
    }
    # Validate before writing anything, with the same checks a loader runs.
    _check_manifest(manifest, path / MANIFEST_FILE)
    _check_weights(manifest, arrays, path / WEIGHTS_FILE)
    path.mkdir(parents=True, exist_ok=True)
    _atomic_write(path / WEIGHTS_FILE, lambda fh: np.savez(fh, allow_pickle=False, **arrays))
    manifest["weights_sha256"] = _sha256(path / WEIGHTS_FILE)
    text = json.dumps(manifest, indent=2, default=_json_default) + "\n"
    _atomic_write(path / MANIFEST_FILE, lambda fh: fh.write(text.encode()))
    return path


def load_bundle(path: str | Path) -> tuple[dict[str, Any], Weights]:
    """Read and check a bundle: (manifest, {region: [(W (in, out) float32, b (out,) float32), ...]}).

    Both files must be regular files within :data:`MAX_MANIFEST_BYTES` / :data:`MAX_WEIGHTS_BYTES` (a FIFO or a
    link to ``/dev/zero`` is refused before it is read), and every archive member is checked against the manifest
    by name, size and array header before its data is read.
    """
    path = Path(path)
    manifest_path = path / MANIFEST_FILE
    if not path.is_dir():
        raise BundleError(f"{path}: no such model directory")
    if not manifest_path.exists():
        raise BundleError(f"{manifest_path}: missing (not a model bundle)")
    raw = read_regular(manifest_path, lambda problem: BundleError(f"{manifest_path}: {problem}"),
                       MAX_MANIFEST_BYTES)
    try:
        manifest = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise BundleError(f"{manifest_path}: not valid JSON: {err}") from err
    except RecursionError:
        raise BundleError(f"{manifest_path}: nested too deeply to be a manifest") from None
    _check_manifest(manifest, manifest_path)
    weights_path = path / manifest["weights_file"]
    if not weights_path.exists():
        raise BundleError(f"{weights_path}: missing (named by {MANIFEST_FILE})")
    fd = open_regular(weights_path, lambda problem: BundleError(f"{weights_path}: {problem}"), MAX_WEIGHTS_BYTES)
    with os.fdopen(fd, "rb") as fh:
        digest = _sha256_of(fh)
        if digest != manifest["weights_sha256"]:
            raise BundleError(f"{weights_path}: sha256 {digest[:12]}... does not match the manifest's "
                              f"{str(manifest['weights_sha256'])[:12]}... (corrupt or replaced)")
        fh.seek(0)
        # float64 at most: a member is refused unread when its size could not be the manifest's shape
        limits = {key: 8 * math.prod(shape) for key, shape in _expected_shapes(manifest).items()}
        arrays = read_npz(fh, limits, lambda problem: BundleError(f"{weights_path}: {problem}"),
                          owner="the manifest")
    return manifest, _check_weights(manifest, arrays, weights_path)


def region_specs(manifest: Mapping[str, Any]) -> list[RegionSpec]:
    """The regions of a checked manifest as :class:`RegionSpec`, in manifest order."""
    specs = []
    for r in manifest["regions"]:
        layers = r["layers"]
        specs.append(RegionSpec(name=r["name"], channels=tuple(r["channels"]), hidden=tuple(r["hidden"]),
                                encoder_layers=r["encoder_layers"], hidden_activation=layers[0]["activation"],
                                output_activation=layers[-1]["activation"]))
    return specs


def _check_manifest(m: Any, where: Path) -> None:
    def fail(problem: str) -> BundleError:
        return BundleError(f"{where}: {problem}")

    if not isinstance(m, dict):
        raise fail("manifest is not a JSON object")
    for key in ("format", "format_version", "schema", "channels", "regions", "passthrough", "weights_file",
                "weights_sha256"):
        if key not in m:
            raise fail(f"manifest lacks {key!r}")
    if m["format"] != FORMAT:
        raise fail(f"format is {m['format']!r}, expected {FORMAT!r}")
    if m["format_version"] != FORMAT_VERSION:
        raise fail(f"format_version {m['format_version']!r} is not supported (this onmodel reads {FORMAT_VERSION})")
    if m["schema"] != SCHEMA:
        raise fail(f"schema {m['schema']!r} is not {SCHEMA!r}")
    if m["channels"] != list(ARKIT_NAMES):
        raise fail("channels are not the 52 ARKit names in Apple's order")
    wf = m["weights_file"]
    if not isinstance(wf, str) or not wf or Path(wf).name != wf or wf.startswith("."):
        raise fail(f"weights_file {wf!r} must be a plain file name inside the bundle")
    if not isinstance(m["regions"], list) or not m["regions"]:
        raise fail("regions must be a non-empty list")
    owner: dict[str, str] = {}

    def claim(names: Any, who: str) -> list[str]:
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise fail(f"{who}: channels must be a list of names")
        for n in names:
            if n not in INDEX:
                raise fail(f"{who}: unknown channel {n!r}")
            if n in owner:
                raise fail(f"channel {n!r} is in both {owner[n]} and {who}")
            owner[n] = who
        return names

    for r in m["regions"]:
        if not isinstance(r, dict) or not isinstance(r.get("name"), str):
            raise fail("each region needs a name")
        who = f"region {r['name']!r}"
        channels = claim(r.get("channels"), who)
        if not channels:
            raise fail(f"{who}: no channels")
        layers, hidden, enc = r.get("layers"), r.get("hidden"), r.get("encoder_layers")
        if not isinstance(layers, list) or len(layers) < 2 or not all(isinstance(a, dict) for a in layers):
            raise fail(f"{who}: layers must list at least 2 layers")
        dims = [len(channels), *(_int(a.get("out"), fail, who) for a in layers)]
        ins = [_int(a.get("in"), fail, who) for a in layers]
        if ins != dims[:-1] or dims[-1] != len(channels):
            raise fail(f"{who}: layer sizes {ins[0]}->{'->'.join(map(str, dims[1:]))} do not chain from "
                       f"{len(channels)} channels back to {len(channels)}")
        if hidden != dims[1:-1]:
            raise fail(f"{who}: hidden {hidden!r} does not match the layers' widths {dims[1:-1]}")
        if not isinstance(enc, int) or not 1 <= enc < len(layers):
            raise fail(f"{who}: encoder_layers {enc!r} must be in 1..{len(layers) - 1}")
        for i, a in enumerate(layers):
            allowed = OUTPUT_ACTIVATIONS if i == len(layers) - 1 else HIDDEN_ACTIVATIONS
            if a.get("activation") not in allowed:
                raise fail(f"{who}: layer {i} activation {a.get('activation')!r} is not one of {sorted(allowed)}")
        if len({a["activation"] for a in layers[:-1]}) != 1:
            raise fail(f"{who}: hidden layers must share one activation")
    claim(m["passthrough"], "passthrough")
    unassigned = [n for n in ARKIT_NAMES if n not in owner]
    if unassigned:
        raise fail(f"channels neither projected nor passed through: {', '.join(unassigned)}")
    if len({r["name"] for r in m["regions"]}) != len(m["regions"]):
        raise fail("region names repeat")
    if "projection" in m:
        _check_projection(m["projection"], [r["name"] for r in m["regions"]], fail)


def _check_projection(p: Any, regions: list[str], fail: Any) -> None:
    """The ``projection`` section: operator "trust_region", a gate, per-region positive distances, passes >= 1."""
    if not isinstance(p, dict) or p.get("operator") != "trust_region":
        raise fail("projection must be an object with operator 'trust_region'")
    if p.get("gate") not in GATES:
        raise fail(f"projection.gate {p.get('gate')!r} is not one of {list(GATES)}")
    for key in ("natural_band", "far"):
        value = p.get(key)
        if not isinstance(value, dict) or sorted(value) != sorted(regions):
            raise fail(f"projection.{key} must give a distance for each region ({', '.join(regions)})")
        for r, d in value.items():
            if isinstance(d, bool) or not isinstance(d, int | float) or not 0.0 < d < float("inf"):
                raise fail(f"projection.{key}.{r} {d!r} is not a positive distance")
    passes = p.get("far_passes")
    if isinstance(passes, bool) or not isinstance(passes, int) or not 1 <= passes <= 8:
        raise fail(f"projection.far_passes {passes!r} must be an integer in 1..8")
    full = p.get("full", 2.0)
    if isinstance(full, bool) or not isinstance(full, int | float) or not 1.0 < full <= 2.0:
        raise fail(f"projection.full {full!r} must be a number in (1, 2]")
    complete = p.get("complete_passes", 3)
    if isinstance(complete, bool) or not isinstance(complete, int) or not 1 <= complete <= 8:
        raise fail(f"projection.complete_passes {complete!r} must be an integer in 1..8")
    if "partial" in p:
        _check_partial(p["partial"], fail)


def _check_partial(q: Any, fail: Any) -> None:
    """``projection.partial``: two increasing pairs, ``sparse`` (channel counts) and ``active`` (weights in [0, 1])."""
    if not isinstance(q, dict):
        raise fail("projection.partial must be an object with 'sparse' and 'active'")
    for key, top in (("sparse", float("inf")), ("active", 1.0)):
        pair = q.get(key)
        if (not isinstance(pair, list) or len(pair) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in pair)
                or not 0.0 <= pair[0] < pair[1] <= top):
            raise fail(f"projection.partial.{key} {pair!r} must be two increasing numbers in [0, {top:g}]")


def _int(value: Any, fail: Any, who: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise fail(f"{who}: layer size {value!r} is not a positive integer")
    return value


def _expected_shapes(manifest: Mapping[str, Any]) -> dict[str, tuple[int, ...]]:
    """Archive key -> array shape, for every array a checked manifest describes (weights then biases per layer)."""
    shapes: dict[str, tuple[int, ...]] = {}
    for r in manifest["regions"]:
        for i, a in enumerate(r["layers"]):
            shapes[f"{r['name']}.{i}.weight"] = (a["in"], a["out"])
            shapes[f"{r['name']}.{i}.bias"] = (a["out"],)
    return shapes


def _check_weights(manifest: Mapping[str, Any], arrays: Mapping[str, np.ndarray], where: Path) -> Weights:
    out: Weights = {}
    expected = _expected_shapes(manifest)
    for key, shape in expected.items():
        if key not in arrays:
            raise BundleError(f"{where}: missing array {key!r}")
        arr = arrays[key]
        if arr.shape != shape:
            raise BundleError(f"{where}: {key} has shape {arr.shape}, the manifest says {shape}")
        if not np.issubdtype(arr.dtype, np.floating):
            raise BundleError(f"{where}: {key} has dtype {arr.dtype}, expected float32")
        if not np.all(np.isfinite(arr)):
            raise BundleError(f"{where}: {key} has non-finite values")
    unexpected = sorted(set(arrays) - set(expected))
    if unexpected:
        raise BundleError(f"{where}: arrays the manifest does not describe: {', '.join(unexpected[:5])}")
    for r in manifest["regions"]:
        out[r["name"]] = [(_float32(arrays[f"{r['name']}.{i}.weight"]), _float32(arrays[f"{r['name']}.{i}.bias"]))
                          for i in range(len(r["layers"]))]
    return out


def _float32(arr: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(arr, dtype=np.float32)


def _sha256(path: Path) -> str:
    with path.open("rb") as fh:
        return _sha256_of(fh)


def _sha256_of(fh: Any) -> str:
    h = hashlib.sha256()
    for chunk in iter(lambda: fh.read(1 << 20), b""):
        h.update(chunk)
    return h.hexdigest()


def _atomic_write(path: Path, write: Any) -> None:
    """Write via a temporary file in the same directory, so a reader never sees half a file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a model is meant to be shared and committed
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def _json_default(obj: Any) -> Any:
    """numpy scalars and arrays in training records become plain JSON numbers and lists."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
