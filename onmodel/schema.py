"""The canonical face vector: Apple ARKit's 52 blendshapes, and the name maps to other schemas.

Every frame in onmodel is float32[52] in ``ARKIT_NAMES`` order (Apple's enum order). Other tools name the same
shapes differently; the maps here are tables, so retargeting is a lookup, never a guess.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from types import MappingProxyType

import numpy as np

#: Apple ARKit ``ARFaceAnchor.BlendShapeLocation`` names, in Apple's enum order.
ARKIT_NAMES: tuple[str, ...] = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft",
    "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight",
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight",
    "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight",
    "mouthUpperUpLeft", "mouthUpperUpRight",
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight",
    "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)
N_CHANNELS: int = len(ARKIT_NAMES)
#: Wire-protocol schema id of ``ARKIT_NAMES``.
SCHEMA_ARKIT52: int = 1

INDEX: Mapping[str, int] = MappingProxyType({name: i for i, name in enumerate(ARKIT_NAMES)})


def _names_with_prefix(*prefixes: str) -> tuple[str, ...]:
    return tuple(n for n in ARKIT_NAMES if n.startswith(prefixes))


#: Default regions (DESIGN.md): each projected region gets its own autoencoder; ``gaze`` passes through.
#: This is only the default a model is trained with: a model bundle's manifest is the authority at run time.
DEFAULT_REGIONS: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "top": _names_with_prefix("brow", "eyeBlink", "eyeSquint", "eyeWide", "cheekSquint", "noseSneer"),
    "bottom": _names_with_prefix("jaw", "mouth", "cheekPuff", "tongueOut"),
    "gaze": _names_with_prefix("eyeLook"),
})
#: Regions that are never projected (gaze is where you look, not an expression).
PASSTHROUGH_REGIONS: frozenset[str] = frozenset({"gaze"})

# Live Link Face CSV: PascalCase names. Its header lists JawRight before JawLeft and MouthRight before MouthLeft;
# readers map by name, so that order never matters.
LIVELINK_NAMES: Mapping[str, str] = MappingProxyType({n: n[0].upper() + n[1:] for n in ARKIT_NAMES})
#: The header order of a Live Link Face export (as the app writes it).
LIVELINK_HEADER_ORDER: tuple[str, ...] = tuple(
    LIVELINK_NAMES[n] for n in (
        ARKIT_NAMES[:15] + ("jawRight", "jawLeft") + ARKIT_NAMES[17:21] + ("mouthRight", "mouthLeft")
        + ARKIT_NAMES[23:]
    )
)
#: Head and eye angle columns of a Live Link Face export, after the 52 shapes.
LIVELINK_ANGLE_COLUMNS: tuple[str, ...] = (
    "HeadYaw", "HeadPitch", "HeadRoll",
    "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)

#: MediaPipe's face blendshape model: ``_neutral`` then 51 ARKit names (no tongueOut), in its output order.
MEDIAPIPE_NAMES: tuple[str, ...] = ("_neutral",) + tuple(
    n for n in (
        "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
        "cheekPuff", "cheekSquintLeft", "cheekSquintRight",
        "eyeBlinkLeft", "eyeBlinkRight", "eyeLookDownLeft", "eyeLookDownRight", "eyeLookInLeft",
        "eyeLookInRight", "eyeLookOutLeft", "eyeLookOutRight", "eyeLookUpLeft", "eyeLookUpRight",
        "eyeSquintLeft", "eyeSquintRight", "eyeWideLeft", "eyeWideRight",
        "jawForward", "jawLeft", "jawOpen", "jawRight",
        "mouthClose", "mouthDimpleLeft", "mouthDimpleRight", "mouthFrownLeft", "mouthFrownRight",
        "mouthFunnel", "mouthLeft", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthPressLeft",
        "mouthPressRight", "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper",
        "mouthShrugLower", "mouthShrugUpper", "mouthSmileLeft", "mouthSmileRight",
        "mouthStretchLeft", "mouthStretchRight", "mouthUpperUpLeft", "mouthUpperUpRight",
        "noseSneerLeft", "noseSneerRight",
    )
)


def index_of(name: str) -> int:
    """Index of an ARKit name in the canonical vector; ValueError naming the bad name otherwise."""
    try:
        return INDEX[name]
    except KeyError:
        raise ValueError(f"unknown blendshape {name!r} (expected an ARKit name such as 'jawOpen')") from None


def mask_of(names: Iterable[str]) -> int:
    """Bit mask (bit i = channel i) of the named channels."""
    mask = 0
    for name in names:
        mask |= 1 << index_of(name)
    return mask


def names_in_mask(mask: int) -> tuple[str, ...]:
    """ARKit names whose bits are set in ``mask``, in canonical order."""
    return tuple(n for i, n in enumerate(ARKIT_NAMES) if mask >> i & 1)


ALL_CHANNELS_MASK: int = (1 << N_CHANNELS) - 1


def check_face(x: object, name: str = "face") -> np.ndarray:
    """A (52,) float32 copy of ``x``; ValueError naming the problem if it is not 52 finite numbers.

    Booleans are not numbers here, though numpy would take ``True`` as 1.0: a face of ``[true] * 52`` is refused.
    """
    if has_booleans(x):
        raise ValueError(f"{name} must be {N_CHANNELS} numbers, not booleans")
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as err:
        raise ValueError(f"{name} must be {N_CHANNELS} numbers") from err
    if arr.shape != (N_CHANNELS,):
        raise ValueError(f"{name} must have {N_CHANNELS} values, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"{name} has a non-finite value at channel {bad}")
    return np.clip(arr, 0.0, 1.0).astype(np.float32)


def has_booleans(x: object) -> bool:
    """Whether ``x`` (a value, a sequence or an array, nested any depth) holds a boolean anywhere."""
    if isinstance(x, bool | np.bool_):
        return True
    if isinstance(x, np.ndarray):
        return x.dtype == np.bool_ or (x.dtype == object and any(has_booleans(v) for v in x.ravel()))
    if isinstance(x, list | tuple):
        return any(has_booleans(v) for v in x)
    return False
