"""Load MediaPipe's face landmarker models (the shipped ``face_landmarker.task`` zip) into LiteRT's interpreter.

The bundle holds three TFLite models: ``face_detector.tflite`` (BlazeFace short range), ``face_landmarks_detector
.tflite`` (478 landmarks) and ``face_blendshapes.tflite`` (52 scores), and the face geometry pipeline's metadata
(:mod:`~onmodel.drivers.webcam.geometry`). They run in LiteRT (``ai-edge-litert``, Google's TensorFlow Lite runtime
with its XNNPACK CPU kernels: the engine MediaPipe itself runs them on), read from memory, so nothing is unpacked to
disk and the mediapipe package is not needed. OpenCV's DNN module also reads these files and agrees with MediaPipe,
but ran them 1.75× (landmarks) to 6.5× (blendshapes) slower on one core here.
"""

from __future__ import annotations

import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from ai_edge_litert.interpreter import Interpreter

from onmodel.drivers.webcam.geometry import CanonicalFace, parse_geometry
from onmodel.errors import BundleError

log = logging.getLogger(__name__)

#: The bundle shipped with the package (Apache-2.0, see LICENSE and SOURCE.md beside this file).
DEFAULT_TASK = Path(__file__).resolve().parent / "face_landmarker.task"

DETECTOR_MEMBER = "face_detector.tflite"
LANDMARKS_MEMBER = "face_landmarks_detector.tflite"
BLENDSHAPES_MEMBER = "face_blendshapes.tflite"


GEOMETRY_MEMBER = "geometry_pipeline_metadata_landmarks.binarypb"
_MEMBERS = (DETECTOR_MEMBER, LANDMARKS_MEMBER, BLENDSHAPES_MEMBER, GEOMETRY_MEMBER)


class TfliteModel:
    """One network in a LiteRT interpreter: write the input into :meth:`input`, :meth:`run`, read :meth:`output`."""

    def __init__(self, data: bytes, *, threads: int = 1) -> None:
        self._interpreter = Interpreter(model_content=data, num_threads=threads)
        self._interpreter.allocate_tensors()
        (inp,) = self._interpreter.get_input_details()
        self.input_shape: tuple[int, ...] = tuple(int(n) for n in inp["shape"])
        self._input = self._interpreter.tensor(inp["index"])
        self._outputs = {d["name"]: d["index"] for d in self._interpreter.get_output_details()}

    def input(self) -> np.ndarray:
        """The input tensor itself (float32, ``input_shape``), to fill in place: no copy on the way in. A fresh view
        each call, as LiteRT asks (a view must not be held across :meth:`run`)."""
        return self._input()

    def set_image(self, bgr: np.ndarray, scale: float, offset: float = 0.0) -> None:
        """Fill a (1, h, w, 3) input with an (h, w, 3) BGR uint8 image as RGB floats ``value · scale + offset``."""
        x = self.input()[0]
        x[...] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)  # OpenCV's swap and a contiguous cast: 4x numpy's on a view
        x *= scale
        if offset:
            x += offset

    def run(self) -> None:
        self._interpreter.invoke()

    def output(self, name: str) -> np.ndarray:
        """A copy of the named output of the last :meth:`run`."""
        return self._interpreter.get_tensor(self._outputs[name])


@dataclass
class FaceModels:
    """The three networks of the bundle and the canonical face geometry."""

    detector: TfliteModel
    landmarks: TfliteModel
    blendshapes: TfliteModel
    geometry: CanonicalFace


def load_face_models(task: str | Path = DEFAULT_TASK, *, threads: int = 1) -> FaceModels:
    """Read the bundle at ``task``, each network on ``threads`` CPU threads; BundleError naming the file (and member)
    when it is missing or unreadable."""
    path = Path(task)
    try:
        with zipfile.ZipFile(path) as bundle:
            members = {name: bundle.read(name) for name in _MEMBERS}
    except FileNotFoundError as err:
        raise BundleError(f"{path}: face landmarker bundle not found") from err
    except KeyError as err:
        raise BundleError(f"{path}: not a face landmarker bundle (missing {err.args[0]})") from err
    except (zipfile.BadZipFile, OSError) as err:
        raise BundleError(f"{path}: cannot read face landmarker bundle: {err}") from err
    nets = {}
    for name in (DETECTOR_MEMBER, LANDMARKS_MEMBER, BLENDSHAPES_MEMBER):
        try:
            nets[name] = TfliteModel(members[name], threads=threads)
        except (ValueError, RuntimeError) as err:
            raise BundleError(f"{path} [{name}]: LiteRT cannot load the model: {err}") from err
    try:
        geometry = parse_geometry(members[GEOMETRY_MEMBER])
    except (ValueError, IndexError) as err:
        raise BundleError(f"{path} [{GEOMETRY_MEMBER}]: {err}") from err
    log.debug("loaded face models from %s", path)
    return FaceModels(detector=nets[DETECTOR_MEMBER], landmarks=nets[LANDMARKS_MEMBER],
                      blendshapes=nets[BLENDSHAPES_MEMBER], geometry=geometry)
