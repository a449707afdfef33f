"""Does the manifold keep what the user meant? Lone channels and named extreme faces, projected as a device sends them.

* Intent: every projected channel alone (everything else 0) at its corpus 90th-percentile level among the frames
  where it is active, as a slider, fader or gamepad axis sends it: the share of the value the projection keeps, and
  whether the completed face is natural.
* Extremes: named faces (both blinks, a wink, the jaw, the brows, the tongue, the webcam's smiling astronaut) with the
  channels that must survive.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from onmodel.schema import ARKIT_NAMES, INDEX, N_CHANNELS

#: The upright astronaut photo (scikit-image's, NASA, public domain) through the webcam driver's MediaPipe
#: blendshapes, rounded to 4 digits (channels below 0.0005 left out): a real smiling face from a camera.
ASTRONAUT_SMILE = {
    "browDownLeft": 0.0281, "browDownRight": 0.0337, "browInnerUp": 0.022, "browOuterUpLeft": 0.1182,
    "browOuterUpRight": 0.0983, "cheekPuff": 0.0006, "eyeBlinkLeft": 0.0402, "eyeBlinkRight": 0.0267,
    "eyeLookDownLeft": 0.1462, "eyeLookDownRight": 0.1376, "eyeLookInLeft": 0.0609, "eyeLookInRight": 0.0645,
    "eyeLookOutLeft": 0.0644, "eyeLookOutRight": 0.0641, "eyeLookUpLeft": 0.0748, "eyeLookUpRight": 0.0723,
    "eyeSquintLeft": 0.3497, "eyeSquintRight": 0.2708, "eyeWideLeft": 0.0213, "eyeWideRight": 0.0414,
    "jawForward": 0.0012, "jawLeft": 0.0006, "jawOpen": 0.0128, "mouthClose": 0.0005, "mouthDimpleLeft": 0.027,
    "mouthDimpleRight": 0.0214, "mouthFunnel": 0.0044, "mouthLeft": 0.0023, "mouthLowerDownLeft": 0.0606,
    "mouthLowerDownRight": 0.1392, "mouthPressLeft": 0.1056, "mouthPressRight": 0.1754, "mouthPucker": 0.0029,
    "mouthRollLower": 0.0041, "mouthRollUpper": 0.0309, "mouthShrugLower": 0.0045, "mouthShrugUpper": 0.0234,
    "mouthSmileLeft": 0.8992, "mouthSmileRight": 0.9043, "mouthStretchLeft": 0.007, "mouthStretchRight": 0.0241,
    "mouthUpperUpLeft": 0.4681, "mouthUpperUpRight": 0.4741,
}


@dataclass(frozen=True)
class Extreme:
    """A named input face and the channels whose output it reports; ``keep`` are those that must survive."""

    name: str
    face: Mapping[str, float]
    report: tuple[str, ...]


EXTREMES = (
    Extreme("both blinks", {"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0}, ("eyeBlinkLeft", "eyeBlinkRight")),
    Extreme("wink", {"eyeBlinkLeft": 1.0}, ("eyeBlinkLeft", "eyeBlinkRight")),
    Extreme("jawOpen 0.4", {"jawOpen": 0.4}, ("jawOpen",)),
    Extreme("jawOpen 1.0", {"jawOpen": 1.0}, ("jawOpen",)),
    Extreme("brow down", {"browDownLeft": 1.0, "browDownRight": 1.0}, ("browDownLeft", "browDownRight")),
    Extreme("tongue out", {"tongueOut": 1.0}, ("tongueOut",)),
    Extreme("astronaut smile", ASTRONAUT_SMILE, ("mouthSmileLeft", "mouthSmileRight")),
)


def face(values: Mapping[str, float]) -> np.ndarray:
    """(52,) float32 with ``values`` by ARKit name, 0 elsewhere."""
    x = np.zeros(N_CHANNELS, np.float32)
    for name, v in values.items():
        x[INDEX[name]] = v
    return x


def intent_levels(frames: np.ndarray, channels: np.ndarray, active: float, percentile: float = 90.0) -> np.ndarray:
    """Per channel in ``channels``, the ``percentile`` of its values over the ``frames`` (n, 52) where it is above
    ``active`` (``active`` itself when it never is)."""
    levels = []
    for c in channels:
        on = frames[frames[:, c] > active, c]
        levels.append(float(np.percentile(on, percentile)) if len(on) else active)
    return np.array(levels, np.float32)


def kept_share(output: np.ndarray, value: np.ndarray) -> np.ndarray:
    """The share of the input value the output keeps, in [0, 1] (an output above the input keeps all of it)."""
    return np.clip(output / np.maximum(value, 1e-9), 0.0, 1.0)


def intent(project: Callable[[np.ndarray], np.ndarray], natural: Callable[[np.ndarray], np.ndarray],
           levels: np.ndarray, channels: np.ndarray) -> dict:
    """Each channel alone at its level through ``project``; ``natural`` (n, 52) -> (n,) bool judges the outputs.

    Returns the mean share kept, the share of channels losing more than half, the share of natural completed faces,
    and per channel its level, output and kept share.
    """
    x = np.zeros((len(channels), N_CHANNELS), np.float32)
    x[np.arange(len(channels)), channels] = levels
    y = project(x)
    out = y[np.arange(len(channels)), channels]
    share = kept_share(out, levels)
    ok = natural(y)
    return {"mean_kept": float(share.mean()), "losing_half": float((share < 0.5).mean()),
            "natural": float(ok.mean()),
            "channels": {ARKIT_NAMES[c]: {"level": float(v), "output": float(o), "kept": float(k), "natural": bool(n)}
                         for c, v, o, k, n in zip(channels, levels, out, share, ok, strict=True)}}


def extremes(project: Callable[[np.ndarray], np.ndarray]) -> dict[str, dict[str, float]]:
    """{case: {channel: output}} for the named :data:`EXTREMES`."""
    x = np.stack([face(e.face) for e in EXTREMES])
    y = project(x)
    return {e.name: {c: float(y[i, INDEX[c]]) for c in e.report} for i, e in enumerate(EXTREMES)}
