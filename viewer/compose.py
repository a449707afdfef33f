"""Frames for people: two renders side by side (raw | corrected) with the distance to the manifold written on each."""

from __future__ import annotations

import numpy as np


def distance_text(distances: np.ndarray) -> str:
    """``"d = 0.123 (0.050, 0.112)"``: the norm over regions, then each region's distance (NaN slots are unused);
    ``"d = n/a"`` when the frame carries none."""
    d = np.asarray(distances, np.float64).ravel()
    d = d[~np.isnan(d)]
    if d.size == 0:
        return "d = n/a"
    parts = ", ".join(f"{x:.3f}" for x in d)
    return f"d = {float(np.sqrt((d ** 2).sum())):.3f} ({parts})"


def caption(image: np.ndarray, lines: list[str]) -> np.ndarray:
    """A copy of ``image`` (H, W, 3) uint8 with ``lines`` written at its top left, white on a dark band."""
    from PIL import Image, ImageDraw, ImageFont

    pil = Image.fromarray(image)
    draw = ImageDraw.Draw(pil, "RGBA")
    size = max(12, image.shape[0] // 28)
    font = ImageFont.load_default(size=size)
    height = (size + 4) * len(lines) + 8
    draw.rectangle((0, 0, image.shape[1], height), fill=(0, 0, 0, 120))
    for i, line in enumerate(lines):
        draw.text((8, 4 + i * (size + 4)), line, fill=(255, 255, 255, 255), font=font)
    return np.asarray(pil)


def side_by_side(raw: np.ndarray, corrected: np.ndarray, distance_raw: np.ndarray,
                 distance_corrected: np.ndarray) -> np.ndarray:
    """(H, 2W, 3) uint8: the raw face on the left, the corrected face on the right, each captioned with its
    distance to the manifold."""
    left = caption(raw, ["raw", distance_text(distance_raw)])
    right = caption(corrected, ["corrected", distance_text(distance_corrected)])
    return np.hstack([left, right])
