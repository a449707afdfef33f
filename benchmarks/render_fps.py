"""Offscreen render rate at 512×512 of the whole ICT head (face, head, eyes, teeth, gums, lashes) on the bundled
take's frames, with vertex buffers rewritten in place, against rebuilding the meshes every frame, in the same run;
plus pyrender's own per-fragment PBR shader with its 4× MSAA (what a straightforward pyrender scene costs), and
snapshot latency (render + PNG, warm; and a cold ``onmodel view --snapshot`` process).

    python benchmarks/render_fps.py [--frames N]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from _timing import best_median_ms  # noqa: E402

from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.takes import read_take  # noqa: E402
from onmodel.viewer.render import Renderer  # noqa: E402
from onmodel.viewer.shading import shade  # noqa: E402


def rebuild_each_frame(r: Renderer):
    """The baseline: the same evaluation, normals and lighting, but a new pyrender mesh (new buffers) every frame."""
    pr = r._pr
    opaque = [p for p in r._prims if not p.blend]
    # The opaque parts' mesh node is replaced every frame; the lashes' mesh stays as it is.
    state = {"node": next(n for n in r.scene.mesh_nodes if n.mesh.primitives[0] is opaque[0].primitive)}

    def frame(weights: np.ndarray) -> np.ndarray:
        vertices = r.rig.evaluate(weights, base=r.base)
        normals = r._normals(vertices)
        positions = vertices[r._draw]
        colours = shade(positions, normals[r._draw], r._albedo, r._specular, r._shininess, r.eye)
        prims = []
        for p in opaque:
            rgba = np.ones((len(p.vertices), 4), np.float32)
            rgba[:, :3] = colours[p.rows]
            prims.append(pr.Primitive(positions=positions[p.rows], color_0=rgba, indices=p.primitive.indices,
                                      material=p.primitive.material))
        r.scene.remove_node(state["node"])
        state["node"] = r.scene.add(pr.Mesh(primitives=prims))
        colour, _ = r._offscreen.render(r.scene, flags=pr.RenderFlags.FLAT)
        return colour

    return frame


def pbr_msaa_frame(width: int, height: int):
    """pyrender's default path: per-fragment PBR with three lights and its 4× MSAA, buffers updated in place."""
    r = Renderer(width=width, height=height, msaa=4)
    pr = r._pr
    lit = [pr.MetallicRoughnessMaterial(baseColorFactor=(0.8, 0.6, 0.5, 1.0), metallicFactor=0.0,
                                        roughnessFactor=0.6)]
    for p in r._prims:
        p.primitive.material = lit[0]
    for d in ((-0.45, 0.5, 1.0), (0.7, 0.1, 0.8), (0.0, -0.7, 0.7)):
        pose = np.eye(4)
        pose[:3, 2] = np.array(d) / np.linalg.norm(d)
        pose[:3, 0] = np.cross([0, 1, 0], pose[:3, 2])
        pose[:3, 0] /= np.linalg.norm(pose[:3, 0])
        pose[:3, 1] = np.cross(pose[:3, 2], pose[:3, 0])
        r.scene.add(pr.DirectionalLight(color=(1.0, 1.0, 1.0), intensity=2.0), pose=pose)

    def frame(weights: np.ndarray) -> np.ndarray:
        r.update(weights)
        colour, _ = r._offscreen.render(r.scene)  # default flags: the PBR shader
        return colour

    return r, frame


def cold_snapshot_s(frame_bytes: bytes) -> float:
    """Wall time of a fresh ``onmodel view --snapshot`` process until its PNG exists, fed by a real PUB socket."""
    import zmq

    sock_dir = Path(tempfile.mkdtemp(prefix="omb", dir="/tmp"))
    endpoint = f"ipc://{sock_dir}/pub"
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.bind(endpoint)
    stop = threading.Event()

    def publish() -> None:
        while not stop.is_set():
            pub.send(frame_bytes)
            time.sleep(0.01)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    out = sock_dir / "snap.png"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "onmodel.cli", "view", "--output-endpoint", endpoint, "--snapshot", str(out),
                    "--no-window"], check=True, capture_output=True,
                   env=dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1"))
    elapsed = time.perf_counter() - t0
    stop.set()
    thread.join()
    pub.close()
    ctx.term()
    assert out.is_file()
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--size", type=int, default=512)
    args = parser.parse_args()
    frames = read_take(bundled_takes()[0]).weights[: args.frames].astype(np.float32)
    size = args.size
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {len(frames)} frames at {size}x{size}")

    r = Renderer(width=size, height=size)
    r2 = Renderer(width=size, height=size)
    r2.render(frames[0])
    rebuild = rebuild_each_frame(r2)
    t_inplace = t_rebuild = np.inf
    for _ in range(3):  # alternate the two, so that both meet the same load on this shared machine
        t_inplace = min(t_inplace, best_median_ms(r.render, frames, repeats=1))
        t_rebuild = min(t_rebuild, best_median_ms(rebuild, frames, repeats=1))
    r2.close()
    t_update = best_median_ms(r.update, frames)
    t_draw = best_median_ms(lambda w: r.draw(), frames)
    from onmodel.viewer.view import write_png

    snap_path = Path(tempfile.mkdtemp(prefix="omb")) / "snap.png"

    def snapshot(w: np.ndarray) -> None:
        write_png(snap_path, r.render(w))

    t_snap = best_median_ms(snapshot, frames[:20])
    r.close()

    r3, pbr = pbr_msaa_frame(size, size)
    t_pbr = best_median_ms(pbr, frames[:20])
    r3.close()

    from onmodel.wire import CorrectedFrame

    frame = CorrectedFrame(source="bench", seq=1, raw=frames[10], corrected=frames[10], distance_raw=[0.1, 0.1],
                           distance_corrected=[0.05, 0.05]).to_bytes()
    t_cold = cold_snapshot_s(frame)

    print(f"rebuild meshes every frame (baseline): {t_rebuild:7.1f} ms/frame = {1000 / t_rebuild:5.1f} fps")
    print(f"in-place vertex buffers:               {t_inplace:7.1f} ms/frame = {1000 / t_inplace:5.1f} fps   "
          f"({t_rebuild / t_inplace:.2f}x the baseline's rate)")
    print(f"  of which evaluate+normals+light+upload {t_update:.1f} ms, draw+read-back {t_draw:.1f} ms")
    print(f"pyrender PBR shader + 4x MSAA (ref.):  {t_pbr:7.1f} ms/frame = {1000 / t_pbr:5.1f} fps   "
          f"(in-place flat path is {t_pbr / t_inplace:.2f}x faster)")
    print(f"snapshot latency, warm (render + PNG):  {t_snap:7.1f} ms")
    print(f"snapshot latency, cold `onmodel view --snapshot` process: {t_cold * 1000:7.0f} ms "
          f"({t_cold * 1000 / t_snap:.0f}x the warm one)")


if __name__ == "__main__":
    main()
