"""Subcommands of onmodel.viewer: ``onmodel rig import|info|export`` and ``onmodel view``."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from onmodel.errors import ConfigError
from onmodel.extras import require


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add this package's subcommands to the onmodel parser."""
    rig = sub.add_parser("rig", help="import a blendshape rig from OBJs, describe a rig bundle, export it as glTF",
                         description="Face rigs: build a compact rig bundle from a folder of blendshape OBJs that "
                                     "share one topology (ICT-FaceKit layout), show what a bundle holds, or export "
                                     "it as glTF binary with ARKit-named morph targets.")
    rig_sub = rig.add_subparsers(dest="rig_command", metavar="ACTION", required=True)

    imp = rig_sub.add_parser("import", help="build a rig bundle (.npz) from a folder of OBJs",
                             description="Read the neutral mesh and every other OBJ in DIR as a blendshape target "
                                         "(identityNNN.obj as identity shapes) and write a compact bundle: deltas "
                                         "of moving vertices only, float16 where the error stays small.")
    imp.add_argument("folder", metavar="DIR", type=Path, help="folder of OBJs sharing one topology")
    imp.add_argument("-o", "--output", metavar="RIG.npz", type=Path, required=True, help="bundle to write")
    imp.add_argument("--neutral", metavar="FILE", help="the neutral mesh, relative to DIR (default: "
                                                       "generic_neutral_mesh.obj or neutral.obj)")
    imp.add_argument("--map", metavar="TABLE", type=Path, dest="map_table",
                     help="TOML table overriding the ARKit name rules: [map] arkitName = [\"shape\", ...]")
    imp.add_argument("--tolerance", type=float, default=None, metavar="CM",
                     help="deltas at or below this are OBJ rounding noise and dropped (default: 1e-4 cm)")
    imp.set_defaults(func=_rig_import)

    info = rig_sub.add_parser("info", help="show a rig bundle: sizes, parts, error, the ARKit name map",
                              description="Describe a rig bundle, including which ARKit channels drive which "
                                          "shapes and which channels are unmapped.")
    info.add_argument("bundle", metavar="RIG.npz", type=Path, nargs="?", help="bundle (default: the ICT rig)")
    info.set_defaults(func=_rig_info)

    export = rig_sub.add_parser("export", help="export a rig bundle as glTF binary (GLB) with ARKit-named morph "
                                               "targets",
                                description="Write the face the viewer draws (skin with painted brows and lips, eyes, "
                                            "teeth, mouth, lashes; vertex colours and materials) as a GLB: one mesh, "
                                            "a primitive per material, a morph target per ARKit channel the rig maps "
                                            "(named in mesh.extras.targetNames, as Blender and three.js read them), "
                                            "then the identity shapes as morph targets too.")
    export.add_argument("bundle", metavar="RIG.npz", type=Path, nargs="?", help="bundle (default: the ICT rig)")
    export.add_argument("-o", "--output", metavar="FACE.glb", type=Path, required=True, help="GLB to write")
    export.add_argument("--identity", type=int, metavar="N", default=0,
                        help="bake face number N (as onmodel view --identity) into the base mesh (default: 0, the "
                             "generic neutral)")
    export.set_defaults(func=_rig_export)

    view = sub.add_parser("view", help="render the daemon's corrected stream (window, snapshot, recording)",
                          description="Subscribe to the daemon's corrected frames and render the face live: in a "
                                      "window when a display is there, else offscreen into --snapshot/--record.")
    view.add_argument("--output-endpoint", dest="stream", metavar="ENDPOINT", default=None,
                      help="the daemon's output endpoint, as given to `onmodel daemon --output-endpoint` (default: "
                           "its ipc path under the runtime dir)")
    view.add_argument("--stream", dest="stream", default=argparse.SUPPRESS, help=argparse.SUPPRESS)  # former
    view.add_argument("--side-by-side", action="store_true",
                      help="raw | corrected, each with its distance to the manifold")
    view.add_argument("--snapshot", metavar="OUT.png", type=Path, help="write the last frame as a PNG on exit")
    view.add_argument("--record", metavar="OUT.mp4", type=Path, help="record the frames (needs imageio-ffmpeg)")
    view.add_argument("--record-fps", type=float, default=30.0, help="frame rate of the recording (default: 30)")
    who = view.add_mutually_exclusive_group()
    who.add_argument("--identity", type=int, metavar="N", default=0,
                     help="face number N from the rig's identity shapes (0: the generic neutral; default: 0)")
    who.add_argument("--identity-weights", metavar="C0,C1,...",
                     help="identity coefficients, one per identity shape (values of ±2-3 differ visibly)")
    view.add_argument("--frames", type=int, metavar="N", default=None,
                      help="stop after N frames (default: 1 with only --snapshot, else until interrupted)")
    view.add_argument("--timeout", type=float, default=10.0, metavar="S",
                      help="stop when no frame arrives for S seconds; an error if none came (default: 10)")
    view.add_argument("--size", metavar="WxH", default="512x512", help="render size per face (default: 512x512)")
    view.add_argument("--rig", metavar="RIG.npz", type=Path, help="rig bundle (default: the ICT rig)")
    view.add_argument("--no-window", action="store_true", help="never open a window, even with a display")
    view.set_defaults(func=_view)
    _register_studio(sub)


def _register_studio(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from onmodel.viewer.studio import DEFAULT_PORT

    p = sub.add_parser("studio", help="the studio in the browser: sliders, the face, the refinement map, bookmarks",
                       description="Serve the studio page on 127.0.0.1 and print its URL with the run's token. "
                                   "Starts the daemon and the refinement service unless they already answer; "
                                   "they stop with the studio. The page drives the daemon like any device "
                                   "(source 'studio') and shows its corrected stream. See docs/studio.md.")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="port (default: %(default)s; 0: any free port)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: %(default)s)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a non-loopback --host (the token is then all that guards the page)")
    p.add_argument("--model", metavar="DIR", type=Path, help="model bundle of a daemon the studio starts, and whose "
                   "manifest gives the natural threshold (default: the bundled model)")
    p.add_argument("--db", metavar="FILE", type=Path, help="bookmark database of a refinement service the studio "
                   "starts (default: the service's default)")
    p.add_argument("--rig", metavar="RIG.npz", type=Path, help="the face the page draws (default: the ICT rig)")
    p.add_argument("--control", metavar="ENDPOINT", help="the daemon's control endpoint (default: its ipc path); "
                   "with --input/--output, where a daemon the studio starts binds")
    p.add_argument("--input", metavar="ENDPOINT", help="the daemon's input endpoint (default: its ipc path)")
    p.add_argument("--output", metavar="ENDPOINT", help="the daemon's output endpoint (default: its ipc path)")
    p.add_argument("--refine", metavar="ENDPOINT", help="the refinement service (default: its ipc path)")
    p.add_argument("--no-start", action="store_true", help="start nothing: fail unless the services answer")
    p.add_argument("--start-timeout", type=float, default=60.0, metavar="S",
                   help="how long a service may take to come up (default: %(default)s)")
    p.set_defaults(func=_studio)


def _studio(args: argparse.Namespace) -> int:
    require("viewer", "onmodel studio", modules=("aiohttp", "pygltflib"))
    from onmodel.viewer.studio.launch import run

    return run(args)


def _rig_import(args: argparse.Namespace) -> int:
    from onmodel.viewer.rig_import import import_rig

    options: dict[str, object] = {"neutral": args.neutral, "override_table": args.map_table, "progress": True}
    if args.tolerance is not None:
        options["tolerance"] = args.tolerance
    bundle = import_rig(args.folder, args.output, **options)
    size = args.output.stat().st_size / 1e6
    print(f"wrote {args.output} ({size:.1f} MB): {len(bundle['neutral'])} vertices, {len(bundle['triangles'])} "
          f"triangles, {len(bundle['shape_names'])} shapes, {len(bundle['identity_names'])} identities, "
          f"max error {float(bundle['max_error_cm']):.2g} cm ({bundle['shape_deltas'].dtype} deltas)")
    return 0


def _rig_info(args: argparse.Namespace) -> int:
    from onmodel.schema import ARKIT_NAMES
    from onmodel.viewer.rig import Rig

    rig = Rig.load(args.bundle)
    print(f"rig {rig.path} (from {rig.source})")
    print(f"  {rig.n_vertices} vertices, {len(rig.triangles)} triangles, {rig.n_shapes} shapes "
          f"({len(rig.moving)} moving vertices), {len(rig.identity_names)} identities")
    print(f"  max error against the source OBJs: {rig.max_error_cm:.2g} cm")
    print("  parts: " + ", ".join(f"{name} ({end - start})" for name, (start, end)
                                  in zip(rig.part_names, rig.part_triangle_ranges, strict=True)))
    print("ARKit name map:")
    for c, name in enumerate(ARKIT_NAMES):
        shapes = [rig.shape_names[s] for ch, s in zip(rig.map_channels, rig.map_shapes, strict=True) if ch == c]
        print(f"  {name:20s} -> {', '.join(shapes) if shapes else '(unmapped)'}")
    driven = set(int(s) for s in rig.map_shapes)
    undriven = [n for i, n in enumerate(rig.shape_names) if i not in driven]
    print(f"unmapped ARKit channels: {', '.join(rig.unmapped()) or 'none'}")
    print(f"rig shapes no channel drives: {', '.join(undriven) or 'none'}")
    return 0


def _rig_export(args: argparse.Namespace) -> int:
    require("viewer", "onmodel rig export", ("pygltflib", "scipy"))
    import numpy as np

    from onmodel.viewer.gltf_export import export_glb
    from onmodel.viewer.paint import style_groups
    from onmodel.viewer.rig import Rig, identity_preset

    if args.identity < 0:
        raise ConfigError(f"--identity must be >= 0, got {args.identity}")
    rig = Rig.load(args.bundle)
    glb = export_glb(rig, args.output, identity_preset(args.identity, len(rig.identity_names)))
    drawn = len(np.unique(np.concatenate(list(style_groups(rig).values()))))
    missing = f" (no {', '.join(glb.missing_channels)}: the rig has no shape for it)" if glb.missing_channels else ""
    print(f"wrote {args.output} ({glb.size / 1e6:.1f} MB): {glb.vertices:,} vertices ({drawn:,} of the rig's "
          f"{rig.n_vertices:,}, {glb.vertices - drawn:,} of them twice, on a seam between two materials; the other "
          f"{rig.n_vertices - drawn:,} are see-through helpers, left out), {len(glb.channels)} ARKit morph "
          f"targets{missing} and {len(glb.identities)} identity targets (weights of -3..3; set the shape keys' range "
          "in Blender, whose sliders default to 0..1)")
    return 0


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must look like 512x512, got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise ConfigError(f"--size must be between 16 and 4096 pixels a side, got {text!r}")
    return w, h


def _identity(args: argparse.Namespace, n_identities: int) -> np.ndarray | None:
    from onmodel.viewer.rig import identity_preset

    if args.identity_weights:
        try:
            c = np.array([float(x) for x in args.identity_weights.split(",")], np.float32)
        except ValueError:
            raise ConfigError(f"--identity-weights must be numbers separated by commas, got "
                              f"{args.identity_weights!r}") from None
        if c.size != n_identities:
            raise ConfigError(f"--identity-weights: the rig has {n_identities} identity shapes, got {c.size} values")
        return c
    if args.identity < 0:
        raise ConfigError(f"--identity must be >= 0, got {args.identity}")
    return identity_preset(args.identity, n_identities)


def _view(args: argparse.Namespace) -> int:
    require("viewer", "onmodel view")
    from onmodel.viewer.rig import Rig
    from onmodel.viewer.view import ViewOptions, default_stream, run_view

    width, height = _parse_size(args.size)
    window = bool(os.environ.get("DISPLAY")) and not args.no_window
    frames = args.frames
    if frames is None and args.snapshot and not args.record and not window:
        frames = 1
    if frames is not None and frames < 1:
        raise ConfigError(f"--frames must be >= 1, got {frames}")
    rig = Rig.load(args.rig)
    options = ViewOptions(stream=args.stream or default_stream(), side_by_side=args.side_by_side,
                          snapshot=args.snapshot, record=args.record, record_fps=args.record_fps, window=window,
                          identity=_identity(args, len(rig.identity_names)), frames=frames, timeout_s=args.timeout,
                          width=width, height=height, rig=args.rig)
    stats = run_view(options, rig=rig)
    ms = np.median(stats.render_ms) if stats.render_ms else float("nan")
    print(f"view: {stats.rendered} frames rendered ({ms:.1f} ms median), {stats.skipped} skipped as stale, "
          f"{stats.malformed} malformed" + (f"; snapshot {args.snapshot}" if args.snapshot else "")
          + (f"; recording {args.record}" if args.record else ""))
    return 0
