"""``onmodel keys``: make this host's CURVE key, trust a peer's, list both (:mod:`onmodel.keys`)."""

from __future__ import annotations

import argparse

from onmodel import keys


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "keys", help="CURVE keys for daemons, drivers and engines on several hosts (new, trust, list)",
        description="Keys for ZeroMQ's CURVE encryption between hosts, kept in the config directory "
                    "(~/.config/onmodel/keys). Each host makes its own key once and hands out the public half "
                    "(NAME.key); each host trusts the public keys of its peers. Daemons, drivers and `onmodel ctl` "
                    "then take keys by name: --curve-key NAME (this host's), --curve-server NAME (a daemon's).")
    k = p.add_subparsers(dest="keys_command", metavar="ACTION", required=True)
    new = k.add_parser("new", help="make this host's key pair NAME (NAME.key to hand out, NAME.key_secret kept)")
    new.add_argument("name", metavar="NAME")
    trust = k.add_parser("trust", help="trust a peer's public certificate (a NAME.key file another host made)")
    trust.add_argument("file", metavar="FILE")
    trust.add_argument("--as", dest="name", metavar="NAME", help="the name to trust it under (default: the file's)")
    k.add_parser("list", help="this host's keys and the trusted ones, with their public keys")
    p.set_defaults(func=_keys)


def _keys(args: argparse.Namespace) -> int:
    if args.keys_command == "new":
        public, secret = keys.new_key(args.name)
        print(f"made {args.name}: hand out {public} (public); {secret} stays on this host (mode 600)")
    elif args.keys_command == "trust":
        print(f"trusted {keys.trust(args.file, args.name)}")
    else:
        found = keys.list_keys()
        for info in found:
            print(f"{'own    ' if info.own else 'trusted'}  {info.name:<20} {info.public_key}  {info.path}")
        if not found:
            print("no keys yet: `onmodel keys new NAME` makes this host's")
    return 0
