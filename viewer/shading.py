"""Per-vertex lighting on the CPU: soft three-point light, Lambert with wrap plus Blinn-Phong highlights.

On a software rasteriser (llvmpipe) the per-fragment PBR shader of pyrender costs about twice the whole frame budget;
the head has 26k vertices and a 512² frame ~150k face pixels, so lighting the vertices in numpy and drawing with
pyrender's flat shader is both faster and, on a mesh this dense, indistinguishable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Light:
    """A directional light: unit ``direction`` towards the light (world space), linear ``intensity``."""

    direction: tuple[float, float, float]
    intensity: float


def _unit(v: tuple[float, float, float]) -> tuple[float, float, float]:
    a = np.asarray(v, np.float64)
    x, y, z = a / np.linalg.norm(a)
    return float(x), float(y), float(z)


#: A key light from the upper left, a fill from the right, a faint bounce from below (the face looks along +z).
THREE_POINT = (
    Light(_unit((-0.45, 0.5, 1.0)), 0.95),
    Light(_unit((0.7, 0.1, 0.8)), 0.45),
    Light(_unit((0.0, -0.7, 0.7)), 0.15),
)
AMBIENT = 0.16
#: Wrap lighting: light reaches a little past the terminator, as it does through skin.
WRAP = 0.3


def srgb_to_linear(rgb: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """sRGB colours in 0..1 to linear light."""
    c = np.asarray(rgb, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear light to sRGB in 0..1 (clipped); the 2.2 power curve, which differs from the exact sRGB curve by less
    than 1/255 above black and costs one power instead of two branches."""
    return np.power(np.clip(c, 1e-8, 1.0), 1 / 2.2)


def shade(positions: np.ndarray, normals: np.ndarray, albedo: np.ndarray, specular: np.ndarray,
          shininess: np.ndarray, eye: np.ndarray, lights: tuple[Light, ...] = THREE_POINT,
          ambient: float = AMBIENT) -> np.ndarray:
    """sRGB vertex colours (n, 3) float32 in 0..1.

    ``positions``, ``normals`` (n, 3); ``albedo`` (n, 3) linear; ``specular``, ``shininess`` (n,); ``eye`` (3,) the
    camera position. Every light adds diffuse light; the first (the key) also adds the highlight.
    """
    directions = np.array([light.direction for light in lights], np.float32)  # (n_lights, 3)
    intensities = np.array([light.intensity for light in lights], np.float32)
    n_dot_l = normals @ directions.T  # (n, n_lights)
    diffuse = ambient + np.clip((n_dot_l + WRAP) / (1 + WRAP), 0.0, 1.0) @ intensities
    view = eye.astype(np.float32) - positions
    half = view / np.linalg.norm(view, axis=1, keepdims=True) + directions[0]
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    n_dot_h = np.clip(np.einsum("ij,ij->i", normals, half), 1e-6, 1.0)
    highlight = intensities[0] * np.exp(shininess * np.log(n_dot_h)) * (n_dot_l[:, 0] > 0)
    colour = albedo * diffuse[:, None] + (specular * highlight)[:, None]
    return linear_to_srgb(colour).astype(np.float32)
