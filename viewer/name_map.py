"""The map from the 52 canonical ARKit channels to a rig's shapes: a naming rule plus an override table.

Rule, per ARKit name: ``...Left`` → ``..._L``, ``...Right`` → ``..._R`` when that shape exists, otherwise the name
itself (ICT's ``jawLeft`` is a shape of its own); when that is absent too but both ``name_L`` and ``name_R`` exist, the
channel drives both halves (ARKit's ``browInnerUp`` and ``cheekPuff`` are one channel each, ICT splits them).
Channels with no shape (ICT has no ``tongueOut``) are reported as unmapped. An override table (TOML) replaces the rule
for the channels it names::

    [map]
    browInnerUp = ["browInnerUp_L", "browInnerUp_R"]
    tongueOut = []            # explicitly unmapped

The map is stored as pairs (channel index, shape index): rig weight of shape s = Σ over pairs (c, s) of w[c].
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from onmodel.errors import InputFormatError
from onmodel.schema import ARKIT_NAMES, INDEX

Overrides = Mapping[str, Sequence[str]]


def rule_targets(arkit_name: str, shape_names: Sequence[str]) -> list[str]:
    """The rig shapes an ARKit channel drives under the naming rule (empty when none exists)."""
    present = set(shape_names)
    for suffix, tag in (("Left", "_L"), ("Right", "_R")):
        sided = arkit_name[: -len(suffix)] + tag
        if arkit_name.endswith(suffix) and sided in present:
            return [sided]
    if arkit_name in present:  # also ARKit's jawLeft/mouthRight..., which are not halves of one shape
        return [arkit_name]
    halves = [arkit_name + "_L", arkit_name + "_R"]
    return halves if all(h in present for h in halves) else []


def build_name_map(shape_names: Sequence[str], overrides: Overrides | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(channel indices, shape indices), int32 each (n_pairs,), for ``shape_names`` under the rule and overrides."""
    index = {name: i for i, name in enumerate(shape_names)}
    overrides = overrides or {}
    unknown = [name for target in overrides.values() for name in target if name not in index]
    if unknown:
        raise InputFormatError(f"override table names shapes the rig lacks: {', '.join(sorted(set(unknown)))}",
                               field="map")
    channels, shapes = [], []
    for c, arkit in enumerate(ARKIT_NAMES):
        targets = overrides[arkit] if arkit in overrides else rule_targets(arkit, shape_names)
        for name in targets:
            channels.append(c)
            shapes.append(index[name])
    return np.array(channels, np.int32), np.array(shapes, np.int32)


def read_override_table(path: str | Path) -> dict[str, list[str]]:
    """Read a TOML override table (see the module docstring); errors name the file and the entry."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputFormatError("no such name-map table", path=path) from None
    except tomllib.TOMLDecodeError as err:
        raise InputFormatError(f"not valid TOML: {err}", path=path) from err
    table = data.get("map")
    if not isinstance(table, dict):
        raise InputFormatError("expected a [map] table of ARKit name = [rig shapes]", path=path, field="map")
    out: dict[str, list[str]] = {}
    for key, value in table.items():
        if key not in INDEX:
            raise InputFormatError(f"{key!r} is not an ARKit blendshape name", path=path, field=f"map.{key}")
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise InputFormatError("expected a shape name or a list of shape names", path=path, field=f"map.{key}")
        out[key] = value
    return out


def mapping_matrix(channels: np.ndarray, shapes: np.ndarray, n_shapes: int) -> np.ndarray:
    """The (n_shapes, 52) float32 matrix M with rig weights = M @ arkit weights."""
    m = np.zeros((n_shapes, len(ARKIT_NAMES)), np.float32)
    np.add.at(m, (shapes, channels), 1.0)
    return m


def unmapped_channels(channels: np.ndarray) -> list[str]:
    """ARKit channels that drive no shape."""
    driven = set(int(c) for c in channels)
    return [name for c, name in enumerate(ARKIT_NAMES) if c not in driven]
