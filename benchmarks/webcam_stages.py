"""Webcam FACS: milliseconds per frame by stage (capture, detect, landmarks, blendshapes, publish) at 640×480.

A video of the bundled astronaut photo drifting across a 640×480 frame stands in for the camera. It plays through
the real WebcamDriver (unpaced, so frames come as fast as the pipeline takes them) under the real driver host,
publishing to a real ZeroMQ SUB on ipc, pinned to one core with one OpenCV thread. ``publish`` is the host's own
time per frame (from a read's return to the next read: apply, encode, send). ``detect`` is amortised over the
frames, as tracking runs it only when the face is lost; its cost when it does run is printed apart.

Baseline, in the same run: the bare cv2 capture of the same video (VideoCapture.read alone), the floor for any
capture-to-publish pipeline. Target: >= 30 fps capture to publish on one core.

    python benchmarks/webcam_stages.py [--frames 300]
"""

from __future__ import annotations

import argparse
import os
import statistics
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
from onmodel.drivers.webcam.models import load_face_models  # noqa: E402

ASTRONAUT = Path(__file__).resolve().parents[1] / "tests" / "drivers" / "data" / "astronaut.png"
SIZE = (640, 480)
STAGES = ("capture", "detect", "landmarks", "blendshapes", "publish")


def make_video(path: Path, n: int) -> None:
    """The photo drifting to and fro across a grey 640×480 frame, MJPG at 30 fps."""
    photo = cv2.imread(str(ASTRONAUT), cv2.IMREAD_COLOR)
    if photo is None:
        raise SystemExit(f"cannot read {ASTRONAUT}")
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, SIZE)
    for i in range(n):
        frame = np.full((SIZE[1], SIZE[0], 3), 90, np.uint8)
        dx = 64 + int(40 * np.sin(i / 15))
        frame[:, dx:dx + 512] = photo[:SIZE[1], : SIZE[0] - dx]
        writer.write(frame)
    writer.release()


class TimedWebcam(WebcamDriver):
    """The real driver, noting each frame's stage times and when each read starts and returns."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        self.rows: list[dict[str, float]] = []
        self._returned: float | None = None

    def _read(self, timeout: float | None):  # noqa: ANN202 - as the base
        entered = time.perf_counter()
        if self._returned is not None and self.rows:
            self.rows[-1]["publish"] = entered - self._returned  # the host's work on the previous frame
        frame = super()._read(timeout)
        if frame is not None:
            t = self.tracker.times
            self.rows.append({"capture": self.capture_s, "detect": t.detect, "landmarks": t.landmarks,
                              "blendshapes": t.blendshapes, "total_read": time.perf_counter() - entered})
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


def run_pipeline(path: Path, endpoint: str) -> tuple[TimedWebcam, int, float]:
    """Play the video through the host to a SUB; returns the driver, frames received, wall seconds."""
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
    t0 = time.perf_counter()
    host.run(threading.Event())
    wall = time.perf_counter() - t0
    done.set()
    drainer.join()
    sub.close(linger=0)
    ctx.term()
    return driver, received, wall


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frames of video (default: %(default)s)")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core, as the target says
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "astronaut.avi"
        make_video(video, args.frames)
        baseline = bare_capture(video)
        driver, received, wall = run_pipeline(video, f"ipc://{tmp}/input.sock")
        detect_once = detector_cost(video)
    rows = driver.rows[1:-1]  # the first frame loads nothing but detects; the last has no publish time
    print(f"webcam FACS stages at {SIZE[0]}x{SIZE[1]}, one core, {len(driver.rows)} frames "
          f"({driver.tracker.times.detections} detector runs), {received} received by the SUB")
    print(f"{'stage':<12} {'median ms':>10} {'mean ms':>9}")
    total_median = 0.0
    for stage in STAGES:
        values = [r[stage] * 1e3 for r in rows]
        total_median += statistics.median(values)
        print(f"{stage:<12} {statistics.median(values):>10.2f} {statistics.mean(values):>9.2f}")
    per_frame = [(r["total_read"] + r["publish"]) * 1e3 for r in rows]
    median_frame = statistics.median(per_frame)
    print(f"{'frame':<12} {median_frame:>10.2f} {statistics.mean(per_frame):>9.2f}   (capture to publish)")
    print(f"detector when it runs: {detect_once * 1e3:.2f} ms median")
    fps, fps_wall = 1e3 / median_frame, len(driver.rows) / wall
    base_fps = 1 / baseline
    print(f"pipeline: {fps:.1f} fps (median frame), {fps_wall:.1f} fps over the whole run incl. model load")
    print(f"baseline bare cv2 capture of the same video: {baseline * 1e3:.2f} ms/frame = {base_fps:.0f} fps")
    print(f"ratio pipeline / bare capture time: {median_frame / (baseline * 1e3):.1f}x")
    print(f"target >= 30 fps capture to publish on one core: {'met' if fps >= 30 else 'NOT met'}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
