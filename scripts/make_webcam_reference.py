"""Write MediaPipe's own face landmarker output for the FACS test images (a development script, not run by tests).

The webcam driver runs MediaPipe's models in LiteRT (ai-edge-litert); its tests compare against what MediaPipe's
runtime says for the same images. mediapipe pulls the GUI build of OpenCV, which clashes with the project's headless
one, so run this from a scratch virtual environment outside the repository::

    python3 -m venv /tmp/mpvenv && /tmp/mpvenv/bin/pip install mediapipe
    /tmp/mpvenv/bin/python scripts/make_webcam_reference.py

It writes ``tests/drivers/webcam/data/astronaut_reference.json``: for each variant of the astronaut photo (upright, and
rotated in the image plane so the tracker's rotation handling is exercised), the 478 normalised landmarks and the
52 blendshape scores in MediaPipe's order.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
from pathlib import Path

import cv2
import mediapipe as mp
import numpy as np
from mediapipe.tasks.python import BaseOptions
from mediapipe.tasks.python.vision import FaceLandmarker, FaceLandmarkerOptions, RunningMode

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "drivers" / "webcam" / "data"
MODEL = ROOT / "drivers" / "webcam" / "models" / "face_landmarker.task"
sys.path.insert(0, str(ROOT))
from tests.drivers.webcam.helpers import VARIANTS, rotated  # noqa: E402 - the tests' own image variants


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image", type=Path, default=DATA / "astronaut.png")
    parser.add_argument("--out", type=Path, default=DATA / "astronaut_reference.json")
    args = parser.parse_args()

    bgr = cv2.imread(str(args.image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"cannot read {args.image}")
    options = FaceLandmarkerOptions(base_options=BaseOptions(model_asset_path=str(MODEL)),
                                    running_mode=RunningMode.IMAGE, num_faces=1,
                                    output_face_blendshapes=True)
    variants = {}
    with FaceLandmarker.create_from_options(options) as landmarker:
        for name, degrees in VARIANTS.items():
            rgb = cv2.cvtColor(rotated(bgr, degrees), cv2.COLOR_BGR2RGB)
            result = landmarker.detect(mp.Image(image_format=mp.ImageFormat.SRGB, data=np.ascontiguousarray(rgb)))
            if not result.face_landmarks:
                raise SystemExit(f"MediaPipe found no face in variant {name}")
            variants[name] = {
                "rotation_degrees": degrees,
                "landmarks": [[round(c, 6) for c in (p.x, p.y, p.z)] for p in result.face_landmarks[0]],
                "blendshapes": {c.category_name: c.score for c in result.face_blendshapes[0]},
            }
    payload = {
        "generator": "scripts/make_webcam_reference.py",
        "mediapipe_version": mp.__version__,
        "image": args.image.name,
        "image_sha256": hashlib.sha256(args.image.read_bytes()).hexdigest(),
        "image_size": [bgr.shape[1], bgr.shape[0]],
        "variants": variants,
    }
    # One landmark per line: diffable without 1,434 lines per variant.
    text = re.sub(r"\[\s+([^\[\]\s,]+),\s+([^\[\]\s,]+),\s+([^\[\]\s,]+)\s+\]", r"[\1, \2, \3]",
                  json.dumps(payload, indent=1))
    args.out.write_text(text + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
