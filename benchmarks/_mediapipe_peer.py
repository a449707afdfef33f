"""MediaPipe's own FaceLandmarker on a video's frames: the peer that ``webcam_stages.py`` measures the driver against.

Run by ``webcam_stages.py --mediapipe PYTHON`` with the interpreter of a separate environment that has mediapipe
(mediapipe pulls the GUI build of OpenCV, which clashes with the project's headless one), so it imports nothing of
onmodel. The frames are decoded first; each timed step is what a user of MediaPipe pays per frame from a BGR
capture: the colour conversion, the mp.Image, ``detect_for_video`` with blendshapes and the facial transformation
matrix (the pose the driver estimates too) on, one face. Pinned to one core. Prints one JSON line.

    PYTHON benchmarks/_mediapipe_peer.py VIDEO TASK [--core N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import cv2
import mediapipe as mp
from mediapipe.tasks.python import BaseOptions
from mediapipe.tasks.python.vision import FaceLandmarker, FaceLandmarkerOptions, RunningMode


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("video")
    parser.add_argument("task")
    parser.add_argument("--core", type=int, default=None, help="the core to pin to (default: the first allowed)")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.core if args.core is not None else sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    cap = cv2.VideoCapture(args.video)
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    options = FaceLandmarkerOptions(base_options=BaseOptions(model_asset_path=args.task),
                                    running_mode=RunningMode.VIDEO, num_faces=1, output_face_blendshapes=True,
                                    output_facial_transformation_matrixes=True)
    times, faces = [], 0
    with FaceLandmarker.create_from_options(options) as landmarker:
        for i, frame in enumerate(frames):
            t0 = time.perf_counter()
            image = mp.Image(image_format=mp.ImageFormat.SRGB, data=cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
            result = landmarker.detect_for_video(image, int(i * 1000 / 30))
            times.append(time.perf_counter() - t0)
            faces += bool(result.face_landmarks)
    steady = times[1:]  # the first frame sets the graph up
    print(json.dumps({"mediapipe": mp.__version__, "frames": len(frames), "faces": faces,
                      "median_ms": statistics.median(steady) * 1e3, "mean_ms": statistics.mean(steady) * 1e3}))


if __name__ == "__main__":
    main()
