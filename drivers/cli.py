"""``onmodel drive``: run one installed driver under the host, or list the installed drivers.

Each driver's own flags come from its ``add_arguments``, so the command line is parsed twice: the ``drive`` parser
takes the driver's name and leaves the rest, then a parser made for that driver (host flags + its flags) parses it.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from typing import TYPE_CHECKING

from onmodel import logs
from onmodel.errors import ConfigError
from onmodel.signals import signals_to

if TYPE_CHECKING:
    from onmodel.drivers.base import Driver
    from onmodel.drivers.host import HostConfig
    from onmodel.drivers.registry import DriverInfo

log = logging.getLogger(__name__)

_EPILOG = """\
host flags (after NAME): --input ENDPOINT, --control ENDPOINT, --source-id ID, --max-rate HZ, --retry-max S,
--curve-server NAME --curve-key NAME (a daemon on another host; keys by name, see `onmodel keys`), -v.
`onmodel drive NAME --help` lists them with the driver's own flags. Examples:
  onmodel drive --list
  onmodel drive replay take.csv --rate 2 --loop --noise 0.02
  onmodel drive replay alex_rom_3 --loop          (a bundled take: onmodel drive replay --list-takes)
  onmodel drive midi --learn
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``onmodel drive`` to the onmodel parser."""
    p = sub.add_parser(
        "drive", help="run an input device driver that publishes raw frames to the daemon",
        description="Run an input device driver (installed through the `onmodel.drivers` entry points) and publish "
                    "its frames on the daemon's input socket, surviving unplugging and daemon restarts.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--list", action="store_true", help="list the installed drivers and whether each can load")
    p.add_argument("name", nargs="?", metavar="NAME", help="the driver to run (see --list)")
    p.add_argument("driver_args", nargs=argparse.REMAINDER, metavar="...",
                   help="host flags and the driver's own flags (see `onmodel drive NAME --help`)")
    p.set_defaults(func=_drive)


def add_host_arguments(parser: argparse.ArgumentParser) -> None:
    """The host's flags, shared by every driver."""
    from onmodel.paths import default_control_endpoint, default_input_endpoint

    g = parser.add_argument_group("host")
    g.add_argument("--input", metavar="ENDPOINT", default=default_input_endpoint(),
                   help="the daemon's input endpoint to publish to (default: %(default)s)")
    g.add_argument("--control", metavar="ENDPOINT", default=default_control_endpoint(),
                   help="the daemon's control endpoint for device commands, '' for none (default: %(default)s)")
    g.add_argument("--source-id", metavar="ID", help="source id on the wire, at most 32 bytes (default: NAME-PID)")
    g.add_argument("--max-rate", metavar="HZ", type=float, default=None,
                   help="publish at most this many frames per second, coalescing bursts (default: no limit)")
    g.add_argument("--retry-max", metavar="S", type=float, default=5.0,
                   help="longest wait between attempts to reopen an absent device (default: %(default)s)")
    g.add_argument("--curve-server", "--curve-server-key", dest="curve_server_key", metavar="NAME|FILE",
                   help="a remote daemon's public CURVE key: a name trusted with `onmodel keys trust`, or its .key "
                        "file; needs --curve-key")
    g.add_argument("--curve-key", metavar="NAME|FILE",
                   help="this host's CURVE key (made with `onmodel keys new NAME`, or a .key_secret file), whose "
                        "public half the daemon trusts")
    g.add_argument("--clock-offset", metavar="S", type=float, default=0.0,
                   help="add S seconds to every capture time, as a host whose clock is S seconds ahead would "
                        "(to check the daemon's clock estimate across hosts; default: 0)")
    g.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")


def _drive(args: argparse.Namespace) -> int:
    from onmodel.drivers import registry

    if args.list:
        _print_list(registry.discover())
        return 0
    if not args.name:
        raise ConfigError("name a driver to run (e.g. `onmodel drive replay alex_rom_3`), or pass --list")
    cls = registry.load(args.name)
    parser = argparse.ArgumentParser(prog=f"onmodel drive {args.name}", description=cls.description)
    add_host_arguments(parser)
    cls.add_arguments(parser)
    opts = parser.parse_args(args.driver_args)
    if opts.verbose:  # -v after the driver's name: the driver's parser saw it, not the top one
        logs.configure(opts.verbose)
    status = cls.run_tool(opts)
    if status is not None:
        return status
    return _host(args.name, cls.from_args(opts), opts)


def _host(name: str, driver: Driver, opts: argparse.Namespace) -> int:
    from onmodel.drivers.host import Host, HostConfig, default_source_id
    from onmodel.keys import ClientKeys

    if bool(opts.curve_server_key) != bool(opts.curve_key):
        raise ConfigError("CURVE needs both --curve-server (the daemon's key) and --curve-key (this driver's)")
    curve = ClientKeys.load(opts.curve_server_key, opts.curve_key) if opts.curve_key else None
    try:
        config = HostConfig(input_endpoint=opts.input, control_endpoint=opts.control or None,
                            source_id=opts.source_id or default_source_id(name, os.getpid()),
                            max_rate_hz=opts.max_rate, retry_max_s=max(opts.retry_max, 0.25), curve=curve,
                            clock_offset_s=opts.clock_offset)
    except ValueError as err:
        raise ConfigError(str(err)) from err
    print(announcement(name, driver, config), file=sys.stderr, flush=True)
    stop = threading.Event()
    with signals_to(stop):
        Host(driver, config).run(stop)
    return 0


def announcement(name: str, driver: Driver, config: HostConfig) -> str:
    """The one line a driver prints at start-up: what it publishes, where, how often, and where commands go."""
    rate = f"{driver.rate_hz:g} Hz" if driver.rate_hz else "on change"
    if config.max_rate_hz:
        rate += f", at most {config.max_rate_hz:g} Hz"
    commands = f"; commands to {config.control_endpoint}" if config.control_endpoint else ""
    return (f"onmodel drive {name}: publishing {len(driver.channels)} channels as {config.source_id!r} to "
            f"{config.input_endpoint} ({rate}){commands}")


def _print_list(infos: list[DriverInfo]) -> None:
    if not infos:
        print("no drivers installed (none registered in the `onmodel.drivers` entry-point group)")
        return
    width = max(len(i.name) for i in infos)
    for info in infos:
        if info.available:
            print(f"{info.name:<{width}}  available    {info.description}")
        else:
            print(f"{info.name:<{width}}  unavailable  {info.error}")
        if info.distribution and info.distribution != "onmodel":
            print(f"{'':<{width}}               (from {info.distribution}, {info.target})")
    sys.stdout.flush()
