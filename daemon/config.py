"""The daemon's configuration: typed dataclasses, read from TOML, flags over file over defaults.

A config file mirrors the dataclasses section by section (see ``docs/protocol.md`` and ``systemd/README.md``)::

    model = "/path/to/bundle"          # omitted: the bundled default model
    prewarm = true                     # rehearse the frame path just before a steady input's next frame

    [endpoints]
    input = ["ipc:///run/user/1000/onmodel/input", "tcp://127.0.0.1:5560"]
    tcp = false                        # true: the defaults add loopback TCP ports 5560-5562
    allow_remote = false

    [merge]
    stale_timeout_s = 0.5
    stale_policy = "ease"              # or "hold"
    ease_in_s = 0.0                    # a source back after being eased out ramps in over this long
    priorities = { webcam = 0, gamepad = 10 }

    [filter]
    mode = "project"                   # off | project | blend | pinned
    alpha = 1.0
    pins = { jawOpen = 0.2 }

    [smoothing]
    enabled = false
    stage = "after"                    # before | after projection
    min_cutoff = 1.0
    beta = 0.05
    d_cutoff = 1.0

    [[presets]]                        # preset:next/prev/NAME switch between these; any [[presets]] replace
    name = "natural"                   # the built-in list (natural, raw, half, smooth)
    mode = "project"                   # mode, alpha, pins as in [filter]

    [[presets]]
    name = "smooth"
    mode = "project"
    smoothing = { enabled = true, beta = 0.1 }   # enabled defaults to false; unnamed parameters keep their values

    [[osc]]
    host = "127.0.0.1"
    port = 39539
    names = "arkit"                    # VMC blendshape names: arkit | perfectsync | a mapping file
    face = false                       # true: also the compact /onmodel/face message (VMC receivers ignore it)
    bone_positions = { Head = [0.0, 0.09, 0.01] }   # the avatar's own (metres), in place of typical ones

    [[livelink]]                       # Unreal Live Link, as the Live Link Face app sends it
    host = "127.0.0.1"
    port = 11111
    subject = "onmodel"
    response = "unreal"                # a [responses.NAME] table shapes what this target sends

    [responses.unreal]                 # per-shape response (onmodel.daemon.response): gain, offset, gamma or
    gain = 1.0                         # curve, dead_zone for every shape, mirror for the face, and per shape:
    shapes = { jawOpen = { gain = 1.2, gamma = 0.8 }, eyeBlinkLeft = { dead_zone = 0.1 } }

    [record]
    corrected = "take.csv"
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, Literal, get_args

from onmodel.daemon.response import ResponseSpec, parse_responses
from onmodel.daemon.vmc import POSE_BONES, blendshape_names
from onmodel.errors import ConfigError, SecurityError
from onmodel.files import read_toml
from onmodel.net import is_loopback_host

# TCP ports (loopback), bound beside the ipc paths only with ``--tcp`` / ``endpoints.tcp``; clients connect to
# the ipc paths by default (:func:`onmodel.paths.local_endpoint`) and to these when given ``tcp://127.0.0.1:PORT``.
from onmodel.paths import DEFAULT_CONTROL_PORT as DEFAULT_CONTROL_PORT
from onmodel.paths import DEFAULT_INPUT_PORT as DEFAULT_INPUT_PORT
from onmodel.paths import DEFAULT_OUTPUT_PORT as DEFAULT_OUTPUT_PORT
from onmodel.schema import INDEX

FilterMode = Literal["off", "project", "blend", "pinned"]
StalePolicy = Literal["hold", "ease"]
SmoothingStage = Literal["before", "after"]

#: ZeroMQ takes high-water marks as a C int.
MAX_HWM = 2**31 - 1


@dataclass
class EndpointsConfig:
    """ZeroMQ endpoints the daemon binds. Empty lists mean the defaults of :mod:`onmodel.daemon.endpoints`."""

    input: list[str] = field(default_factory=list)
    output: list[str] = field(default_factory=list)
    control: list[str] = field(default_factory=list)
    #: Default endpoints are ipc paths in the private runtime directory only; this adds the loopback TCP ports,
    #: which every local user can reach.
    tcp: bool = False
    #: Binding a non-loopback address needs this flag *and* CURVE keys; plaintext remote binds are refused.
    #: Sending OSC to a non-loopback target needs this flag too (OSC has no encryption).
    allow_remote: bool = False
    #: The server's CURVE key: a key name (``onmodel keys new NAME``) or a ZeroMQ certificate file holding the secret
    #: key (``zmq.auth.create_certificates``).
    curve_secret_key: str | None = None
    #: A directory of client public-key certificates allowed to connect (default: the trusted keys,
    #: ``onmodel keys trust``).
    curve_clients_dir: str | None = None
    #: ZeroMQ high-water marks: messages queued per peer before ZeroMQ drops (PUB) or stops reading (SUB).
    input_hwm: int = 1000
    output_hwm: int = 1000
    #: Memory (MiB over the daemon's size once started) ZeroMQ may hold for peers' unfinished multipart messages
    #: before the streaming peer's connection is dropped (``peers_dropped`` in stats; every socket is closed and bound
    #: again, ``socket_resets``, only when no peer can be named): no socket option bounds it.
    max_buffered_mib: int = 64


@dataclass
class MergeConfig:
    """How frames from several sources become one face."""

    #: A source silent this long is stale.
    stale_timeout_s: float = 0.5
    #: ``hold`` keeps a stale source's last values; ``ease`` ramps them to neutral (0) over ``ease_s``.
    stale_policy: StalePolicy = "ease"
    ease_s: float = 0.5
    #: A source that comes back after it was eased out and forgotten (a cut cable, a restarted driver) ramps in from
    #: neutral over this long instead of appearing at once (0: at once). Sources never seen before appear at once.
    ease_in_s: float = 0.0
    #: Higher wins a channel two live sources both drive; sources not listed have priority 0. By default the studio's
    #: sliders (source ``studio``) win the channels a person holds there over any device.
    priorities: dict[str, int] = field(default_factory=lambda: {"studio": 10})
    #: At most this many sources are tracked; frames from further new sources are dropped (``source_cap``).
    max_sources: int = 32


@dataclass
class FilterConfig:
    """Projection onto the manifold."""

    mode: FilterMode = "project"
    alpha: float = 1.0
    #: ``{arkit_name: value}``: used in ``pinned`` mode.
    pins: dict[str, float] = field(default_factory=dict)


@dataclass
class SmoothingConfig:
    """One Euro filter per channel (Casiez, Roussel, Vogel, CHI 2012)."""

    enabled: bool = False
    stage: SmoothingStage = "after"
    min_cutoff: float = 1.0
    beta: float = 0.05
    d_cutoff: float = 1.0


@dataclass
class PresetConfig:
    """Filter settings under a name, applied whole by the control channel's ``preset:NAME`` (and next/prev).

    ``smoothing`` holds the One Euro settings the preset changes (keys of :class:`SmoothingConfig`); ``enabled``
    defaults to false, so every preset says whether smoothing is on; parameters it does not name keep their values.
    """

    name: str = ""
    mode: FilterMode = "project"
    alpha: float = 1.0
    pins: dict[str, float] = field(default_factory=dict)
    smoothing: dict[str, Any] = field(default_factory=dict)

    def smoothing_changes(self) -> dict[str, Any]:
        """The smoothing settings applying this preset sets: ``enabled`` always, then what the preset names."""
        return {"enabled": False, **self.smoothing}


def default_presets() -> list[PresetConfig]:
    """The built-in presets: the natural face, raw input, half way, and the natural face smoothed."""
    return [PresetConfig("natural", "project"), PresetConfig("raw", "off"), PresetConfig("half", "blend", 0.5),
            PresetConfig("smooth", "project", smoothing={"enabled": True})]


#: Names ``preset:NAME`` cannot use: they step through the list.
RESERVED_PRESET_NAMES = ("next", "prev")


@dataclass
class OscTarget:
    """One UDP destination. ``vmc``: the VMC bundles; ``face``: the compact ``/onmodel/face`` message (off by
    default: VMC receivers do not expect it). ``bone_positions``: ``{bone: [x, y, z]}`` in place of
    :data:`onmodel.daemon.vmc.DEFAULT_BONE_POSITIONS` for the bones it names (the avatar's own, in metres).

    ``names``: how the VMC bundle names the blendshapes: ``arkit`` (camelCase, ``eyeBlinkLeft``), ``perfectsync``
    (PascalCase, ``EyeBlinkLeft``, as VMagicMirror and VRM perfect-sync avatars name them) or the path of a mapping
    file (:mod:`onmodel.daemon.vmc`).
    """

    host: str = "127.0.0.1"
    port: int = 39539
    vmc: bool = True
    face: bool = False
    names: str = "arkit"
    bone_positions: dict[str, list[float]] = field(default_factory=dict)
    #: The name of a ``[responses.NAME]`` table shaping what this target sends (None: the corrected face as it is).
    response: str | None = None


#: Unreal's Live Link Face listening port (the app's default).
DEFAULT_LIVELINK_PORT = 11111
#: Unreal reads the subject name into a 256-character buffer; names this long are plenty.
LIVELINK_SUBJECT_BYTES = 128


@dataclass
class LiveLinkTarget:
    """One Unreal Live Link destination: the Live Link Face app's UDP packets, under ``subject``."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_LIVELINK_PORT
    subject: str = "onmodel"
    #: The name of a ``[responses.NAME]`` table shaping what this target sends (None: the corrected face as it is).
    response: str | None = None


@dataclass
class RecordConfig:
    """Live Link Face CSV recordings (None: off)."""

    corrected: str | None = None
    raw: str | None = None


@dataclass
class DaemonConfig:
    model: str | None = None
    endpoints: EndpointsConfig = field(default_factory=EndpointsConfig)
    merge: MergeConfig = field(default_factory=MergeConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    osc: list[OscTarget] = field(default_factory=lambda: [OscTarget()])
    livelink: list[LiveLinkTarget] = field(default_factory=list)
    presets: list[PresetConfig] = field(default_factory=default_presets)
    record: RecordConfig = field(default_factory=RecordConfig)
    #: Per-shape responses by name (:mod:`onmodel.daemon.response`), which output targets refer to.
    responses: dict[str, ResponseSpec] = field(default_factory=dict)
    #: Name of the merged output stream (the ``source`` of every corrected frame).
    stream: str = "face"
    #: While frames arrive at a steady rate (4-250 Hz), rehearse the frame path on the last frame shortly before the
    #: next is due, so it finds the caches warm: lower latency for about one more frame's CPU per frame.
    prewarm: bool = True

    def validate(self) -> DaemonConfig:
        """Check every value, types included (flags and control requests bypass the file's type checks); ConfigError
        naming the field otherwise. Returns self."""
        if self.model is not None and not isinstance(self.model, str):
            raise ConfigError(f"model must be a directory path, got {self.model!r}")
        validate_filter(self.filter.mode, self.filter.alpha, self.filter.pins)
        validate_smoothing(self.smoothing)
        validate_presets(self.presets)
        m = self.merge
        if not _positive(m.stale_timeout_s):
            raise ConfigError(f"merge.stale_timeout_s must be a finite number > 0, got {m.stale_timeout_s!r}")
        if not (_number(m.ease_s) and m.ease_s >= 0):
            raise ConfigError(f"merge.ease_s must be a finite number >= 0, got {m.ease_s!r}")
        if not (_number(m.ease_in_s) and m.ease_in_s >= 0):
            raise ConfigError(f"merge.ease_in_s must be a finite number >= 0, got {m.ease_in_s!r}")
        if m.stale_policy not in get_args(StalePolicy):
            raise ConfigError(f"merge.stale_policy must be one of {get_args(StalePolicy)}, got {m.stale_policy!r}")
        _check_int("merge.max_sources", m.max_sources, 1, 1 << 16)
        if not isinstance(m.priorities, dict):
            raise ConfigError("merge.priorities must be a table of source = integer")
        for source, priority in m.priorities.items():
            _check_int(f"merge.priorities.{source}", priority, -(2**31), 2**31 - 1)
        for i, t in enumerate(self.osc):
            _check_udp_target(f"osc[{i}]", "OSC", t.host, t.port, self.endpoints.allow_remote)
            for flag in ("vmc", "face"):
                if not isinstance(getattr(t, flag), bool):
                    raise ConfigError(f"osc[{i}].{flag} must be true or false")
            if t.vmc and not isinstance(t.names, str):
                raise ConfigError(f"osc[{i}].names must be arkit, perfectsync or a mapping file's path")
            if t.vmc:
                blendshape_names(t.names)  # ConfigError naming the file and line of a bad mapping
            _check_bone_positions(f"osc[{i}].bone_positions", t.bone_positions)
        for i, ll in enumerate(self.livelink):
            _check_udp_target(f"livelink[{i}]", "Live Link", ll.host, ll.port, self.endpoints.allow_remote)
            data = ll.subject.encode("utf-8") if isinstance(ll.subject, str) else b""
            if not 0 < len(data) <= LIVELINK_SUBJECT_BYTES or b"\x00" in data:
                raise ConfigError(f"livelink[{i}].subject must be 1..{LIVELINK_SUBJECT_BYTES} UTF-8 bytes without "
                                  f"NUL, got {ll.subject!r}")
        uses = [(f"osc[{i}]", t.response) for i, t in enumerate(self.osc)]
        uses += [(f"livelink[{i}]", t.response) for i, t in enumerate(self.livelink)]
        for where, response in uses:
            if response is not None and response not in self.responses:
                raise ConfigError(f"{where}.response {response!r}: no [responses.{response}] table (configured: "
                                  f"{', '.join(self.responses) or 'none'})")
        for name in ("input_hwm", "output_hwm"):
            _check_int(f"endpoints.{name}", getattr(self.endpoints, name), 1, MAX_HWM)
        _check_int("endpoints.max_buffered_mib", self.endpoints.max_buffered_mib, 8, 1 << 20)
        if not isinstance(self.prewarm, bool):
            raise ConfigError(f"prewarm must be true or false, got {self.prewarm!r}")
        if not isinstance(self.stream, str) or not self.stream or len(self.stream.encode()) > 32:
            raise ConfigError(f"stream name must be 1..32 bytes, got {self.stream!r}")
        return self


def _number(value: object) -> bool:
    """A finite int or float, and not a bool (True is 1 to Python, not to a config file)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _positive(value: object) -> bool:
    return _number(value) and value > 0  # type: ignore[operator]


def _check_udp_target(where: str, kind: str, host: object, port: object, allow_remote: bool) -> None:
    """An output target's host and port; a non-loopback one only with ``allow_remote`` (SecurityError)."""
    if not isinstance(host, str) or not host:
        raise ConfigError(f"{where}.host must be a host name or address, got {host!r}")
    _check_int(f"{where}.port ({host})", port, 1, 65535)
    if not allow_remote and not is_loopback_host(host):
        raise SecurityError(f"refusing {kind} target {host}:{port}: not a loopback address. {kind} is plaintext "
                            "UDP: every face would cross the network readable by anyone on it. Send to "
                            "127.0.0.1, or pass --allow-remote (endpoints.allow_remote = true) to mean it.")


def _check_bone_positions(where: str, positions: object) -> None:
    if not isinstance(positions, dict):
        raise ConfigError(f"{where} must be a table of bone = [x, y, z]")
    for bone, xyz in positions.items():
        if bone not in POSE_BONES:
            raise ConfigError(f"{where}: {bone!r} is not a bone onmodel sends (one of {', '.join(POSE_BONES)})")
        if not (isinstance(xyz, list | tuple) and len(xyz) == 3 and all(_number(v) for v in xyz)):
            raise ConfigError(f"{where}.{bone} must be [x, y, z], three finite numbers (metres), got {xyz!r}")


def _check_int(where: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{where} must be an integer in [{lo}, {hi}], got {value!r}")


def validate_filter(mode: str, alpha: float, pins: dict[str, float]) -> None:
    """ConfigError unless mode, alpha and pins make sense (shared by the config file and the control channel)."""
    if mode not in get_args(FilterMode):
        raise ConfigError(f"mode must be one of {', '.join(get_args(FilterMode))}, got {mode!r}")
    if not (_number(alpha) and 0.0 <= alpha <= 1.0):
        raise ConfigError(f"alpha must be a number in [0, 1], got {alpha!r}")
    if not isinstance(pins, dict):
        raise ConfigError(f"pins must be a table of ARKit name = value, got {pins!r}")
    for name, value in pins.items():
        if name not in INDEX:
            raise ConfigError(f"pin {name!r} is not an ARKit blendshape name (e.g. 'jawOpen')")
        if not (_number(value) and 0.0 <= value <= 1.0):
            raise ConfigError(f"pin {name}: value must be a number in [0, 1], got {value!r}")


def validate_smoothing(s: SmoothingConfig) -> None:
    if not isinstance(s.enabled, bool):
        raise ConfigError(f"smoothing.enabled must be true or false, got {s.enabled!r}")
    for name in ("min_cutoff", "d_cutoff", "beta"):
        value = getattr(s, name)
        if not _number(value):  # inf or NaN here turns every smoothed frame into NaN
            raise ConfigError(f"smoothing.{name} must be a finite number, got {value!r}")
    if s.stage not in get_args(SmoothingStage):
        raise ConfigError(f"smoothing.stage must be 'before' or 'after', got {s.stage!r}")
    for name in ("min_cutoff", "d_cutoff"):
        if not getattr(s, name) > 0:
            raise ConfigError(f"smoothing.{name} must be > 0, got {getattr(s, name)}")
    if not s.beta >= 0:
        raise ConfigError(f"smoothing.beta must be >= 0, got {s.beta}")


def validate_presets(presets: list[PresetConfig]) -> None:
    """ConfigError naming the preset (``presets[i]``) and key unless every preset is a usable, uniquely named one."""
    seen: set[str] = set()
    for i, p in enumerate(presets):
        where = f"presets[{i}]"
        if not isinstance(p.name, str) or not p.name or any(c.isspace() for c in p.name):
            raise ConfigError(f"{where}.name must be a non-empty name without spaces, got {p.name!r}")
        if p.name in RESERVED_PRESET_NAMES:
            raise ConfigError(f"{where}.name {p.name!r} is reserved (preset:next and preset:prev step the list)")
        if p.name in seen:
            raise ConfigError(f"{where}.name {p.name!r} is used by an earlier preset")
        seen.add(p.name)
        try:
            validate_filter(p.mode, p.alpha, p.pins)
            unknown = set(p.smoothing) - {f.name for f in fields(SmoothingConfig)}
            if unknown:
                raise ConfigError(f"unknown smoothing setting(s) {', '.join(sorted(unknown))} (known: "
                                  f"{', '.join(f.name for f in fields(SmoothingConfig))})")
            validate_smoothing(replace(SmoothingConfig(), **p.smoothing_changes()))
        except ConfigError as err:
            raise ConfigError(f"{where} ({p.name}): {err}") from None


def load_config(path: str | Path | None) -> DaemonConfig:
    """The defaults, overridden by the TOML file at ``path`` when given. ConfigError names the file and key."""
    config = DaemonConfig()
    if path is None:
        return config
    path = Path(path)
    data = read_toml(path, ConfigError, what="config file")
    try:
        return _merge(config, data, "").validate()
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from err


def _merge(obj: Any, data: dict[str, Any], prefix: str) -> Any:
    """A copy of dataclass ``obj`` with the keys of ``data`` set, recursing into sections; unknown keys refused."""
    known = {f.name: f for f in fields(obj)}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        where = f"{prefix}{key}"
        if key not in known:
            raise ConfigError(f"unknown setting {where!r} (known: {', '.join(sorted(known))})")
        current = getattr(obj, key)
        if is_dataclass(current):
            if not isinstance(value, dict):
                raise ConfigError(f"{where} must be a table")
            changes[key] = _merge(current, value, f"{where}.")
        elif key in ("osc", "livelink"):
            if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
                raise ConfigError(f"{key} must be an array of tables ([[{key}]])")
            target = OscTarget if key == "osc" else LiveLinkTarget
            changes[key] = [_merge(target(), v, f"{key}[{i}].") for i, v in enumerate(value)]
        elif key == "responses":
            changes[key] = parse_responses(value)
        elif key == "presets":
            if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
                raise ConfigError("presets must be an array of tables ([[presets]] with name = ..., mode = ...)")
            changes[key] = [_preset(v, f"presets[{i}].") for i, v in enumerate(value)]
        else:
            changes[key] = _coerce(value, current, where)
    return replace(obj, **changes)


def _preset(data: dict[str, Any], prefix: str) -> PresetConfig:
    """One ``[[presets]]`` table; its smoothing keys are checked against [smoothing]'s and keep only what it names."""
    if "name" not in data:
        raise ConfigError(f"{prefix}name is missing: every preset needs one")
    preset = _merge(PresetConfig(), data, prefix)
    named = _merge(SmoothingConfig(), preset.smoothing, f"{prefix}smoothing.")
    return replace(preset, smoothing={k: getattr(named, k) for k in preset.smoothing})


def _coerce(value: Any, current: Any, where: str) -> Any:
    """Check ``value`` against the type of the default it replaces (TOML gives ints where floats are meant)."""
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false")
        return value
    if isinstance(value, bool) and isinstance(current, int | float):  # a bool is an int to Python, not to us
        raise ConfigError(f"{where} must be a number")
    if isinstance(current, float):
        if not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if isinstance(current, int) and not isinstance(value, int):
        raise ConfigError(f"{where} must be an integer, got {value!r}")
    if isinstance(current, list) and not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
        raise ConfigError(f"{where} must be a list of strings")
    if isinstance(current, dict) and not isinstance(value, dict):
        raise ConfigError(f"{where} must be a table")
    if isinstance(current, str) and not isinstance(value, str):
        raise ConfigError(f"{where} must be a string")
    if current is None and not isinstance(value, str):
        raise ConfigError(f"{where} must be a string")
    return value
