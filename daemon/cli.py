"""Subcommands of onmodel.daemon: ``onmodel daemon``, ``onmodel ctl ...``, ``onmodel up`` and ``onmodel stage``."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from onmodel import rpc
from onmodel.errors import ConfigError
from onmodel.pins import parse_pins

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add this package's subcommands to the onmodel parser."""
    _register_daemon(sub)
    _register_ctl(sub)
    from onmodel.daemon.stage import register as register_stage
    from onmodel.daemon.up import register as register_up

    register_up(sub)
    register_stage(sub)


# --- onmodel daemon
def _register_daemon(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "daemon", help="run the projection daemon (drivers in, corrected faces out over ZeroMQ and OSC/VMC)",
        description="Merge the frames drivers publish, project them onto the manifold of natural faces and publish "
                    "the corrected faces over ZeroMQ and OSC (VMC). Runs in the foreground and logs to stderr; "
                    "SIGTERM/SIGINT stop it cleanly, SIGHUP reloads the model. Flags override the config file. "
                    "Presets (named filter settings: [[presets]] tables in the config, each with name, mode, alpha, "
                    "pins and smoothing = {enabled, ...}; built in: natural = project, raw = off, half = blend 0.5, "
                    "smooth = project with One Euro smoothing) are switched at run time with `onmodel ctl preset "
                    "next|prev|NAME` or a gamepad's Y/X buttons.")
    p.add_argument("--config", metavar="FILE", help="TOML config file (see docs/protocol.md for its sections)")
    p.add_argument("--model", metavar="DIR", help="model bundle directory (default: the bundled model)")
    g = p.add_argument_group("endpoints (each may be repeated; default: an ipc path in the private runtime dir)")
    for role, what in (("input", "drivers publish raw frames here"), ("output", "corrected frames are published "
                       "here"), ("control", "JSON requests (onmodel ctl)")):
        g.add_argument(f"--{role}-endpoint", dest=role, action="append", metavar="ENDPOINT", help=what)
    g.add_argument("--tcp", action="store_true", default=None,
                   help="also bind the loopback TCP ports 5560/5561/5562 (any local user can reach those)")
    g.add_argument("--allow-remote", action="store_true", default=None,
                   help="allow non-loopback binds (they need CURVE keys: plaintext remote binds are refused) and "
                        "non-loopback OSC targets (plaintext UDP)")
    g.add_argument("--curve-key", "--curve-secret-key", dest="curve_secret_key", metavar="NAME|FILE",
                   help="this host's CURVE key for remote binds: a name from `onmodel keys new NAME`, or a "
                        ".key_secret certificate file")
    g.add_argument("--curve-clients", metavar="DIR", help="directory of client public certificates allowed in "
                   "(default: the keys trusted with `onmodel keys trust`)")
    g = p.add_argument_group("filtering")
    g.add_argument("--mode", choices=("off", "project", "blend", "pinned"), help="projection mode (default: project)")
    g.add_argument("--alpha", type=float, help="blend factor for --mode blend, in [0, 1]")
    g.add_argument("--pin", action="append", metavar="NAME=VALUE", help="pin a channel (used by --mode pinned)")
    g.add_argument("--smooth", action=argparse.BooleanOptionalAction, default=None,
                   help="One Euro smoothing per channel")
    g.add_argument("--smooth-stage", choices=("before", "after"), help="smooth before or after projection")
    g.add_argument("--min-cutoff", type=float, help="One Euro minimum cutoff (Hz)")
    g.add_argument("--beta", type=float, help="One Euro speed coefficient")
    g.add_argument("--d-cutoff", type=float, help="One Euro derivative cutoff (Hz)")
    g = p.add_argument_group("merging")
    g.add_argument("--stale-timeout", type=float, metavar="S", help="a source silent this long is stale")
    g.add_argument("--stale-policy", choices=("hold", "ease"), help="stale channels hold or ease to neutral")
    g.add_argument("--ease", type=float, metavar="S", help="seconds to ease a stale source to neutral")
    g.add_argument("--ease-in", type=float, metavar="S", help="seconds a source that was eased out ramps back in "
                   "over when it returns (a cut cable; default 0: at once)")
    g.add_argument("--priority", action="append", metavar="SOURCE=N", help="per-source priority (higher wins)")
    g.add_argument("--max-sources", type=int, help="cap on tracked sources")
    g = p.add_argument_group("output")
    g.add_argument("--osc", action="append", metavar="HOST:PORT",
                   help="OSC/VMC target (repeatable; replaces the config's; default 127.0.0.1:39539)")
    g.add_argument("--no-osc", action="store_true", help="no OSC output")
    add_engine_flags(g)
    g.add_argument("--record", metavar="FILE.csv", help="record corrected frames (Live Link Face CSV)")
    g.add_argument("--record-raw", metavar="FILE.csv", help="record the raw input frames too")
    g.add_argument("--stream-name", dest="stream", metavar="NAME",
                   help="source name of the corrected frames on the wire (default: face)")
    g.add_argument("--prewarm", action=argparse.BooleanOptionalAction, default=None,
                   help="while frames arrive at a steady rate, rehearse the frame path on the last frame just before "
                        "the next is due (lower latency for about one more frame's CPU per frame; default: on)")
    # The daemon logs at info by default (-v/-q move it); --log-level is the former spelling.
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"), help=argparse.SUPPRESS)
    p.set_defaults(func=_daemon, log_default=logging.INFO)


def _pairs(items: list[str] | None, what: str, cast: Any) -> dict[str, Any]:
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ConfigError(f"{what} {item!r}: expected NAME=VALUE")
        try:
            out[name] = cast(value)
        except ValueError:
            raise ConfigError(f"{what} {item!r}: {value!r} is not a {cast.__name__}") from None
    return out


def add_engine_flags(g: argparse._ArgumentGroup, allow_remote: bool = False) -> None:
    """The engine-protocol flags ``onmodel daemon`` and ``onmodel up`` share (``up`` passes them on). With
    ``allow_remote``, also ``--allow-remote`` (``up``'s: the daemon has its own, which covers its binds too)."""
    if allow_remote:
        g.add_argument("--allow-remote", action="store_true",
                       help="let the daemon send OSC and Live Link to non-loopback hosts (plaintext UDP: anyone on "
                            "the network can read the faces); up's own sockets stay on loopback")
    g.add_argument("--livelink", action="append", metavar="[HOST:]PORT",
                   help="Unreal Live Link target, sent as the Live Link Face app sends (repeatable; replaces the "
                        "config's [[livelink]]; HOST defaults to 127.0.0.1, Live Link's port is 11111)")
    g.add_argument("--livelink-subject", metavar="NAME",
                   help="the subject name Unreal lists for every Live Link target (default: onmodel)")
    g.add_argument("--osc-response", metavar="NAME",
                   help="the per-shape response (a [responses.NAME] table of the config) every OSC target sends "
                        "through")
    g.add_argument("--livelink-response", metavar="NAME",
                   help="the per-shape response every Live Link target sends through")
    g.add_argument("--vmc-names", metavar="arkit|perfectsync|FILE",
                   help="blendshape names in the VMC bundle of every OSC target: arkit (camelCase, the default), "
                        "perfectsync (PascalCase, VMagicMirror / VRM perfect sync) or a mapping file of "
                        "'arkitName = avatarName' lines")


def engine_flag_args(args: argparse.Namespace) -> list[str]:
    """The engine flags that were given, as command-line arguments again (``onmodel up`` -> ``onmodel daemon``)."""
    out: list[str] = ["--allow-remote"] if getattr(args, "allow_remote", False) else []
    for target in args.livelink or []:
        out += ["--livelink", target]
    for flag, value in (("--livelink-subject", args.livelink_subject), ("--vmc-names", args.vmc_names),
                        ("--osc-response", args.osc_response), ("--livelink-response", args.livelink_response)):
        if value is not None:
            out += [flag, value]
    return out


def livelink_host_port(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` of a Live Link target (HOST defaults to loopback)."""
    if text.isdigit():
        return "127.0.0.1", int(text)
    try:
        host, port = host_port(text)
    except ConfigError:
        raise ConfigError(f"Live Link target {text!r}: expected [HOST:]PORT, e.g. 11111 or 192.168.1.20:11111") \
            from None
    return host.strip("[]"), port


def host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ConfigError(f"OSC target {text!r}: expected HOST:PORT, e.g. 127.0.0.1:39539")
    return host.strip("[]"), int(port)  # [::1]:39539 names an IPv6 host


def config_from_args(args: argparse.Namespace) -> Any:
    """The daemon config: defaults, then the TOML file, then the flags that were given."""
    from onmodel.daemon.config import LiveLinkTarget, OscTarget, load_config

    c = load_config(args.config)
    if args.model:
        c.model = args.model
    ep = c.endpoints
    for role in ("input", "output", "control"):
        if getattr(args, role):
            setattr(ep, role, getattr(args, role))
    if args.allow_remote:
        ep.allow_remote = True
    if args.tcp:
        ep.tcp = True
    ep.curve_secret_key = args.curve_secret_key or ep.curve_secret_key
    ep.curve_clients_dir = args.curve_clients or ep.curve_clients_dir
    f = c.filter
    f.mode = args.mode or f.mode
    f.alpha = f.alpha if args.alpha is None else args.alpha
    f.pins.update(parse_pins(args.pin or []))
    s = c.smoothing
    s.enabled = s.enabled if args.smooth is None else args.smooth
    s.stage = args.smooth_stage or s.stage
    for name in ("min_cutoff", "beta", "d_cutoff"):
        if getattr(args, name) is not None:
            setattr(s, name, getattr(args, name))
    m = c.merge
    if args.stale_timeout is not None:
        m.stale_timeout_s = args.stale_timeout
    m.stale_policy = args.stale_policy or m.stale_policy
    if args.ease is not None:
        m.ease_s = args.ease
    if args.ease_in is not None:
        m.ease_in_s = args.ease_in
    m.priorities.update(_pairs(args.priority, "--priority", int))
    if args.max_sources is not None:
        m.max_sources = args.max_sources
    if args.osc:
        c.osc = [OscTarget(host=h, port=p) for h, p in map(host_port, args.osc)]
    if args.no_osc:
        c.osc = []
    if args.vmc_names is not None:
        c.osc = [replace(t, names=args.vmc_names) for t in c.osc]
    if args.livelink:
        c.livelink = [LiveLinkTarget(host=h, port=p) for h, p in map(livelink_host_port, args.livelink)]
    if args.livelink_subject is not None:
        c.livelink = [replace(t, subject=args.livelink_subject) for t in c.livelink]
    if args.osc_response is not None:
        c.osc = [replace(t, response=args.osc_response) for t in c.osc]
    if args.livelink_response is not None:
        c.livelink = [replace(t, response=args.livelink_response) for t in c.livelink]
    c.record = replace(c.record, corrected=args.record or c.record.corrected, raw=args.record_raw or c.record.raw)
    c.stream = args.stream or c.stream
    c.prewarm = c.prewarm if args.prewarm is None else args.prewarm
    return c.validate()


def _daemon(args: argparse.Namespace) -> int:
    from onmodel.daemon.service import DaemonService
    from onmodel.signals import signals_to

    if args.log_level:
        logging.getLogger("onmodel").setLevel(args.log_level.upper())
    config = config_from_args(args)
    service = DaemonService(config)
    with signals_to(service.stop, service.reload):
        service.open()
        try:
            service.run()
        finally:
            service.close()
    return 0


# --- onmodel ctl
def _register_ctl(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("ctl", help="control a running daemon (mode, pins, smoothing, reload, stats)",
                       description="Send one request to a running daemon's control channel and print the reply.")
    p.add_argument("--control", metavar="ENDPOINT", help="the daemon's control endpoint (default: its ipc path)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="seconds to wait for the reply")
    p.add_argument("--json", action="store_true", help="print the raw JSON reply")
    p.add_argument("--curve-server", metavar="NAME|FILE", help="a daemon on another host: its public CURVE key "
                   "(trusted with `onmodel keys trust`); needs --curve-key")
    p.add_argument("--curve-key", metavar="NAME|FILE", help="this host's CURVE key, which that daemon trusts")
    c = p.add_subparsers(dest="ctl_command", metavar="REQUEST", required=True)
    c.add_parser("ping", help="is the daemon there? (its version and model)")
    c.add_parser("get", help="the current mode, alpha, pins, smoothing, preset, model and endpoints")
    c.add_parser("endpoints", help="what the daemon serves: its ZeroMQ endpoints (ipc, and TCP only with --tcp) and "
                                   "its OSC and Live Link targets")
    c.add_parser("stats", help="frames in/out per source with rates, drops by reason, latency, queue depth")
    m = c.add_parser("mode", help="set the projection mode")
    m.add_argument("mode", choices=("off", "project", "blend", "pinned", "toggle"))
    m.add_argument("--alpha", type=float, help="blend factor in [0, 1] (for blend)")
    pin = c.add_parser("pin", help="set the pinned channels (used in pinned mode); none given clears them")
    pin.add_argument("pins", nargs="*", metavar="NAME=VALUE")
    s = c.add_parser("smoothing", help="change One Euro smoothing")
    s.add_argument("--on", dest="enabled", action="store_true", default=None)
    s.add_argument("--off", dest="enabled", action="store_false")
    s.add_argument("--stage", choices=("before", "after"))
    s.add_argument("--min-cutoff", type=float)
    s.add_argument("--beta", type=float)
    s.add_argument("--d-cutoff", type=float)
    pre = c.add_parser("preset", help="apply a preset (named filter settings): the next, the previous, or one by name")
    pre.add_argument("preset", metavar="next|prev|NAME", help="next or prev step through the daemon's list (as a "
                     "gamepad's Y/X do); a name applies that preset (`onmodel ctl get` lists them)")
    resp = c.add_parser("response", help="change a per-shape response (gain, offset, gamma or curve, dead zone)",
                        description="Change the named response (a [responses.NAME] table) that output targets "
                                    "send through: SETTING=VALUE for the whole face, SHAPE.SETTING=VALUE for one "
                                    "ARKit shape. Settings: gain, offset, gamma, dead_zone, curve (points "
                                    "x:y,x:y,... with x rising from 0 to 1), mirror (true/false: the whole face "
                                    "and its pose). "
                                    "E.g. `onmodel ctl response unreal jawOpen.gain=1.3 jawOpen.gamma=0.8`.")
    resp.add_argument("name", metavar="NAME", help="the response (`onmodel ctl get` lists them)")
    resp.add_argument("settings", nargs="*", metavar="[SHAPE.]SETTING=VALUE")
    resp.add_argument("--replace", action="store_true",
                      help="set the whole response to these settings (the rest neutral) instead of changing them")
    r = c.add_parser("reload", help="reload the model (hot: no frame is dropped)")
    r.add_argument("model", nargs="?", metavar="DIR", help="another model bundle (default: the current one); a "
                   "relative path is taken from where `ctl` runs, not from the daemon's directory")
    raw = c.add_parser("send", help="send a raw JSON request, e.g. '{\"op\": \"mode:toggle\"}'")
    raw.add_argument("request")
    p.set_defaults(func=_ctl)


def ctl_request(args: argparse.Namespace) -> dict[str, Any]:
    """The JSON request that ``onmodel ctl`` arguments stand for."""
    cmd = args.ctl_command
    if cmd in ("ping", "get", "stats", "endpoints"):
        return rpc.request(cmd)
    if cmd == "mode":
        if args.mode == "toggle":
            return rpc.request("mode:toggle")
        return rpc.request("set_mode", mode=args.mode, **({} if args.alpha is None else {"alpha": args.alpha}))
    if cmd == "pin":
        return rpc.request("set_pins", pins=parse_pins(args.pins, "pin"))
    if cmd == "smoothing":
        fields = {k: getattr(args, k) for k in ("enabled", "stage", "min_cutoff", "beta", "d_cutoff")}
        return rpc.request("set_smoothing", **{k: v for k, v in fields.items() if v is not None})
    if cmd == "preset":
        return rpc.request(f"preset:{args.preset}")
    if cmd == "response":
        return rpc.request("set_response", name=args.name, response=response_table(args.settings),
                           replace=args.replace)
    if cmd == "reload":  # the daemon runs elsewhere: a relative path means the caller's directory
        return rpc.request("reload", **({"model": str(Path(args.model).expanduser().absolute())} if args.model
                                        else {}))
    try:
        request = json.loads(args.request)
    except json.JSONDecodeError as err:
        raise ConfigError(f"not JSON: {err}") from None
    if not isinstance(request, dict) or not {rpc.REQUEST_KEY, rpc.LEGACY_REQUEST_KEY} & request.keys():
        raise ConfigError(f'a request is a JSON object with "{rpc.REQUEST_KEY}", e.g. \'{{"op": "stats"}}\'')
    return request


def response_table(settings: list[str]) -> dict[str, Any]:
    """``[SHAPE.]SETTING=VALUE`` arguments as a response table (the daemon checks names and ranges)."""
    table: dict[str, Any] = {}
    for item in settings:
        key, sep, text = item.partition("=")
        if not sep or not key or not text:
            raise ConfigError(f"response setting {item!r}: expected SETTING=VALUE or SHAPE.SETTING=VALUE")
        shape, _, setting = key.rpartition(".")
        value: Any
        if setting == "mirror":
            if text not in ("true", "false"):
                raise ConfigError(f"response setting {item!r}: mirror is true or false")
            value = text == "true"
        elif setting == "curve":
            try:
                value = [[float(x), float(y)] for x, y in (p.split(":") for p in text.split(","))]
            except ValueError:
                raise ConfigError(f"response setting {item!r}: a curve is points x:y,x:y,... e.g. 0:0,0.5:0.3,1:1") \
                    from None
        else:
            try:
                value = float(text)
            except ValueError:
                raise ConfigError(f"response setting {item!r}: {text!r} is not a number") from None
        if shape:
            table.setdefault("shapes", {}).setdefault(shape, {})[setting] = value
        else:
            table[setting] = value
    return table


def _ctl(args: argparse.Namespace) -> int:
    from onmodel.daemon.client import ControlClient
    from onmodel.keys import ClientKeys
    from onmodel.paths import default_control_endpoint

    request = ctl_request(args)
    if bool(args.curve_server) != bool(args.curve_key):
        raise ConfigError("CURVE needs both --curve-server (the daemon's key) and --curve-key (this host's)")
    curve = ClientKeys.load(args.curve_server, args.curve_key) if args.curve_key else None
    with ControlClient(args.control or default_control_endpoint(), timeout_s=args.timeout, curve=curve) as client:
        reply = client.send(request)
    if args.json:
        print(json.dumps(reply, indent=2))
    elif not isinstance(reply, dict) or not reply.get("ok"):
        err = reply.get("error") if isinstance(reply, dict) else reply
        print(f"error: {err.get('message', err) if isinstance(err, dict) else err}", file=sys.stderr)
    elif args.ctl_command == "stats":
        print(format_stats(reply))
    elif args.ctl_command == "endpoints":
        print(format_endpoints(reply))
    else:
        print(json.dumps({k: v for k, v in reply.items() if k not in ("ok", "version")}, indent=2))
    return 0 if isinstance(reply, dict) and reply.get("ok") else 1


def format_endpoints(reply: dict[str, Any]) -> str:
    """A human reading of an endpoints reply: one line per socket and target, and what to do for TCP."""
    from onmodel.paths import TCP_ONLY_WITH_FLAG

    lines = [f"{role:<8} {' '.join(eps)}" for role, eps in reply["endpoints"].items()]
    lines += [f"{kind:<8} {' '.join(reply[kind])}" for kind in ("osc", "livelink") if reply.get(kind)]
    if not reply["tcp"]:
        lines.append(f"no TCP: {TCP_ONLY_WITH_FLAG}")
    return "\n".join(lines)


def _clock_text(offset_ms: float | None) -> str:
    """How far a source's clock is off, when the daemon corrects it (a host whose clock is not in step)."""
    return f", clock {offset_ms:+.1f} ms off (corrected)" if offset_ms else ""


def format_stats(s: dict[str, Any]) -> str:
    """A human reading of a stats reply."""
    lines = [f"model {s['model']}  up {s['uptime_s']:.0f} s  in {s['frames_in']} ({s['rate_in_hz']:.0f}/s)  "
             f"out {s['frames_out']} ({s['rate_out_hz']:.0f}/s)  queue {s['queue_depth']} (max "
             f"{s['queue_depth_max']})  preset {s.get('preset') or '(none)'}"]
    for name, src in s["sources"].items():
        lines.append(f"  source {name}: {src['frames_in']} in ({src['rate_hz']:.0f}/s), {src['channels']} channels, "
                     f"priority {src['priority']}, lost {src['lost']}, superseded {src['superseded']}"
                     f"{', STALE' if src['stale'] else ''}"
                     f"{_clock_text(src.get('clock_offset_ms'))}")
    drops = ", ".join(f"{k} {v}" for k, v in sorted(s["drops"].items())) or "none"
    refused = f"; CURVE clients refused {s['curve_refused']}" if s.get("curve_refused") else ""
    lines.append(f"  drops: {drops}; clamped frames {s['clamped_frames']}; OSC errors {s['osc_errors']}{refused}")
    for t in s.get("udp_targets", []):
        state = "listening" if t["listening"] else "NOTHING LISTENING (connection refused)"
        lines.append(f"  {t['kind']} target {t['target']}: {t['sent']} sent, {t['refused']} refused, "
                     f"{t['errors']} failed; {state}")
    for key in ("latency_processing", "latency_end_to_end"):
        lat = s[key]
        if lat.get("n"):
            lines.append(f"  {key[8:].replace('_', '-')} latency: median {lat['p50_us']} us, p99 {lat['p99_us']} us,"
                         f" max {lat['max_us']} us (last {lat['n']})")
    return "\n".join(lines)
