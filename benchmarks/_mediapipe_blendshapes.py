"""MediaPipe's own FaceLandmarker blendshapes on sequences of frames: the peer ``webcam_closed_loop.py`` compares the
webcam driver's estimate with.

Run by ``webcam_closed_loop.py --mediapipe PYTHON`` with the interpreter of a separate environment that has mediapipe
(it pulls the GUI build of OpenCV, which clashes with the project's headless one), so it imports nothing of onmodel.
Each ``.npy`` file holds one sequence of BGR frames (n, h, w, 3) uint8, played as a video (tracking across frames) by
a fresh landmarker. Prints one JSON object: ``{"mediapipe": version, "sequences": [[[52 floats in ARKit order] or
null per frame], ...]}`` (null: no face found; ``tongueOut``, which MediaPipe does not estimate, is 0).

    PYTHON benchmarks/_mediapipe_blendshapes.py TASK NAMES_JSON SEQ.npy [SEQ.npy ...]
"""

from __future__ import annotations

import argparse
import json

import cv2
import mediapipe as mp
import numpy as np
from mediapipe.tasks.python import BaseOptions
from mediapipe.tasks.python.vision import FaceLandmarker, FaceLandmarkerOptions, RunningMode


def sequence(task: str, frames: np.ndarray, names: list[str]) -> list[list[float] | None]:
    options = FaceLandmarkerOptions(base_options=BaseOptions(model_asset_path=task), running_mode=RunningMode.VIDEO,
                                    num_faces=1, output_face_blendshapes=True)
    out: list[list[float] | None] = []
    with FaceLandmarker.create_from_options(options) as landmarker:
        for i, bgr in enumerate(frames):
            image = mp.Image(image_format=mp.ImageFormat.SRGB, data=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            result = landmarker.detect_for_video(image, i * 33)
            if not result.face_blendshapes:
                out.append(None)
                continue
            scores = {c.category_name: float(c.score) for c in result.face_blendshapes[0]}
            out.append([scores.get(name, 0.0) for name in names])
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("task")
    parser.add_argument("names", help="JSON list of the 52 ARKit names, in order")
    parser.add_argument("sequences", nargs="+")
    args = parser.parse_args()
    names = json.loads(args.names)
    cv2.setNumThreads(1)
    result = [sequence(args.task, np.load(path), names) for path in args.sequences]
    print(json.dumps({"mediapipe": mp.__version__, "sequences": result}))


if __name__ == "__main__":
    main()
