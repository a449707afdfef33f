"""Load MediaPipe's face landmarker models (the shipped ``face_landmarker.task`` zip) into OpenCV's DNN module.

The bundle holds three TFLite models: ``face_detector.tflite`` (BlazeFace short range), ``face_landmarks_detector
.tflite`` (478 landmarks) and ``face_blendshapes.tflite`` (52 scores). OpenCV 5 reads TFLite flatbuffers from memory,
so nothing is unpacked to disk and the mediapipe package is not needed at run time.
"""

from __future__ import annotations

import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from onmodel.errors import BundleError

log = logging.getLogger(__name__)

#: The bundle shipped with the package (Apache-2.0, see LICENSE and SOURCE.md beside this file).
DEFAULT_TASK = Path(__file__).resolve().parent / "face_landmarker.task"

DETECTOR_MEMBER = "face_detector.tflite"
LANDMARKS_MEMBER = "face_landmarks_detector.tflite"
BLENDSHAPES_MEMBER = "face_blendshapes.tflite"


@dataclass
class FaceModels:
    """The three networks of the bundle, ready for ``setInput``/``forward``."""

    detector: cv2.dnn.Net
    landmarks: cv2.dnn.Net
    blendshapes: cv2.dnn.Net


def load_face_models(task: str | Path = DEFAULT_TASK) -> FaceModels:
    """Read the bundle at ``task``; BundleError naming the file (and member) when it is missing or unreadable."""
    path = Path(task)
    try:
        with zipfile.ZipFile(path) as bundle:
            members = {name: bundle.read(name) for name in (DETECTOR_MEMBER, LANDMARKS_MEMBER, BLENDSHAPES_MEMBER)}
    except FileNotFoundError as err:
        raise BundleError(f"{path}: face landmarker bundle not found") from err
    except KeyError as err:
        raise BundleError(f"{path}: not a face landmarker bundle (missing {err.args[0]})") from err
    except (zipfile.BadZipFile, OSError) as err:
        raise BundleError(f"{path}: cannot read face landmarker bundle: {err}") from err
    nets = {}
    for name, data in members.items():
        try:
            nets[name] = cv2.dnn.readNetFromTFLite(np.frombuffer(data, np.uint8))
        except cv2.error as err:
            raise BundleError(f"{path} [{name}]: OpenCV cannot load the model: {err}") from err
    log.debug("loaded face models from %s", path)
    return FaceModels(detector=nets[DETECTOR_MEMBER], landmarks=nets[LANDMARKS_MEMBER],
                      blendshapes=nets[BLENDSHAPES_MEMBER])
