"""Export a rig as glTF binary (GLB): the face the pyrender viewer draws, with one morph target per ARKit channel.

Layout (built with pygltflib):

* one mesh, ``face``, with one primitive per material group of :mod:`onmodel.viewer.paint` (skin with painted brows
  and lips, mouth and eye sockets, gums and tongue, teeth, sclera, irises with pupils, lashes); ICT's see-through
  helper meshes are left out, as the viewer leaves them out;
* per primitive: positions and normals of the base face (float32, centimetres as in the rig; the node scales them to
  glTF's metres), the painted colours times the mouth's occlusion as ``COLOR_0`` (linear RGBA, normalised uint16:
  eight bits would band in the dark mouth), triangle indices;
* morph targets, named in ``mesh.extras.targetNames`` (where Blender and three.js read names): first every ARKit
  channel the rig maps, in ARKit order, each the sum of the rig shapes that channel drives; then the rig's identity
  shapes. Each carries position and normal deltas as *sparse* accessors, since a shape moves few of the head's
  vertices (glTF positions admit no float16, so sparseness is where the size goes); a target that moves nothing in
  a primitive is an accessor without data, which glTF defines as zeros;
* materials: metallic-roughness with the group's colour, and the viewer's Blinn-Phong ``specular``/``shininess`` in
  ``material.extras`` for renderers that light like the viewer (the studio's ``face.js``);
* ``scene.extras.onmodel``: the channel names, the ARKit channels the rig has no shape for (``missingChannels``:
  ICT-FaceKit models no tongue shape, so its file has 51 channel targets, without ``tongueOut``), identity presets
  (coefficients of the identity targets, relative to the exported base, for faces 0..N as ``onmodel view
  --identity`` numbers them), the range identity weights take (``identityWeightRange``: the identity targets are
  the rig's unit components, and faces differ visibly at ±2–3, outside the 0..1 that importers such as Blender give a
  shape key's slider by default) and the camera frame.

Identities travel as morph targets rather than one file per face: the model is linear (base + identity + expression),
so one file serves every face, and side-by-side views of different faces share one download.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pygltflib

from onmodel.schema import ARKIT_NAMES
from onmodel.viewer.paint import PartStyle, style_groups, vertex_alpha, vertex_colours, vertex_occlusion
from onmodel.viewer.render import face_frame
from onmodel.viewer.rig import Rig, VertexNormals, identity_preset
from onmodel.viewer.shading import srgb_to_linear

#: Position deltas at or below this (cm, on every axis) are left out of the sparse targets: a fiftieth of a pixel
#: on a 640×480 view of the face, and a sixth of the file (ICT's shapes nudge wide areas by hundredths of a mm).
POSITION_TOLERANCE_CM = 1e-3
#: Normal deltas at or below this (unit normals, about 0.3°) are left out likewise.
NORMAL_TOLERANCE = 5e-3
#: Identity presets written into the file: faces 0 .. N−1.
N_IDENTITY_PRESETS = 10
#: The weights identity targets take: unit identity components, combined at ±2–3 to make other faces
#: (:func:`onmodel.viewer.rig.identity_preset`); written into the file for importers that default to 0..1.
IDENTITY_WEIGHT_RANGE = (-3.0, 3.0)
#: glTF is in metres; the rig is in centimetres.
METRES_PER_UNIT = 0.01
#: The normal of a vertex whose triangles have no area (degenerate, or collapsed by a shape): glTF wants unit normals,
#: and any unit vector draws such a vertex as well as another; +z faces the viewer's camera.
FALLBACK_NORMAL = (0.0, 0.0, 1.0)

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


@dataclass(frozen=True)
class Target:
    """One morph target: its name and its dense deltas over all rig vertices, (n_vertices, 3) float32."""

    name: str
    deltas: np.ndarray


def channel_targets(rig: Rig) -> list[Target]:
    """A target per ARKit channel the rig maps, in ARKit order: the sum of the shapes the channel drives."""
    targets = []
    for c, name in enumerate(ARKIT_NAMES):
        weights = rig.arkit_to_shapes[:, c]
        if weights.any():
            targets.append(Target(name, rig.evaluate_shapes(weights) - rig.neutral))
    return targets


def identity_targets(rig: Rig) -> list[Target]:
    """A target per identity shape of the rig (identity_i − neutral)."""
    n = len(rig.identity_names)
    return [Target(name, rig.identity_base(np.eye(n, dtype=np.float32)[i]) - rig.neutral)
            for i, name in enumerate(rig.identity_names)]


def unit_normals(normals: np.ndarray) -> np.ndarray:
    """``normals`` (n, 3) with :data:`FALLBACK_NORMAL` where a row is not a unit vector (zero: no area around it)."""
    out = np.array(normals, np.float32)
    length = np.linalg.norm(out, axis=1)
    out[~(np.abs(length - 1.0) < 1e-3)] = FALLBACK_NORMAL  # NaN lengths fail the test too
    return out


def roughness(shininess: float) -> float:
    """Metallic-roughness roughness for a Blinn-Phong exponent (the usual Beckmann match, α² = 2 / (n + 2))."""
    return float(np.sqrt(np.sqrt(2.0 / (shininess + 2.0))))


class _Blob:
    """The GLB's binary chunk, built up by bufferViews aligned to four bytes."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0

    def add(self, array: np.ndarray, gltf: pygltflib.GLTF2, target: int | None = None) -> int:
        data = np.ascontiguousarray(array).tobytes()
        view = pygltflib.BufferView(buffer=0, byteOffset=self.size, byteLength=len(data), target=target)
        pad = (-len(data)) % 4
        self.parts.append(data + b"\0" * pad)
        self.size += len(data) + pad
        gltf.bufferViews.append(view)
        return len(gltf.bufferViews) - 1

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def _accessor(gltf: pygltflib.GLTF2, **fields: object) -> int:
    gltf.accessors.append(pygltflib.Accessor(**fields))
    return len(gltf.accessors) - 1


def _dense(gltf: pygltflib.GLTF2, blob: _Blob, values: np.ndarray, *, with_bounds: bool = False) -> int:
    values = np.asarray(values, np.float32)
    bounds = {"min": values.min(axis=0).tolist(), "max": values.max(axis=0).tolist()} if with_bounds else {}
    return _accessor(gltf, bufferView=blob.add(values, gltf, _ARRAY_BUFFER), componentType=_FLOAT,
                     count=len(values), type="VEC3", **bounds)


def _sparse(gltf: pygltflib.GLTF2, blob: _Blob, deltas: np.ndarray, tolerance: float) -> int:
    """A VEC3 float accessor of zeros with the rows of ``deltas`` above ``tolerance`` stored sparsely."""
    deltas = np.asarray(deltas, np.float32)
    rows = np.flatnonzero(np.abs(deltas).max(axis=1) > tolerance)
    kept = np.zeros_like(deltas)
    kept[rows] = deltas[rows]
    fields: dict[str, object] = {"byteOffset": None, "componentType": _FLOAT, "count": len(deltas), "type": "VEC3",
                                 "min": kept.min(axis=0).tolist(), "max": kept.max(axis=0).tolist()}
    if len(rows):
        index_type, index_dtype = (_USHORT, np.uint16) if len(deltas) <= 65535 else (_UINT, np.uint32)
        fields["sparse"] = pygltflib.Sparse(
            count=len(rows),
            indices=pygltflib.AccessorSparseIndices(bufferView=blob.add(rows.astype(index_dtype), gltf),
                                             componentType=index_type),
            values=pygltflib.AccessorSparseValues(bufferView=blob.add(deltas[rows], gltf)))
    return _accessor(gltf, **fields)


def _material(gltf: pygltflib.GLTF2, style: PartStyle) -> int:
    colour = [float(c) for c in srgb_to_linear(style.colour)] + [1.0]
    material = pygltflib.Material(
        name=style.name,
        pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(baseColorFactor=colour, metallicFactor=0.0,
                                                            roughnessFactor=roughness(style.shininess)),
        alphaMode="BLEND" if style.blend else "OPAQUE", doubleSided=style.blend,
        extras={"specular": style.specular, "shininess": style.shininess})
    gltf.materials.append(material)
    return len(gltf.materials) - 1


def build_glb(rig: Rig, identity: np.ndarray | None = None) -> bytes:
    """The GLB bytes of ``rig`` on the base face ``identity`` (identity coefficients; None: the neutral)."""
    base = rig.identity_base(identity)
    groups = style_groups(rig)
    vertex_normals = VertexNormals(np.concatenate(list(groups.values())), rig.n_vertices)

    def normals_of(vertices: np.ndarray) -> np.ndarray:
        return unit_normals(vertex_normals(vertices))

    base_normals = normals_of(base)
    painted = srgb_to_linear(vertex_colours(rig, base))
    occlusion = vertex_occlusion(rig, base)
    alpha = vertex_alpha(rig, base)
    targets = channel_targets(rig) + identity_targets(rig)
    target_normals = [normals_of(base + t.deltas) - base_normals for t in targets]

    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(generator="onmodel rig export", version="2.0"))
    blob = _Blob()
    primitives = []
    for style, triangles in groups.items():
        verts, local = np.unique(triangles, return_inverse=True)
        rgba = np.ones((len(verts), 4))
        rgba[:, :3] = (painted[verts] if style.painted else 1.0) * occlusion[verts, None]
        rgba[:, 3] = alpha[verts]
        colour = blob.add(np.round(np.clip(rgba, 0, 1) * 65535).astype(np.uint16), gltf, _ARRAY_BUFFER)
        index_dtype, index_type = (np.uint16, _USHORT) if len(verts) <= 65535 else (np.uint32, _UINT)
        attributes = pygltflib.Attributes(
            POSITION=_dense(gltf, blob, base[verts], with_bounds=True),
            NORMAL=_dense(gltf, blob, base_normals[verts]),
            COLOR_0=_accessor(gltf, bufferView=colour, componentType=_USHORT, normalized=True, count=len(verts),
                              type="VEC4"))
        indices = _accessor(gltf, bufferView=blob.add(local.reshape(-1).astype(index_dtype), gltf,
                                                      _ELEMENT_ARRAY_BUFFER),
                            componentType=index_type, count=local.size, type="SCALAR")
        morphs = [pygltflib.Attributes(POSITION=_sparse(gltf, blob, t.deltas[verts], POSITION_TOLERANCE_CM),
                                       NORMAL=_sparse(gltf, blob, n[verts], NORMAL_TOLERANCE))
                  for t, n in zip(targets, target_normals, strict=True)]
        primitives.append(pygltflib.Primitive(attributes=attributes, indices=indices, material=_material(gltf, style),
                                              targets=morphs))
    names = [t.name for t in targets]
    gltf.meshes.append(pygltflib.Mesh(name="face", primitives=primitives, weights=[0.0] * len(targets),
                                      extras={"targetNames": names}))
    gltf.nodes.append(pygltflib.Node(name="face", mesh=0, scale=[METRES_PER_UNIT] * 3))
    centre, height = face_frame(rig)
    gltf.scenes.append(pygltflib.Scene(nodes=[0], extras={"onmodel": {
        "source": rig.source,
        "channels": [t.name for t in targets[: len(targets) - len(rig.identity_names)]],
        "missingChannels": rig.unmapped(),
        "identities": list(rig.identity_names),
        "identityWeightRange": list(IDENTITY_WEIGHT_RANGE),
        "identityPresets": identity_presets(rig, identity),
        # The viewer's camera: centre and height (brows to chin with margins) in the node's units, 24° field.
        "frame": {"centre": [float(x) for x in centre], "height": height, "yfovDeg": 24.0},
    }}))
    gltf.scene = 0
    data = blob.bytes()
    gltf.buffers.append(pygltflib.Buffer(byteLength=len(data)))
    gltf.set_binary_blob(data)
    return b"".join(gltf.save_to_bytes())


def identity_presets(rig: Rig, identity: np.ndarray | None) -> list[list[float]]:
    """Identity target weights for faces 0 .. N_IDENTITY_PRESETS−1 (:func:`identity_preset`'s numbers), relative to
    the exported base ``identity``: the base's own face, when it is one of them, gets all zeros."""
    n = len(rig.identity_names)
    baked = np.zeros(n) if identity is None else np.asarray(identity, np.float64)
    presets = []
    for i in range(N_IDENTITY_PRESETS if n else 0):
        c = identity_preset(i, n)
        presets.append([round(float(x), 6) for x in (np.zeros(n) if c is None else c) - baked])
    return presets


@dataclass(frozen=True)
class GlbSummary:
    """What a GLB holds, read from its bytes: size, vertices written (summed over primitives), morph targets."""

    size: int
    vertices: int
    channels: tuple[str, ...]
    missing_channels: tuple[str, ...]
    identities: tuple[str, ...]

    @classmethod
    def of(cls, data: bytes) -> GlbSummary:
        gltf = pygltflib.GLTF2.load_from_bytes(data)
        info = gltf.scenes[gltf.scene or 0].extras["onmodel"]
        vertices = sum(gltf.accessors[p.attributes.POSITION].count for m in gltf.meshes for p in m.primitives)
        return cls(size=len(data), vertices=vertices, channels=tuple(info["channels"]),
                   missing_channels=tuple(info["missingChannels"]), identities=tuple(info["identities"]))


def export_glb(rig: Rig, output: str | Path, identity: np.ndarray | None = None) -> GlbSummary:
    """Write the GLB of ``rig`` to ``output`` (see :func:`build_glb`); returns what the written file holds."""
    data = build_glb(rig, identity)
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_bytes(data)
    return GlbSummary.of(data)
