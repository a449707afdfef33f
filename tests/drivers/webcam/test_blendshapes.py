"""The blendshape model in LiteRT reproduces MediaPipe's scores; the name map onto ARKit's 52."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.drivers.webcam.blendshapes import LANDMARK_SUBSET, BlendshapeModel, to_arkit
from onmodel.drivers.webcam.detector import FaceDetector
from onmodel.drivers.webcam.landmarks import LandmarkModel
from onmodel.drivers.webcam.models import load_face_models
from onmodel.errors import BundleError
from onmodel.schema import ARKIT_NAMES, INDEX, MEDIAPIPE_NAMES
from tests.drivers.webcam.helpers import VARIANTS, astronaut, reference, reference_landmarks_px


@pytest.fixture(scope="module")
def models():
    return load_face_models()


def _reference_scores(variant: str) -> np.ndarray:
    table = reference()["variants"][variant]["blendshapes"]
    return np.array([table[name] for name in MEDIAPIPE_NAMES])


def test_subset_is_146_distinct_mesh_points():
    assert len(LANDMARK_SUBSET) == 146 == len(set(LANDMARK_SUBSET))
    assert list(LANDMARK_SUBSET) == sorted(LANDMARK_SUBSET) and LANDMARK_SUBSET[-1] == 477


def test_reference_names_are_mediapipes_order():
    assert list(reference()["variants"]["upright"]["blendshapes"]) == list(MEDIAPIPE_NAMES)


def test_to_arkit_moves_every_score_to_its_name():
    scores = np.arange(52, dtype=np.float32) / 100
    out = to_arkit(scores)
    assert out.shape == (52,) and out.dtype == np.float32
    for i, name in enumerate(MEDIAPIPE_NAMES[1:], start=1):
        assert out[INDEX[name]] == scores[i]
    assert out[INDEX["tongueOut"]] == 0
    assert set(MEDIAPIPE_NAMES[1:]) | {"tongueOut"} == set(ARKIT_NAMES)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_model_reproduces_mediapipe_from_its_own_landmarks(models, variant):
    scores = BlendshapeModel(models.blendshapes).run(reference_landmarks_px(variant))
    np.testing.assert_allclose(scores, _reference_scores(variant), atol=1e-4)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_whole_pipeline_matches_mediapipe_on_the_photo(models, variant):
    image = astronaut(variant)
    mesh = LandmarkModel(models.landmarks).run(image, FaceDetector(models.detector).detect(image)[0].roi())
    scores = BlendshapeModel(models.blendshapes).run(mesh.points)
    np.testing.assert_allclose(scores, _reference_scores(variant), atol=0.02)
    w = to_arkit(scores)
    # She smiles: both corners high, well above the blinks.
    for side in ("Left", "Right"):
        assert w[INDEX[f"mouthSmile{side}"]] > 0.7
        assert w[INDEX[f"mouthSmile{side}"]] > w[INDEX[f"eyeBlink{side}"]] + 0.5


def test_missing_or_broken_bundle_is_a_bundle_error(tmp_path):
    with pytest.raises(BundleError, match="not found"):
        load_face_models(tmp_path / "absent.task")
    bad = tmp_path / "bad.task"
    bad.write_bytes(b"not a zip")
    with pytest.raises(BundleError, match="bad.task"):
        load_face_models(bad)
