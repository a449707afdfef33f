"""Subcommands of onmodel.refine: ``onmodel refine serve | show | bookmark ...``."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
from pathlib import Path
from typing import Any

from onmodel.errors import SecurityError
from onmodel.extras import require
from onmodel.signals import signals_to

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add this package's subcommands to the onmodel parser."""
    p = sub.add_parser(
        "refine", help="refine a face in a 2D neighbourhood map, keep bookmarks (service, picture, store)",
        description="Face refinement (the paper's third part): sample the neighbourhood of a face on and off the "
                    "manifold, embed it in 2D with a GPLVM, decode any point of the plane to a face, keep the faces "
                    "you like as bookmarks and retrain with them (onmodel train --with-bookmarks).")
    p.set_defaults(func=lambda args: _help(p))
    rsub = p.add_subparsers(dest="refine_command", metavar="SUBCOMMAND")
    _register_serve(rsub)
    _register_show(rsub)
    _register_bookmark(rsub)


def _help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _add_db(p: argparse.ArgumentParser) -> None:
    from onmodel.bookmarks import default_db_path

    p.add_argument("--db", metavar="FILE", type=Path, default=None,
                   help=f"bookmark database (default: {default_db_path()})")


def _add_model(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", metavar="DIR", help="model bundle directory (default: the bundled model)")


# --- onmodel refine serve
def _register_serve(rsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = rsub.add_parser(
        "serve", help="run the refinement service (ZeroMQ REQ/REP, JSON)",
        description="Answer refinement requests (embed, decode, previews, re-embed, compare, bookmarks) as JSON "
                    "over a ZeroMQ REP socket; see docs/protocol.md, 'Refinement service'. Runs in the foreground "
                    "and logs to stderr; SIGTERM/SIGINT stop it. Loopback and ipc endpoints only.")
    p.add_argument("--endpoint", metavar="ENDPOINT",
                   help="where to bind (default: ipc://$XDG_RUNTIME_DIR/onmodel/refine; e.g. tcp://127.0.0.1:5570, "
                        "tcp://127.0.0.1:* for any free port)")
    _add_model(p)
    _add_db(p)
    p.add_argument("--max-embeddings", type=int, default=16, metavar="N",
                   help="live embeddings kept; the least recently used is dropped past this (default: 16)")
    p.set_defaults(func=_serve)


def _serve(args: argparse.Namespace) -> int:
    require("refine", "onmodel refine serve")
    from onmodel.net import is_local
    from onmodel.refine.service import default_endpoint, open_service, serve

    endpoint = args.endpoint or default_endpoint()
    if not is_local(endpoint):
        raise SecurityError(f"refusing to bind {endpoint}: the refinement service listens on ipc:// or a loopback "
                            f"tcp:// address only")
    service = open_service(args.model, args.db, max_embeddings=args.max_embeddings)
    stop = threading.Event()

    def ready(bound: str) -> None:
        print(f"refine: serving on {bound} (model {service.manifold.version}, bookmarks {service.store.path})",
              flush=True)

    try:
        with signals_to(stop):  # the loop notices within one poll
            serve(service, endpoint, stop, ready=ready)
    finally:
        service.store.close()
    return 0


# --- onmodel refine show
def _register_show(rsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = rsub.add_parser(
        "show", help="draw one face's neighbourhood map to a PNG",
        description="Embed the neighbourhood of one face (a row of a Live Link Face or ARKit CSV) and draw the latent "
                    "plane coloured by distance to the manifold, the samples (raw vs projected), the face itself "
                    "and five previews with the muscles that change most.")
    p.add_argument("face", metavar="FACE.csv", type=Path, help="a Live Link Face or ARKit CSV")
    p.add_argument("--row", type=int, default=0, help="which frame (0-based; negative counts from the end)")
    p.add_argument("-o", "--output", metavar="MAP.png", type=Path, required=True, help="where to write the picture")
    _add_model(p)
    _add_db(p)
    p.add_argument("--no-bookmarks", action="store_true", help="leave bookmarks (S3) out of the neighbourhood")
    p.add_argument("--size", type=int, default=30, help="faces in the neighbourhood (default: 30)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default: 0)")
    p.add_argument("--bars", action="store_true", help="draw thumbnails as bar charts even when a renderer exists")
    p.set_defaults(func=_show)


def _show(args: argparse.Namespace) -> int:
    require("refine", "onmodel refine show")
    from onmodel.bookmarks import default_db_path, load_bookmark_frames
    from onmodel.projector.manifold import Manifold
    from onmodel.refine.show import face_from_csv, show

    face = face_from_csv(args.face, args.row)
    db = args.db or default_db_path()
    marks = None if args.no_bookmarks or not Path(db).exists() else load_bookmark_frames(db)
    out = show(face, args.output, Manifold.load(args.model), title=f"{args.face.name}, row {args.row}",
               size=args.size, seed=args.seed, bookmarks=marks, use_renderer=not args.bars)
    print(out)
    return 0


# --- onmodel refine bookmark ...
def _register_bookmark(rsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = rsub.add_parser("bookmark", help="list, add, rename, delete and export bookmarks",
                        description="The bookmark store: faces kept while refining. `export` writes them as an ARKit "
                                    "CSV, a corpus file for `onmodel train`.")
    p.set_defaults(func=lambda args: _help(p))
    bsub = p.add_subparsers(dest="bookmark_command", metavar="ACTION")

    q = bsub.add_parser("list", help="list bookmarks", description="List the bookmarks, oldest first.")
    _add_db(q)
    q.add_argument("--json", action="store_true", help="one JSON object per line, weights included")
    q.set_defaults(func=_bookmark_list)

    q = bsub.add_parser("add", help="keep a face from a CSV row",
                        description="Keep row ROW of a Live Link Face or ARKit CSV as a bookmark.")
    q.add_argument("name", help="the bookmark's name (not a bare number)")
    q.add_argument("--from", dest="source", metavar="FACE.csv", type=Path, required=True, help="the CSV")
    q.add_argument("--row", type=int, default=0, help="which frame (0-based; negative counts from the end)")
    q.add_argument("--model-version", help="the model version to record (default: none)")
    _add_db(q)
    q.set_defaults(func=_bookmark_add)

    q = bsub.add_parser("rename", help="rename a bookmark", description="Rename bookmark REF (an id or a name).")
    q.add_argument("ref", help="id or name")
    q.add_argument("new_name", help="the new name")
    _add_db(q)
    q.set_defaults(func=_bookmark_rename)

    q = bsub.add_parser("delete", help="delete a bookmark", description="Delete bookmark REF (an id or a name).")
    q.add_argument("ref", help="id or name")
    _add_db(q)
    q.set_defaults(func=_bookmark_delete)

    q = bsub.add_parser("export", help="write the bookmarks as an ARKit CSV (a corpus file)",
                        description="Write every bookmark as a row of an ARKit CSV with a 'bookmark' name column.")
    q.add_argument("output", metavar="OUT.csv", type=Path)
    _add_db(q)
    q.set_defaults(func=_bookmark_export)


def _ref(text: str) -> int | str:
    return int(text) if text.isdigit() else text


def _store(args: argparse.Namespace, create: bool = False) -> Any:
    from onmodel.bookmarks import BookmarkStore

    return BookmarkStore(args.db, create=create)


def _bookmark_list(args: argparse.Namespace) -> int:
    from onmodel.bookmarks import default_db_path

    db = args.db or default_db_path()
    if not Path(db).exists():
        print(f"no bookmarks (no database at {db})", file=sys.stderr)
        return 0
    with _store(args) as store:
        marks = store.list()
    for m in marks:
        if args.json:
            print(json.dumps(m.to_json()))
        else:
            top = ", ".join(f"{n} {v:.2f}" for n, v in _top(m.weights))
            print(f"{m.id:>5}  {m.name:<24} {m.created}  model {m.model_version or '-':<12}  {top}")
    if not marks and not args.json:
        print("no bookmarks", file=sys.stderr)
    return 0


def _top(weights: Any, k: int = 3) -> list[tuple[str, float]]:
    from onmodel.schema import ARKIT_NAMES

    order = sorted(range(len(weights)), key=lambda i: -float(weights[i]))[:k]
    return [(ARKIT_NAMES[i], float(weights[i])) for i in order if weights[i] > 0.01]


def _bookmark_add(args: argparse.Namespace) -> int:
    from onmodel.refine.show import face_from_csv

    face = face_from_csv(args.source, args.row)
    with _store(args, create=True) as store:
        m = store.add(face, args.name, model_version=args.model_version)
    print(f"{m.id} {m.name}")
    return 0


def _bookmark_rename(args: argparse.Namespace) -> int:
    with _store(args) as store:
        m = store.rename(_ref(args.ref), args.new_name)
    print(f"{m.id} {m.name}")
    return 0


def _bookmark_delete(args: argparse.Namespace) -> int:
    with _store(args) as store:
        m = store.delete(_ref(args.ref))
    print(f"deleted {m.id} {m.name}")
    return 0


def _bookmark_export(args: argparse.Namespace) -> int:
    with _store(args) as store:
        n = store.export_csv(args.output)
    print(f"wrote {n} bookmarks to {args.output}")
    return 0
