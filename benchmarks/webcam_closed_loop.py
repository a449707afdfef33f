"""Webcam closed loop, judged against truth: error of the webcam estimate to the true weights, raw and corrected by the
manifold, per channel group, next to MediaPipe's own blendshapes.

Frames the model never saw (by default the held-out blocks its manifest lists, ``--take`` for another take) are
rendered on the ICT rig with their weights (the viewer's renderer), frontal and turned (``--yaw`` degrees), and run
through the webcam driver's estimator (``FaceTracker``, tracking frame to frame as on a video). The estimate is
neutral-calibrated on a render of the neutral face, as a user calibrates before a session, then corrected as the
daemon corrects the webcam: an estimated face (``set_channels`` all False). MediaPipe's FaceLandmarker, run on the same
frames by ``_mediapipe_blendshapes.py`` in the interpreter given by ``--mediapipe PYTHON`` (default:
``$ONMODEL_MEDIAPIPE_PYTHON``; a separate environment, as mediapipe's OpenCV clashes with ours), is calibrated the same
way and is the baseline column.

Error: mean absolute difference to the true weights over frames and the group's channels (gaze passes through the
manifold and tongueOut is not estimated: both left out). Targets: corrected <= 0.8 x raw overall, no group worse.

    python benchmarks/webcam_closed_loop.py [--frames 150] [--yaw 25] [--take FILE.csv] [--mediapipe PYTHON]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from onmodel.drivers.webcam.calibration import NeutralCalibration  # noqa: E402
from onmodel.drivers.webcam.models import DEFAULT_TASK, load_face_models  # noqa: E402
from onmodel.drivers.webcam.tracker import FaceTracker  # noqa: E402
from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.pose import quaternion_from_euler, rotation_matrix  # noqa: E402
from onmodel.projector.manifold import Manifold  # noqa: E402
from onmodel.schema import ARKIT_NAMES, INDEX, N_CHANNELS  # noqa: E402
from onmodel.takes import read_take  # noqa: E402

PEER = Path(__file__).resolve().parent / "_mediapipe_blendshapes.py"
#: Channel groups by what they move; gaze and tongueOut are not judged (see the module docstring).
GROUPS: dict[str, tuple[str, ...]] = {
    "brows": ("browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight"),
    "eyes": ("eyeBlinkLeft", "eyeBlinkRight", "eyeSquintLeft", "eyeSquintRight", "eyeWideLeft", "eyeWideRight"),
    "cheeks, nose": ("cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight"),
    "jaw": ("jawForward", "jawLeft", "jawRight", "jawOpen"),
    "smile": ("mouthSmileLeft", "mouthSmileRight", "mouthDimpleLeft", "mouthDimpleRight"),
    "frown, stretch, press": ("mouthFrownLeft", "mouthFrownRight", "mouthStretchLeft", "mouthStretchRight",
                              "mouthPressLeft", "mouthPressRight"),
    "upper mouth": ("mouthUpperUpLeft", "mouthUpperUpRight", "mouthRollUpper", "mouthShrugUpper"),
    "lower mouth": ("mouthLowerDownLeft", "mouthLowerDownRight", "mouthRollLower", "mouthShrugLower"),
    "lips": ("mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight"),
}
JUDGED = np.array([INDEX[n] for names in GROUPS.values() for n in names])


def unseen_frames(manifold: Manifold, take: str | None, n: int) -> tuple[np.ndarray, str]:
    """``n`` frames, evenly spread, of ``take`` or of the model's held-out blocks; and where they came from."""
    if take is not None:
        weights = read_take(take).weights
        where = Path(take).name
    else:
        blocks = manifold.manifest["training"]["holdout"]
        takes = {path.name: read_take(path).weights for path in bundled_takes()}
        weights = np.concatenate([takes[b["file"]][b["start"]:b["stop"]] for b in blocks])
        where = f"{len(blocks)} held-out blocks of {', '.join(sorted({b['file'] for b in blocks}))}"
    pick = np.linspace(0, len(weights) - 1, min(n, len(weights))).round().astype(int)
    return np.clip(weights[pick], 0.0, 1.0).astype(np.float32), where


def render(renderer: object, weights: np.ndarray, yaw_deg: float) -> np.ndarray:
    """BGR renders (n, h, w, 3) of ``weights`` (n, 52), the head turned by ``yaw_deg``."""
    turn = rotation_matrix(quaternion_from_euler(np.radians(yaw_deg), 0.0, 0.0)) if yaw_deg else None
    return np.stack([cv2.cvtColor(renderer.render(w, turn), cv2.COLOR_RGB2BGR) for w in weights])  # type: ignore[attr-defined]


def estimate(tracker: FaceTracker, frames: np.ndarray) -> np.ndarray:
    """The tracker's weights per frame, played as one video (NaN rows where it found no face)."""
    tracker.reset()
    out = np.full((len(frames), N_CHANNELS), np.nan, np.float32)
    for i, frame in enumerate(frames):
        face = tracker.process(frame)
        if face is not None:
            out[i] = face.weights
    return out


def mediapipe(python: str, sequences: list[np.ndarray]) -> tuple[str, list[np.ndarray]]:
    """MediaPipe's blendshapes for each sequence, from the peer process (NaN rows where it found no face)."""
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for k, frames in enumerate(sequences):
            paths.append(str(Path(tmp) / f"seq{k}.npy"))
            np.save(paths[-1], frames)
        run = subprocess.run([python, str(PEER), str(DEFAULT_TASK), json.dumps(ARKIT_NAMES), *paths],
                             capture_output=True, text=True, check=True)
    result = json.loads(run.stdout.strip().splitlines()[-1])
    return result["mediapipe"], [np.array([row if row is not None else [np.nan] * N_CHANNELS for row in seq],
                                          np.float32) for seq in result["sequences"]]


def group_errors(estimate: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Mean absolute error per group and overall, over frames where a face was found."""
    found = ~np.isnan(estimate).any(axis=1)
    err = np.abs(estimate[found] - truth[found])
    out = {name: float(err[:, [INDEX[n] for n in names]].mean()) for name, names in GROUPS.items()}
    out["overall"] = float(err[:, JUDGED].mean())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150, help="frames per view (default: 150)")
    parser.add_argument("--yaw", type=float, default=25.0, help="the turned view's head yaw in degrees (default: 25)")
    parser.add_argument("--take", help="a take the model never saw (default: the model's held-out blocks)")
    parser.add_argument("--model", help="model bundle (default: the bundled one)")
    parser.add_argument("--size", default="640x480", help="render size WxH (default: 640x480)")
    parser.add_argument("--mediapipe", default=os.environ.get("ONMODEL_MEDIAPIPE_PYTHON"), metavar="PYTHON",
                        help="a Python interpreter that can import mediapipe (default: $ONMODEL_MEDIAPIPE_PYTHON)")
    args = parser.parse_args()
    from onmodel.viewer.render import Renderer

    t0 = time.monotonic()
    manifold = Manifold.load(args.model)
    truth, where = unseen_frames(manifold, args.take, args.frames)
    width, height = (int(v) for v in args.size.split("x"))
    renderer = Renderer(width=width, height=height)
    views = {"frontal": 0.0, f"turned {args.yaw:g} deg": args.yaw}
    neutral = render(renderer, np.zeros((5, N_CHANNELS), np.float32), 0.0)
    renders = {view: render(renderer, truth, yaw) for view, yaw in views.items()}
    renderer.close()
    tracker = FaceTracker(load_face_models())
    calibration = NeutralCalibration.from_frames(estimate(tracker, neutral)[1:])  # the tracked passes
    estimated = {view: estimate(tracker, frames) for view, frames in renders.items()}
    peer_version, peer = None, {}
    if args.mediapipe:
        peer_version, seqs = mediapipe(args.mediapipe, [neutral, *renders.values()])
        peer_calibration = NeutralCalibration.from_frames(seqs[0][1:])
        peer = {view: np.array([peer_calibration.apply(r) if not np.isnan(r).any() else r for r in seq])
                for view, seq in zip(renders, seqs[1:], strict=True)}
    print(f"{len(truth)} frames ({where}) rendered on the ICT rig at {width}x{height}, views: {', '.join(views)}; "
          f"model {manifold.version}; {time.monotonic() - t0:.0f} s")
    hurt_by_channel = np.zeros(N_CHANNELS)
    all_raw, all_corr, all_truth, all_peer = [], [], [], []
    for view in views:
        raw = np.array([calibration.apply(r) if not np.isnan(r).any() else r for r in estimated[view]])
        found = ~np.isnan(raw).any(axis=1)
        corrected = raw.copy()
        corrected[found] = manifold.project(raw[found], set_channels=np.zeros(N_CHANNELS, bool))
        all_raw.append(raw), all_corr.append(corrected), all_truth.append(truth)
        if peer:
            all_peer.append(peer[view])
        _table(view, truth, raw, corrected, peer.get(view), int(found.sum()))
        e_raw = np.abs(raw[found] - truth[found])
        e_corr = np.abs(corrected[found] - truth[found])
        hurt_by_channel += (e_corr - e_raw).mean(axis=0) / len(views)
    raw, corrected, both = np.concatenate(all_raw), np.concatenate(all_corr), np.concatenate(all_truth)
    summary = _table("both views", both, raw, corrected, np.concatenate(all_peer) if all_peer else None,
                     int((~np.isnan(raw).any(axis=1)).sum()))
    found = ~np.isnan(raw).any(axis=1)
    per_frame = (np.abs(corrected[found] - both[found])[:, JUDGED].mean(axis=1)
                 - np.abs(raw[found] - both[found])[:, JUDGED].mean(axis=1))
    print(f"the correction helps on {(per_frame < 0).sum()} frames, hurts on {(per_frame > 0).sum()}")
    worst = [i for i in np.argsort(-hurt_by_channel) if i in set(JUDGED.tolist()) and hurt_by_channel[i] > 0.005][:8]
    print("channels the correction hurts most (mean |error| added): "
          + (", ".join(f"{ARKIT_NAMES[i]} +{hurt_by_channel[i]:.3f}" for i in worst) or "none over 0.005"))
    if peer_version:
        print(f"MediaPipe {peer_version} FaceLandmarker blendshapes, same frames, calibrated the same way")
    else:
        print("MediaPipe peer not run (give --mediapipe PYTHON or set ONMODEL_MEDIAPIPE_PYTHON)")
    worse = [g for g in GROUPS if summary[g][1] > summary[g][0]]
    ratio = summary["overall"][1] / summary["overall"][0]
    print(f"target: corrected <= 0.8 x raw overall ({ratio:.2f}x: {'met' if ratio <= 0.8 else 'NOT met'}), no group "
          f"worse ({'met' if not worse else 'NOT met: ' + ', '.join(worse)})")


def _table(view: str, truth: np.ndarray, raw: np.ndarray, corrected: np.ndarray, peer: np.ndarray | None,
           found: int) -> dict[str, tuple[float, float]]:
    e_raw, e_corr = group_errors(raw, truth), group_errors(corrected, truth)
    e_peer = group_errors(peer, truth) if peer is not None else None
    print(f"\n{view} ({found}/{len(truth)} frames with a face): mean |error| to the true weights")
    print(f"  {'group':<22} {'raw':>7} {'corrected':>10} {'ratio':>6} {'MediaPipe':>10}")
    for name in [*GROUPS, "overall"]:
        mp_cell = f"{e_peer[name]:10.3f}" if e_peer is not None else f"{'-':>10}"
        print(f"  {name:<22} {e_raw[name]:7.3f} {e_corr[name]:10.3f} {e_corr[name] / e_raw[name]:6.2f} {mp_cell}")
    return {name: (e_raw[name], e_corr[name]) for name in [*GROUPS, "overall"]}


if __name__ == "__main__":
    main()
