"""Per-shape response: how each output target scales and shapes the corrected face for its avatar.

Every face-tracking tool lets the user tune each blendshape for a rig (Unreal's MetaHuman and a VSeeFace avatar
want different curves), so a named response, referred to by any number of ``[[osc]]`` / ``[[livelink]]`` targets,
maps each channel ``x`` (the manifold's corrected value, in [0, 1]) through, in this order:

1. ``mirror`` (the whole face): every ``…Left`` channel takes its ``…Right`` twin's value and back (a mirrored
   avatar, or a selfie-view set-up), and the head and eye pose are mirrored with it (yaw and roll change sign, the
   eyes trade places: :meth:`onmodel.pose.Pose.mirrored`);
2. ``dead_zone`` d: values up to d become 0, the rest is stretched back over [0, 1]: ``(x - d) / (1 - d)``;
3. the curve: ``gamma`` g (``x ** g``: below 1 lifts small values, above 1 holds them down) or ``curve``, a
   piecewise-linear map given as points ``[[x0, y0], [x1, y1], …]`` with x rising from 0 to 1 (one or the other);
4. ``gain`` and ``offset``: ``gain * x + offset``, then clipped to [0, 1].

The top-level keys of a response apply to every channel; a channel's own table under ``shapes`` replaces the keys
it names for that channel::

    [responses.unreal]
    gain = 1.0
    shapes = { jawOpen = { gain = 1.2, gamma = 0.8 }, eyeBlinkLeft = { dead_zone = 0.1 } }

    [responses.vseeface]
    mirror = true
    dead_zone = 0.02
    [responses.vseeface.shapes]
    mouthSmileLeft = { curve = [[0, 0], [0.3, 0.5], [1, 1]] }

It is applied after the manifold, per target, just before the target's encoding: the ZeroMQ stream and recordings
keep the corrected face as the manifold made it. A response that changes nothing costs nothing (the values go out
as they are).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from onmodel.errors import ConfigError
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES, INDEX, N_CHANNELS

#: The settings a response, or one shape of it, may name, with their neutral values.
NEUTRAL: dict[str, Any] = {"gain": 1.0, "offset": 0.0, "gamma": 1.0, "dead_zone": 0.0, "curve": None}
#: Largest number of points a curve may have (a few are what a person draws; this bounds a control request).
MAX_CURVE_POINTS = 32


def mirror_order() -> np.ndarray:
    """(52,) channel indices: each ``…Left`` channel's ``…Right`` twin and back, the others themselves."""
    order = np.arange(N_CHANNELS)
    for i, name in enumerate(ARKIT_NAMES):
        for side, other in (("Left", "Right"), ("Right", "Left")):
            if name.endswith(side) and name[: -len(side)] + other in INDEX:
                order[i] = INDEX[name[: -len(side)] + other]
    return order


_MIRROR = mirror_order()


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _check_settings(where: str, table: Mapping[str, Any]) -> dict[str, Any]:
    """The shaping settings of ``table`` (a response's top level or one shape), checked; ConfigError naming the key."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        at = f"{where}.{key}"
        if key not in NEUTRAL:
            raise ConfigError(f"unknown setting {at!r} (known: {', '.join(NEUTRAL)})")
        if key == "curve":
            out[key] = _check_curve(at, value)
            continue
        if not _number(value):
            raise ConfigError(f"{at} must be a finite number, got {value!r}")
        if key == "gamma" and not 0.05 <= value <= 20:
            raise ConfigError(f"{at} must be in [0.05, 20], got {value!r}")
        if key == "dead_zone" and not 0 <= value < 1:
            raise ConfigError(f"{at} must be in [0, 1), got {value!r}")
        if key in ("gain", "offset") and not -100 <= value <= 100:
            raise ConfigError(f"{at} must be in [-100, 100], got {value!r}")
        out[key] = float(value)
    if out.get("curve") is not None and out.get("gamma", 1.0) != 1.0:
        raise ConfigError(f"{where}: gamma and curve both shape the response; give one")
    return out


def _check_curve(where: str, value: object) -> list[list[float]] | None:
    if value is None:
        return None
    if not isinstance(value, list) or not 2 <= len(value) <= MAX_CURVE_POINTS or not all(
            isinstance(p, list | tuple) and len(p) == 2 and all(_number(v) for v in p) for p in value):
        raise ConfigError(f"{where} must be 2..{MAX_CURVE_POINTS} points [x, y] of finite numbers, got {value!r}")
    xs = [float(p[0]) for p in value]
    if xs[0] != 0 or xs[-1] != 1 or any(b <= a for a, b in zip(xs, xs[1:], strict=False)):
        raise ConfigError(f"{where}: the points' x must rise strictly from 0 to 1, got {xs}")
    return [[float(x), float(y)] for x, y in value]


@dataclass(frozen=True)
class ResponseSpec:
    """One named response as configured: whole-face settings, and the settings each shape replaces."""

    mirror: bool = False
    settings: Mapping[str, Any] | None = None
    shapes: Mapping[str, Mapping[str, Any]] | None = None

    @classmethod
    def parse(cls, table: Any, where: str) -> ResponseSpec:
        """A ``[responses.NAME]`` table (or a control request's ``response``); ConfigError naming the key."""
        if not isinstance(table, Mapping):
            raise ConfigError(f"{where} must be a table")
        rest = dict(table)
        mirror = rest.pop("mirror", False)
        if not isinstance(mirror, bool):
            raise ConfigError(f"{where}.mirror must be true or false, got {mirror!r}")
        shapes = rest.pop("shapes", {})
        if not isinstance(shapes, Mapping):
            raise ConfigError(f"{where}.shapes must be a table of ARKit name = {{ gain = …, … }}")
        checked: dict[str, dict[str, Any]] = {}
        for name, shape in shapes.items():
            if name not in INDEX:
                raise ConfigError(f"{where}.shapes: {name!r} is not an ARKit blendshape name (e.g. 'jawOpen')")
            if not isinstance(shape, Mapping):
                raise ConfigError(f"{where}.shapes.{name} must be a table such as {{ gain = 1.2 }}")
            checked[name] = _check_settings(f"{where}.shapes.{name}", shape)
        settings = _check_settings(where, rest)
        return cls(mirror=mirror, settings=settings, shapes=checked)

    def updated(self, changes: Any, where: str) -> ResponseSpec:
        """This response with ``changes`` (a table of the same shape) on top: top-level keys replace ours, a
        shape's keys replace that shape's own."""
        if not isinstance(changes, Mapping):
            raise ConfigError(f"{where} must be a table")
        current = self.as_table()
        shapes = {name: dict(s) for name, s in current.pop("shapes").items()}
        changes = dict(changes)
        new_shapes = changes.pop("shapes", {})
        if not isinstance(new_shapes, Mapping):
            raise ConfigError(f"{where}.shapes must be a table of ARKit name = {{ gain = …, … }}")
        for name, shape in new_shapes.items():
            if not isinstance(shape, Mapping):
                raise ConfigError(f"{where}.shapes.{name} must be a table such as {{ gain = 1.2 }}")
            shapes[name] = {**shapes.get(name, {}), **shape}
        return ResponseSpec.parse({**current, **changes, "shapes": shapes}, where)

    def as_table(self) -> dict[str, Any]:
        """The response as a table of the config's shape (what ``ctl get`` shows)."""
        return {"mirror": self.mirror, **(self.settings or {}),
                "shapes": {name: dict(s) for name, s in (self.shapes or {}).items()}}


def _channel(settings: Mapping[str, Any], shape: Mapping[str, Any]) -> dict[str, Any]:
    """One channel's settings: the shape's keys over the response's; a shape's gamma or curve replaces the
    response's other one (they are two ways of giving the curve)."""
    merged = {**NEUTRAL, **settings, **shape}
    if "curve" in shape and "gamma" not in shape:
        merged["gamma"] = 1.0
    if "gamma" in shape and "curve" not in shape:
        merged["curve"] = None
    return merged


class ShapeResponse:
    """A :class:`ResponseSpec` compiled to per-channel arrays. ``apply(values (52,)) -> (52,) float32``."""

    def __init__(self, spec: ResponseSpec) -> None:
        self.spec = spec
        per_channel = [_channel(spec.settings or {}, (spec.shapes or {}).get(name, {})) for name in ARKIT_NAMES]
        self._order = _MIRROR if spec.mirror else None

        def column(key: str) -> np.ndarray:
            return np.array([c[key] for c in per_channel], np.float32)

        dead = column("dead_zone")
        gamma = column("gamma")
        self._gain, self._offset = column("gain"), column("offset")
        self._dead = dead if dead.any() else None
        self._stretch = (1.0 / (1.0 - dead)).astype(np.float32)
        # the curves on the channels that have one only: numpy's cost is per call, so each op is worth skipping
        shaped = np.flatnonzero(gamma != 1.0)
        self._gamma = (shaped, gamma[shaped]) if len(shaped) else None
        by_curve: dict[tuple[tuple[float, float], ...], list[int]] = {}  # channels sharing a curve: one interp
        for i, c in enumerate(per_channel):
            if c["curve"] is not None:
                by_curve.setdefault(tuple((x, y) for x, y in c["curve"]), []).append(i)
        self._curves = [(np.array(channels, np.intp), *np.array(points).T) for points, channels in by_curve.items()]
        self._affine = bool((self._gain != 1.0).any() or self._offset.any())
        self.identity = not (spec.mirror or self._dead is not None or self._gamma is not None or self._curves
                             or self._affine)

    def apply(self, values: np.ndarray) -> np.ndarray:
        """The shaped face: a new (52,) float32 array (``values`` itself when the response is the identity)."""
        if self.identity:
            return values
        y = values[self._order] if self._order is not None else values.astype(np.float32, copy=True)
        if self._dead is not None:
            y -= self._dead
            np.maximum(y, 0.0, out=y)
            y *= self._stretch
        if self._gamma is not None:
            channels, gamma = self._gamma
            y[channels] = np.power(np.minimum(y[channels], 1.0), gamma)
        for channels, xs, ys in self._curves:
            y[channels] = np.interp(y[channels], xs, ys)
        if self._affine:
            y *= self._gain
            y += self._offset
        np.maximum(y, 0.0, out=y)  # two ufuncs cost less than np.clip's dispatch on 52 values
        return np.minimum(y, 1.0, out=y)


def parse_responses(data: Any, where: str = "responses") -> dict[str, ResponseSpec]:
    """The ``[responses]`` section: name -> :class:`ResponseSpec`; ConfigError naming the response and key."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where} must be a table of [responses.NAME] tables")
    out = {}
    for name, table in data.items():
        if not isinstance(name, str) or not name or any(c.isspace() for c in name):
            raise ConfigError(f"{where}: a response's name must be a word, got {name!r}")
        out[name] = ResponseSpec.parse(table, f"{where}.{name}")
    return out


class Responses:
    """The daemon's named responses, shared by its OSC and Live Link senders and changed live by ``set_response``."""

    def __init__(self, specs: Mapping[str, ResponseSpec]) -> None:
        self._compiled = {name: ShapeResponse(spec) for name, spec in specs.items()}

    def __contains__(self, name: str) -> bool:
        return name in self._compiled

    def shaped(self, name: str | None, values: np.ndarray) -> np.ndarray:
        """``values`` through the response ``name`` (None: unchanged)."""
        return values if name is None else self._compiled[name].apply(values)

    def shaped_pose(self, name: str | None, pose: Pose | None) -> Pose | None:
        """``pose`` as the response ``name`` sends it: mirrored with the face when it mirrors the face."""
        if pose is None or name is None or not self._compiled[name].spec.mirror:
            return pose
        return pose.mirrored()

    def set(self, name: str, table: Any, replace: bool = False) -> dict[str, Any]:
        """Change (or, with ``replace`` or for a new name, set whole) the response ``name`` from a table of the
        config's shape; ConfigError leaves the old one in place. Returns the new response as a table."""
        where = f"responses.{name}"
        if not isinstance(name, str) or not name or any(c.isspace() for c in name):
            raise ConfigError(f"a response's name must be a word, got {name!r}")
        old = self._compiled.get(name)
        spec = (ResponseSpec.parse(table, where) if replace or old is None
                else old.spec.updated(table, where))
        self._compiled[name] = ShapeResponse(spec)
        return spec.as_table()

    def report(self) -> dict[str, dict[str, Any]]:
        """Every response as a table (``ctl get``)."""
        return {name: r.spec.as_table() for name, r in self._compiled.items()}
