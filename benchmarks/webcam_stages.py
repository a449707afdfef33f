"""Webcam: milliseconds per frame by stage at 640×480 on one core, against MediaPipe's own FaceLandmarker.

Frames: the bundled astronaut photo drifting across a grey 640×480 frame, then the ICT head (rendered by the viewer)
turning through ±30° of yaw and pitch, written as an MJPG video that stands in for the camera. It plays through the
real WebcamDriver (unpaced, so frames come as fast as the pipeline takes them) under the real driver host,
publishing to a real ZeroMQ SUB on ipc, pinned to one core with one thread. Stages: ``capture`` (read + decode),
``detect`` (amortised: tracking runs the detector only when the face is lost; its cost when it runs is printed
apart), ``landmarks``, ``blendshapes``, ``pose`` (PnP, eyes, rest pose, One Euro), ``publish`` (the host's time per
frame: apply, encode, send). ``estimate`` is everything between capture and publish.

Baseline, in the same run: MediaPipe's FaceLandmarker (blendshapes and facial transformation matrix on) on the same
decoded frames, on the same core, run by ``_mediapipe_peer.py`` in the interpreter given by ``--mediapipe PYTHON``
(default: ``$ONMODEL_MEDIAPIPE_PYTHON``), a separate environment with mediapipe installed (it pulls the GUI build of
OpenCV, which clashes with the project's headless one). Ours and the peer take turns, ``--rounds`` times each, so a
shared machine's load falls on both alike; each of our rounds is divided by the mean of MediaPipe's rounds just
before and after it, and the figure is the median of those ratios. Without the peer,
only our stages are printed, with the bare cv2 capture of the same video as their baseline.

    python benchmarks/webcam_stages.py [--frames 200] [--rounds 4] [--mediapipe /tmp/mpvenv/bin/python]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import zmq  # noqa: E402

from onmodel.drivers.host import Host, HostConfig  # noqa: E402
from onmodel.drivers.webcam.detector import FaceDetector  # noqa: E402
from onmodel.drivers.webcam.driver import WebcamDriver  # noqa: E402
from onmodel.drivers.webcam.facelost import FaceState  # noqa: E402
from onmodel.drivers.webcam.models import DEFAULT_TASK, load_face_models  # noqa: E402
from onmodel.pose import quaternion_from_euler, rotation_matrix  # noqa: E402

ASTRONAUT = Path(__file__).resolve().parents[1] / "tests" / "drivers" / "webcam" / "data" / "astronaut.png"
PEER = Path(__file__).resolve().parent / "_mediapipe_peer.py"
SIZE = (640, 480)
STAGES = ("capture", "detect", "landmarks", "blendshapes", "pose", "estimate", "publish")


def photo_frames(n: int) -> list[np.ndarray]:
    """The photo drifting to and fro across a grey 640×480 frame."""
    photo = cv2.imread(str(ASTRONAUT), cv2.IMREAD_COLOR)
    if photo is None:
        raise SystemExit(f"cannot read {ASTRONAUT}")
    frames = []
    for i in range(n):
        frame = np.full((SIZE[1], SIZE[0], 3), 90, np.uint8)
        dx = 64 + int(40 * np.sin(i / 15))
        frame[:, dx:dx + 512] = photo[:SIZE[1], : SIZE[0] - dx]
        frames.append(frame)
    return frames


def rig_frames(n: int) -> list[np.ndarray]:
    """The ICT head turning through ±30° of yaw, then of pitch (empty when the renderer is unavailable here)."""
    try:
        from onmodel.viewer.render import Renderer

        renderer = Renderer(width=SIZE[0], height=SIZE[1])
    except Exception as err:  # no pyrender or EGL: the photo alone
        print(f"(ICT renders left out: {type(err).__name__}: {err})")
        return []
    neutral = np.zeros(52, np.float32)
    frames = []
    with renderer:
        for i in range(n):
            angle = math.radians(30) * math.sin(2 * math.pi * i / (n / 2))
            euler = (angle, 0.0, 0.0) if i < n // 2 else (0.0, angle, 0.0)
            rgb = renderer.render(neutral, rotation_matrix(quaternion_from_euler(*euler)))
            frames.append(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return frames


def write_video(path: Path, frames: list[np.ndarray]) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, SIZE)
    for frame in frames:
        writer.write(frame)
    writer.release()


class TimedWebcam(WebcamDriver):
    """The real driver, noting each frame's stage times and when each read starts and returns."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        self.rows: list[dict[str, float]] = []
        self._returned: float | None = None
        self._estimate_s = 0.0

    def _estimate(self, frame: np.ndarray) -> FaceState | None:
        t0 = time.perf_counter()
        face = super()._estimate(frame)
        self._estimate_s = time.perf_counter() - t0
        return face

    def _read(self, timeout: float | None):  # noqa: ANN202 - as the base
        entered = time.perf_counter()
        if self._returned is not None and self.rows:
            self.rows[-1]["publish"] = entered - self._returned  # the host's work on the previous frame
        frame = super()._read(timeout)
        if frame is not None:
            t = self.tracker.times
            self.rows.append({"capture": self.capture_s, "detect": t.detect, "landmarks": t.landmarks,
                              "blendshapes": t.blendshapes, "pose": self.pose_s, "estimate": self._estimate_s,
                              "total_read": time.perf_counter() - entered})
            self._returned = time.perf_counter()
        return frame


def bare_capture(path: Path) -> float:
    """Median seconds per frame of VideoCapture.read alone, over the whole video."""
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    times = []
    while True:
        t0 = time.perf_counter()
        ok, _ = cap.read()
        if not ok:
            break
        times.append(time.perf_counter() - t0)
    cap.release()
    return statistics.median(times)


def run_pipeline(path: Path, endpoint: str) -> tuple[TimedWebcam, int]:
    """Play the video through the host to a SUB; returns the driver and the frames received."""
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.bind(endpoint)
    received = 0
    done = threading.Event()

    def drain() -> None:  # the SUB must be serviced for the publisher to attach
        nonlocal received
        while not done.is_set() or sub.poll(200):
            if sub.poll(20):
                sub.recv()
                received += 1

    drainer = threading.Thread(target=drain)
    drainer.start()
    driver = TimedWebcam(str(path), pace=False)
    host = Host(driver, HostConfig(input_endpoint=endpoint, control_endpoint=None, source_id="bench-webcam"), ctx)
    host.run(threading.Event())
    done.set()
    drainer.join()
    sub.close(linger=0)
    ctx.term()
    return driver, received


def run_peer(python: str, video: Path, core: int) -> dict:
    """MediaPipe's FaceLandmarker on the video, in the other environment; its JSON line."""
    out = subprocess.run([python, str(PEER), str(video), str(DEFAULT_TASK), "--core", str(core)],
                         capture_output=True, text=True, timeout=600, check=False)
    if out.returncode != 0:
        raise SystemExit(f"the MediaPipe peer failed ({python}):\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def detector_cost(path: Path, runs: int = 50) -> float:
    """Median seconds of one detector run on a frame of the video."""
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    _, frame = cap.read()
    cap.release()
    detector = FaceDetector(load_face_models().detector)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        detector.detect(frame)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _listed(values: list[float]) -> str:
    return ", ".join(f"{v:.2f}" for v in values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200, help="frames of video, half photo, half rig "
                        "(default: %(default)s)")
    parser.add_argument("--rounds", type=int, default=4,
                        help="turns each for ours and the peer (default: %(default)s; 1 without the peer)")
    parser.add_argument("--mediapipe", default=os.environ.get("ONMODEL_MEDIAPIPE_PYTHON"), metavar="PYTHON",
                        help="a Python interpreter that can import mediapipe (default: $ONMODEL_MEDIAPIPE_PYTHON)")
    args = parser.parse_args()
    core = sorted(os.sched_getaffinity(0))[0] if hasattr(os, "sched_getaffinity") else 0
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})  # one core, as the target says
    cv2.setNumThreads(1)
    rig = rig_frames(args.frames // 2)
    frames = photo_frames(args.frames - len(rig)) + rig
    rows: list[dict[str, float]] = []
    peers: list[dict] = []
    per_round: list[tuple[float, float]] = []  # our estimate's and frame's medians, ms
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "faces.avi"
        write_video(video, frames)
        baseline = bare_capture(video)
        rounds = args.rounds if args.mediapipe else 1  # turns only matter against the peer
        for _ in range(rounds):
            driver, received = run_pipeline(video, f"ipc://{tmp}/input.sock")
            rows += driver.rows[1:-1]  # the first frame detects; the last has no publish time
            per_round.append((statistics.median(r["estimate"] for r in driver.rows[1:-1]) * 1e3,
                              statistics.median((r["total_read"] + r["publish"]) for r in driver.rows[1:-1]) * 1e3))
            if args.mediapipe:
                peers.append(run_peer(args.mediapipe, video, core))
        detect_once = detector_cost(video)
    print(f"webcam stages at {SIZE[0]}x{SIZE[1]}, one core, {len(frames)} frames ({len(frames) - len(rig)} photo, "
          f"{len(rig)} ICT rig) x {rounds} rounds; last round: {driver.tracker.times.detections} detector runs, "
          f"{received} frames received by the SUB")
    print(f"{'stage':<12} {'median ms':>10} {'mean ms':>9}")
    for stage in STAGES:
        values = [r[stage] * 1e3 for r in rows]
        print(f"{stage:<12} {statistics.median(values):>10.2f} {statistics.mean(values):>9.2f}")
    per_frame = [(r["total_read"] + r["publish"]) * 1e3 for r in rows]
    median_frame = statistics.median(per_frame)
    print(f"{'frame':<12} {median_frame:>10.2f} {statistics.mean(per_frame):>9.2f}   (capture to publish)")
    print(f"detector when it runs: {detect_once * 1e3:.2f} ms median")
    print(f"bare cv2 capture of the same video: {baseline * 1e3:.2f} ms/frame; pipeline / capture: "
          f"{median_frame / (baseline * 1e3):.1f}x")
    pose_ms = statistics.median(r["pose"] for r in rows) * 1e3
    print(f"pose: {pose_ms:.3f} ms a frame (target <= 1 ms: {'met' if pose_ms <= 1 else 'NOT met'})")
    if not peers:
        print("MediaPipe peer not run (give --mediapipe PYTHON or set ONMODEL_MEDIAPIPE_PYTHON)")
        return
    theirs = [p["median_ms"] for p in peers]
    print(f"MediaPipe {peers[0]['mediapipe']} FaceLandmarker (blendshapes + transformation matrix), same frames, "
          f"same core: {statistics.median(theirs):.2f} ms median a frame (rounds: {_listed(theirs)}; faces found in "
          f"{peers[0]['faces']}/{peers[0]['frames']} frames)")
    # Each of our rounds against the peer's rounds on either side of it (the load drifts), as a ratio.
    beside = [statistics.mean(theirs[max(i - 1, 0):i + 1]) for i in range(len(theirs))]
    estimate = [ours[0] / peer for ours, peer in zip(per_round, beside, strict=True)]
    frame = [ours[1] / peer for ours, peer in zip(per_round, beside, strict=True)]
    met = "met" if statistics.median(estimate) <= 1.0 else "NOT met"
    print(f"ours / MediaPipe, estimate with pose (decoded frame in, weights and pose out, as MediaPipe's call): "
          f"{statistics.median(estimate):.2f}x (rounds: {_listed(estimate)}; target <= 1.0x: {met})")
    print(f"ours / MediaPipe, capture to publish (ours also decodes the frame and publishes it): "
          f"{statistics.median(frame):.2f}x (rounds: {_listed(frame)})")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
