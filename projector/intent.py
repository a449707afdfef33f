"""Does the manifold keep what the user meant? Lone channels and named extreme faces, projected as a device sends them.

* Intent: every projected channel alone (everything else 0) at its corpus 90th-percentile level among the frames
  where it is active, as a slider, fader or gamepad axis sends it: the share of the value the projection keeps, and
  whether the completed face is natural.
* Completion: the same lone channels, judged by how near the completed face comes, in the channel's region, to the
  nearest real frame whose channel is within :data:`COMPLETION_TOLERANCE` of the asked value, over the same distance
  for the raw input (1: nothing completed, 0: a real face).
* Extremes: named faces (both blinks, a wink, the jaw, the brows, the tongue, the webcam's smiling astronaut) with the
  channels that must survive, each projected with the channels its device drives marked as set (a gamepad's wink
  drives both eyes, one of them at 0; the webcam's face is estimated, nothing set).

A projection here is ``project(x, set_channels)``: faces (n, 52) and a bool mask (n, 52) of set channels, or None.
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


#: A full face from a camera: the smile must survive the denoising (nothing set).
SMILE_SQUINTS = {"mouthSmileLeft": 0.9, "mouthSmileRight": 0.9, "eyeSquintLeft": 0.3, "eyeSquintRight": 0.3,
                 "mouthUpperUpLeft": 0.5, "mouthUpperUpRight": 0.5}
#: A completion the corpus shows: its frames with jawForward above 0.3 have the jaw open (mean jawOpen 0.28).
JAW_FORWARD = {"jawForward": 0.5}
#: Channels of a lone channel's completed face counted as kept within this of the set value; the reference frames
#: of the completion ratio have the channel within this of the asked value.
COMPLETION_TOLERANCE = 0.1

Project = Callable[[np.ndarray, "np.ndarray | None"], np.ndarray]


@dataclass(frozen=True)
class Extreme:
    """A named input face, the channels whose output it reports, and those its device sets (empty: estimated;
    ``unknown``: not said, the projection guesses)."""

    name: str
    face: Mapping[str, float]
    report: tuple[str, ...]
    driven: tuple[str, ...] = ()
    unknown: bool = False


_EYES = ("eyeBlinkLeft", "eyeBlinkRight")
EXTREMES = (
    Extreme("both blinks", {"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0}, _EYES, _EYES),
    Extreme("wink", {"eyeBlinkLeft": 1.0}, _EYES, _EYES),
    Extreme("wink, intent unknown", {"eyeBlinkLeft": 1.0}, _EYES, unknown=True),
    Extreme("jawOpen 0.4", {"jawOpen": 0.4}, ("jawOpen",), ("jawOpen",)),
    Extreme("jawOpen 1.0", {"jawOpen": 1.0}, ("jawOpen",), ("jawOpen",)),
    Extreme("jawForward 0.5", JAW_FORWARD, ("jawForward", "jawOpen"), ("jawForward",)),
    Extreme("brow down", {"browDownLeft": 1.0, "browDownRight": 1.0}, ("browDownLeft", "browDownRight"),
            ("browDownLeft", "browDownRight")),
    Extreme("tongue out", {"tongueOut": 1.0}, ("tongueOut",), ("tongueOut",)),
    Extreme("smile with squints", SMILE_SQUINTS, ("mouthSmileLeft", "mouthSmileRight")),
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


def lone_channels(levels: np.ndarray, channels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(faces (c, 52): each of ``channels`` alone at its level; the set mask (c, 52): that channel)."""
    x = np.zeros((len(channels), N_CHANNELS), np.float32)
    x[np.arange(len(channels)), channels] = levels
    return x, x > 0


def intent(project: Project, natural: Callable[[np.ndarray], np.ndarray],
           levels: np.ndarray, channels: np.ndarray) -> dict:
    """Each channel alone at its level through ``project``, set (a slider, fader or axis drives it); ``natural``
    (n, 52) -> (n,) bool judges the outputs.

    Returns the mean share kept, the share of channels losing more than half, the share of natural completed faces,
    and per channel its level, output and kept share.
    """
    x, held = lone_channels(levels, channels)
    y = project(x, held)
    out = y[np.arange(len(channels)), channels]
    share = kept_share(out, levels)
    ok = natural(y)
    return {"mean_kept": float(share.mean()), "losing_half": float((share < 0.5).mean()),
            "natural": float(ok.mean()),
            "channels": {ARKIT_NAMES[c]: {"level": float(v), "output": float(o), "kept": float(k), "natural": bool(n)}
                         for c, v, o, k, n in zip(channels, levels, out, share, ok, strict=True)}}


def completion(project: Project, levels: np.ndarray, channels: np.ndarray, regions: list[np.ndarray],
               reference: np.ndarray) -> float:
    """The completion ratio of lone channels (module docstring): the summed distances, per channel in its region,
    from the completed face to the nearest ``reference`` frame (n, 52) whose channel is within
    :data:`COMPLETION_TOLERANCE` of its level, over the same sum for the raw input. ``regions``: the channel indices
    of each region. Channels no reference frame reaches are left out."""
    x, held = lone_channels(levels, channels)
    y = project(x, held)
    region_of = {int(c): idx for idx in regions for c in idx}
    done = raw = 0.0
    for i, (c, v) in enumerate(zip(channels, levels, strict=True)):
        idx = region_of[int(c)]
        near = reference[np.abs(reference[:, c] - v) <= COMPLETION_TOLERANCE][:, idx]
        if len(near):
            done += float(np.linalg.norm(near - y[i, idx], axis=1).min())
            raw += float(np.linalg.norm(near - x[i, idx], axis=1).min())
    return done / raw if raw else float("nan")


def extremes(project: Project) -> dict[str, dict[str, float]]:
    """{case: {channel: output}} for the named :data:`EXTREMES`, each with its device's set channels."""
    x = np.stack([face(e.face) for e in EXTREMES])
    held = np.zeros(x.shape, bool)
    for i, e in enumerate(EXTREMES):
        held[i, [INDEX[c] for c in e.driven]] = True
    unknown = np.array([e.unknown for e in EXTREMES])
    y = project(x, held)
    y[unknown] = project(x[unknown], None)
    return {e.name: {c: float(y[i, INDEX[c]]) for c in e.report} for i, e in enumerate(EXTREMES)}
