"""Per-user neutral calibration: rest values from neutral frames, rescaling, the JSON file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from onmodel.drivers.webcam.calibration import NeutralCalibration
from onmodel.errors import InputFormatError
from onmodel.schema import INDEX, N_CHANNELS


def test_rest_is_the_median_of_neutral_frames():
    frames = np.zeros((5, N_CHANNELS), np.float32)
    frames[:, INDEX["mouthSmileLeft"]] = [0.2, 0.2, 0.2, 0.9, 0.2]  # one stray frame does not move it
    cal = NeutralCalibration.from_frames(frames)
    assert cal.rest[INDEX["mouthSmileLeft"]] == pytest.approx(0.2)


def test_rescale_maps_rest_to_zero_and_keeps_full_scale():
    rest = np.zeros(N_CHANNELS, np.float32)
    rest[INDEX["eyeSquintLeft"]] = 0.3
    rest[INDEX["jawOpen"]] = 0.95  # too high to rescale: left alone
    cal = NeutralCalibration(rest)
    w = np.zeros(N_CHANNELS, np.float32)
    i, j = INDEX["eyeSquintLeft"], INDEX["jawOpen"]
    for value, expected in [(0.3, 0.0), (0.1, 0.0), (0.65, 0.5), (1.0, 1.0)]:
        w[i] = value
        assert cal.apply(w)[i] == pytest.approx(expected)
    w[j] = 0.5
    assert cal.apply(w)[j] == pytest.approx(0.5)
    assert NeutralCalibration().apply(w).tolist() == w.tolist()


def test_save_and_load_round_trip(tmp_path):
    rest = np.linspace(0, 0.5, N_CHANNELS).astype(np.float32)
    path = tmp_path / "neutral.json"
    NeutralCalibration(rest).save(path)
    np.testing.assert_allclose(NeutralCalibration.load(path).rest, rest, atol=1e-6)


@pytest.mark.parametrize("content, where", [
    ("{not json", "neutral.json:1:"),
    ('{"rest": []}', "[rest]"),
    ('{"rest": {"jawOpn": 0.1}}', "[rest.jawOpn]"),
    ('{"rest": {"jawOpen": 1.5}}', "[rest.jawOpen]"),
    ('{"rest": {"jawOpen": true}}', "[rest.jawOpen]"),
])
def test_malformed_file_names_file_and_field(tmp_path, content, where):
    path = tmp_path / "neutral.json"
    path.write_text(content)
    with pytest.raises(InputFormatError) as err:
        NeutralCalibration.load(path)
    assert str(path) in str(err.value) and where in str(err.value)


def test_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputFormatError, match="cannot read"):
        NeutralCalibration.load(tmp_path / "absent.json")


def test_partial_file_rests_other_channels_at_zero(tmp_path):
    path = tmp_path / "neutral.json"
    path.write_text(json.dumps({"rest": {"jawOpen": 0.2}}))
    rest = NeutralCalibration.load(path).rest
    assert rest[INDEX["jawOpen"]] == pytest.approx(0.2) and rest.sum() == pytest.approx(0.2)
