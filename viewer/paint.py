"""How each part of the face looks: materials per part, and vertex colours painted where the mesh has no geometry to
show it (ICT's eyebrows live only in its textures; lips and pupils too).

Brows and lips are painted from the 68 landmarks (Multi-PIE layout: brows 17–21 and 22–26, outer lip 48–59) on the
neutral; the colours stay on their vertices, so they follow every expression. A face detector finds brows far more
reliably on a painted face than on bare skin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onmodel.viewer.rig import Rig, vertex_normals


@dataclass(frozen=True)
class PartStyle:
    """Material of a group of parts: sRGB ``colour`` (0..1, multiplied with the painted vertex colours when
    ``painted``), Blinn-Phong ``specular`` strength and ``shininess``."""

    name: str
    colour: tuple[float, float, float]
    specular: float = 0.05
    shininess: float = 16.0
    painted: bool = False
    blend: bool = False  # alpha-blended (drawn after the opaque parts)


SKIN = (0.87, 0.68, 0.58)
BROW = (0.22, 0.15, 0.11)
LIP = (0.72, 0.40, 0.40)
IRIS = (0.36, 0.47, 0.58)
PUPIL = (0.03, 0.03, 0.03)
LASH_ROOT_ALPHA = 0.9
#: Inside the mouth, light falls from full at MOUTH_SHADOW_CM[0] behind the lips to MOUTH_DEPTH_LIGHT at [1].
MOUTH_SHADOW_CM = (0.6, 2.5)
MOUTH_DEPTH_LIGHT = 0.15
#: Lashes fade out over this distance (cm) from the lid.
LASH_FADE_CM = 0.4

_STYLES = {
    "skin": PartStyle("skin", (1.0, 1.0, 1.0), specular=0.06, shininess=12.0, painted=True),
    "mouth_socket": PartStyle("mouth_socket", (0.28, 0.09, 0.09), specular=0.0),
    "eye_socket": PartStyle("eye_socket", (0.55, 0.33, 0.31), specular=0.02),
    "gums_tongue": PartStyle("gums_tongue", (0.72, 0.33, 0.35), specular=0.15, shininess=30.0),
    "teeth": PartStyle("teeth", (0.92, 0.89, 0.80), specular=0.15, shininess=30.0),
    "sclera": PartStyle("sclera", (0.93, 0.91, 0.88), specular=0.3, shininess=60.0),
    "iris": PartStyle("iris", (1.0, 1.0, 1.0), specular=0.4, shininess=80.0, painted=True),
    "lashes": PartStyle("lashes", (0.10, 0.07, 0.05), specular=0.0, blend=True),
}
_PART_GROUP = {
    "face": "skin", "head": "skin", "mouth_socket": "mouth_socket", "eye_socket_left": "eye_socket",
    "eye_socket_right": "eye_socket", "gums_tongue": "gums_tongue", "teeth": "teeth", "sclera_left": "sclera",
    "sclera_right": "sclera", "iris_left": "iris", "iris_right": "iris", "lashes": "lashes",
}
#: ICT's helper meshes for see-through shaders and the corneas: drawn opaque they would cover the eyes.
HIDDEN_PARTS = frozenset({"lacrimal_fluid", "eye_blend", "eye_occlusion", "cornea_left", "cornea_right"})


def part_style(part: str) -> PartStyle | None:
    """The material group of a rig part (skin for parts we do not know), or None for a hidden part."""
    if part in HIDDEN_PARTS:
        return None
    return _STYLES[_PART_GROUP.get(part, "skin")]


def style_groups(rig: Rig) -> dict[PartStyle, np.ndarray]:
    """The visible parts' triangles (n, 3) grouped by material, in the order the parts come (hidden parts left out)."""
    groups: dict[PartStyle, list[np.ndarray]] = {}
    for name in rig.part_names:
        style = part_style(name)
        if style is not None:
            groups.setdefault(style, []).append(rig.part_triangles(name))
    return {style: np.concatenate(tris) for style, tris in groups.items()}


def _smoothstep(edge0: float | np.ndarray, edge1: float | np.ndarray, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (n,) from each point to segment ab, and the position along it (n,) in 0..1."""
    ab = b - a
    t = np.clip(((points - a) @ ab) / float(ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1), t


def brow_strength(vertices: np.ndarray, brow: np.ndarray, inner_first: bool) -> np.ndarray:
    """0..1 per vertex: how much brow colour it gets from the brow polyline ``brow`` (k, 3); the brow is thick at its
    inner end (0.55 cm half-width) and thin at the outer end (0.22 cm)."""
    pts = brow if inner_first else brow[::-1]
    # Shift the band up slightly: Multi-PIE brow points sit on the lower half of the hair.
    pts = pts + np.array([0.0, 0.12, 0.0])
    best = np.zeros(len(vertices))
    n_seg = len(pts) - 1
    for i in range(n_seg):
        dist, t = _segment_distance(vertices, pts[i], pts[i + 1])
        along = (i + t) / n_seg  # 0 at the inner end, 1 at the outer end
        half_width = 0.55 - 0.33 * along
        best = np.maximum(best, 1.0 - _smoothstep(half_width * 0.6, half_width, dist))
    return best


def _inside_polygon(xy: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test, vectorised over points (n, 2) for one polygon (k, 2)."""
    inside = np.zeros(len(xy), bool)
    x, y = xy[:, 0], xy[:, 1]
    for (x0, y0), (x1, y1) in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        crosses = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x < x_at)
    return inside


def lip_strength(vertices: np.ndarray, normals: np.ndarray, outer_lip: np.ndarray) -> np.ndarray:
    """0..1 per vertex: inside the outer lip contour seen from the front, with an edge that fades over 0.12 cm (the
    mesh is coarse around the lips; a hard edge shows its triangles), on surfaces facing forward (the inner lips and
    the mouth's inside keep their own colours)."""
    xy, contour = vertices[:, :2], outer_lip[:, :2]
    edge = np.full(len(vertices), np.inf)
    closed = np.vstack([outer_lip, outer_lip[:1]])
    for a, b in zip(closed[:-1], closed[1:], strict=True):
        a2, b2 = np.r_[a[:2], 0.0], np.r_[b[:2], 0.0]
        dist, _ = _segment_distance(np.c_[xy, np.zeros(len(xy))], a2, b2)
        edge = np.minimum(edge, dist)
    signed = np.where(_inside_polygon(xy, contour), edge, -edge)
    near = vertices[:, 2] > outer_lip[:, 2].min() - 1.0
    facing = _smoothstep(-0.1, 0.3, normals[:, 2])
    return _smoothstep(-0.04, 0.08, signed) * near * facing


def pupil_strength(vertices: np.ndarray, iris: np.ndarray, eyeball: np.ndarray) -> np.ndarray:
    """0..1 per iris vertex: the pupil, a disc around the axis from the eyeball centre through the iris centre."""
    centre = eyeball.mean(axis=0)
    axis = iris.mean(axis=0) - centre
    axis /= np.linalg.norm(axis)
    rel = vertices - centre
    radial = np.linalg.norm(rel - (rel @ axis)[:, None] * axis, axis=1)
    iris_radius = np.linalg.norm((iris - centre) - ((iris - centre) @ axis)[:, None] * axis, axis=1).max()
    return 1.0 - _smoothstep(iris_radius * 0.36, iris_radius * 0.42, radial)


def vertex_occlusion(rig: Rig, base: np.ndarray) -> np.ndarray:
    """Light reaching each vertex (n_vertices,) in 0..1: 1 outside, less the deeper a vertex lies inside the mouth
    (teeth, gums, tongue and the mouth socket), a cheap stand-in for the shadow of the lips and cheeks."""
    light = np.ones(rig.n_vertices)
    inside = [p for p in ("mouth_socket", "gums_tongue", "teeth") if p in rig.part_names]
    if not inside or rig.landmarks.size < 68:
        return light
    lips_front = base[rig.landmarks[48:60], 2].max()
    for part in inside:
        verts = np.unique(rig.part_triangles(part))
        depth = lips_front - base[verts, 2]
        shadow = (1.0 - MOUTH_DEPTH_LIGHT) * _smoothstep(MOUTH_SHADOW_CM[0], MOUTH_SHADOW_CM[1], depth)
        # Teeth catch more light than the soft tissue around them (they stand forward of the gums).
        light[verts] = 1.0 - shadow * (0.5 if part == "teeth" else 1.0)
    return light


def vertex_alpha(rig: Rig, base: np.ndarray) -> np.ndarray:
    """Opacity (n_vertices,) in 0..1: 1 except on the lashes, which are cards (alpha-textured in the kit) and fade
    from their root on the lid to their tip, so they read as lashes instead of black bands."""
    alpha = np.ones(rig.n_vertices)
    if "lashes" in rig.part_names and "face" in rig.part_names:
        from scipy.spatial import cKDTree

        lashes = np.unique(rig.part_triangles("lashes"))
        skin = np.unique(rig.part_triangles("face"))
        root_distance, _ = cKDTree(base[skin]).query(base[lashes])
        alpha[lashes] = LASH_ROOT_ALPHA * (1.0 - _smoothstep(0.0, LASH_FADE_CM, root_distance))
    return alpha


def vertex_colours(rig: Rig, base: np.ndarray) -> np.ndarray:
    """sRGB colours (n_vertices, 3) in 0..1 for the painted parts: skin with brows and lips, irises with pupils."""
    colours = np.tile(np.array(SKIN), (rig.n_vertices, 1))
    if rig.landmarks.size >= 60:
        lm = base[rig.landmarks]
        skin = np.unique(np.concatenate([rig.part_triangles(p).ravel() for p in ("face",) if p in rig.part_names]))
        v = base[skin]
        lips = lip_strength(v, vertex_normals(base, rig.triangles)[skin], lm[48:60])
        colours[skin] += lips[:, None] * (np.array(LIP) - colours[skin])
        # Landmarks 17-21 run from the face's right outer end inwards, 22-26 from the left inner end outwards.
        brows = np.maximum(brow_strength(v, lm[17:22], inner_first=False), brow_strength(v, lm[22:27],
                                                                                          inner_first=True))
        colours[skin] += brows[:, None] * (np.array(BROW) - colours[skin])
    for side in ("left", "right"):
        iris_part, sclera_part = f"iris_{side}", f"sclera_{side}"
        if iris_part in rig.part_names and sclera_part in rig.part_names:
            iris = np.unique(rig.part_triangles(iris_part))
            eyeball = np.unique(np.concatenate([iris, rig.part_triangles(sclera_part).ravel()]))
            pupil = pupil_strength(base[iris], base[iris], base[eyeball])
            colours[iris] = np.array(IRIS) + pupil[:, None] * (np.array(PUPIL) - np.array(IRIS))
    return colours
