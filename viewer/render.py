"""Offscreen face rendering with pyrender: weights in, an RGB image out.

One :class:`Renderer` owns a pyrender scene with one primitive per material (skin with painted brows and lips, mouth
and eye sockets, gums and tongue, teeth, sclera, iris with pupils, lashes); ICT's see-through helper meshes (lacrimal
fluid, eye blend, eye occlusion, the corneas) are left out. Each frame evaluates the rig, recomputes normals, lights
the vertices (:mod:`onmodel.viewer.shading`) and rewrites the vertex buffers in place (same buffer objects, fresh
storage); pyrender then draws with its flat shader. The meshes are built once, which is what makes a live view fast
enough on a software rasteriser.

pyrender 0.1.45 pitfalls met here: colour vectors given as Python ints are read as 0–255 (so ``(1, 1, 1)`` is 1/255:
the "lights 20× too dark" seen before the project) and ``metallicFactor`` defaults to 1 (a mirror without diffuse
light), so every colour is a float; ``Mesh.from_trimesh(material=...)`` drops vertex colours, so primitives are built
directly with ``color_0``; offscreen framebuffers are hard-wired to 4× MSAA, which doubles the drawing time on
llvmpipe, so the sample count is set here (``msaa``).

The OpenGL context belongs to the thread that made the renderer: create and use a :class:`Renderer` in one thread.
"""

from __future__ import annotations

import ctypes.util
import logging
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from onmodel.viewer.paint import style_groups, vertex_alpha, vertex_colours, vertex_occlusion
from onmodel.viewer.rig import Rig, VertexNormals
from onmodel.viewer.shading import shade, srgb_to_linear

log = logging.getLogger(__name__)

DEFAULT_SIZE = (512, 512)
#: Background (written as is: the flat shader does no colour conversion), a soft grey-blue.
BACKGROUND = (0.32, 0.35, 0.40)


def import_pyrender() -> Any:
    """Import pyrender for offscreen use, choosing the OpenGL platform first (fixed at the first OpenGL import): EGL
    when libEGL exists, else OSMesa (which needs PyOpenGL >= 3.1.7). ``PYOPENGL_PLATFORM`` set by the user wins. The
    window of ``onmodel view`` is pyglet's, with its own GL bindings, so it is unaffected."""
    if "PYOPENGL_PLATFORM" not in os.environ:
        use_egl = ctypes.util.find_library("EGL") or not ctypes.util.find_library("OSMesa")
        os.environ["PYOPENGL_PLATFORM"] = "egl" if use_egl else "osmesa"
    # pyrender 0.1.45 still uses np.infty, which numpy 2 removed; restore the alias before pyrender imports.
    if not hasattr(np, "infty"):
        np.infty = np.inf  # type: ignore[attr-defined]
    import pyrender

    return pyrender


@dataclass
class _Primitive:
    """One material group: its vertices (global indices), its pyrender primitive and the interleaved buffer."""

    vertices: np.ndarray
    primitive: Any
    interleaved: np.ndarray  # (n, 7) float32: position 3, colour 4 — pyrender's buffer layout without normals
    rows: slice  # this primitive's rows in the renderer's concatenated vertex arrays
    blend: bool


def _look_at_pose(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """A camera pose (4, 4) at ``eye`` looking at ``target`` with +y up (pyrender cameras look down −z)."""
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, up, -forward, eye
    return pose


def _eyeball(rig: Rig, side: str) -> tuple[np.ndarray, np.ndarray]:
    """The vertices (indices) of one eyeball's parts and its centre (3,): the least-squares sphere through its
    sclera (|p|² = 2 c·p + k is linear in c and k)."""
    parts = [f"{part}_{side}" for part in ("sclera", "iris", "cornea") if f"{part}_{side}" in rig.part_names]
    indices = np.unique(np.concatenate([rig.part_triangles(p) for p in parts]))
    sclera = rig.neutral[np.unique(rig.part_triangles(f"sclera_{side}"))].astype(np.float64)
    a = np.c_[2 * sclera, np.ones(len(sclera))]
    solution = np.linalg.lstsq(a, (sclera**2).sum(axis=1), rcond=None)[0]
    return indices, solution[:3]


def face_frame(rig: Rig) -> tuple[np.ndarray, float]:
    """(centre (3,), height in cm) of the region to frame: brows to chin with margins, from the landmarks when the rig
    has them, else the bounding box of its face part."""
    if rig.landmarks.size >= 27:
        pts = rig.neutral[rig.landmarks]
    else:
        tri = rig.part_triangles("face") if "face" in rig.part_names else rig.triangles
        pts = rig.neutral[np.unique(tri)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    height = (hi[1] - lo[1]) * 1.55  # room for the forehead above the brows and a margin under the chin
    centre = np.array([(lo[0] + hi[0]) / 2, lo[1] + height * 0.43, hi[2]])
    return centre, float(height)


class Renderer:
    """Renders a rig for ARKit weights, offscreen. ``render(weights (52,)) -> (H, W, 3) uint8``.

    ``identity``: identity coefficients (n_identities,) for another face on the same topology (None: the neutral);
    ``msaa``: multisample count (0 is fastest; 4 smooths edges for stills).
    """

    def __init__(self, rig: Rig | None = None, *, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1],
                 identity: np.ndarray | None = None, yfov_deg: float = 24.0, msaa: int = 0) -> None:
        self.rig = rig if rig is not None else Rig.load()
        self.width, self.height = int(width), int(height)
        self.msaa = int(msaa)
        self._pr = import_pyrender()
        self.base = self.rig.identity_base(identity)
        self._vertices = self.base.copy()
        self._build_scene(yfov_deg)
        self._offscreen: Any = self._pr.OffscreenRenderer(self.width, self.height)
        self._ready = False

    # -- scene -------------------------------------------------------------------------------------------------
    def _build_scene(self, yfov_deg: float) -> None:
        pr, rig = self._pr, self.rig
        painted = srgb_to_linear(vertex_colours(rig, self.base))
        alpha = vertex_alpha(rig, self.base)
        occlusion = vertex_occlusion(rig, self.base)[:, None]
        groups = style_groups(rig)
        self._triangles = np.concatenate(list(groups.values()))
        self._normals = VertexNormals(self._triangles, rig.n_vertices)
        self._prims: list[_Primitive] = []
        draw, albedo, specular, shininess = [], [], [], []
        # The flat shader multiplies the vertex colours by the base colour: white, opaque or alpha-blended.
        flat_white = {blend: pr.MetallicRoughnessMaterial(baseColorFactor=(1.0, 1.0, 1.0, 1.0), metallicFactor=0.0,
                                                          alphaMode="BLEND" if blend else "OPAQUE")
                      for blend in (False, True)}
        row = 0
        for style, tris in groups.items():
            verts, local = np.unique(tris, return_inverse=True)
            colour = srgb_to_linear(style.colour) * (painted[verts] if style.painted else 1.0) * occlusion[verts]
            draw.append(verts)
            albedo.append(np.broadcast_to(colour, (len(verts), 3)))
            specular.append(np.full(len(verts), style.specular))
            shininess.append(np.full(len(verts), style.shininess))
            interleaved = np.ones((len(verts), 7), np.float32)
            interleaved[:, :3] = self.base[verts]
            interleaved[:, 6] = alpha[verts]  # pyrender blends a primitive whose colours have alpha < 1
            prim = pr.Primitive(positions=self.base[verts], color_0=interleaved[:, 3:],
                                indices=local.reshape(-1, 3).astype(np.uint32), material=flat_white[style.blend])
            self._prims.append(_Primitive(vertices=verts, primitive=prim, interleaved=interleaved,
                                          rows=slice(row, row + len(verts)), blend=style.blend))
            row += len(verts)
        self._draw = np.concatenate(draw)
        self._albedo = np.concatenate(albedo).astype(np.float32)
        self._specular = np.concatenate(specular).astype(np.float32)
        self._shininess = np.concatenate(shininess).astype(np.float32)
        self.scene = pr.Scene(bg_color=(*BACKGROUND, 1.0))
        # Blended parts go in a mesh of their own: pyrender draws transparent meshes after the opaque ones.
        for blend in (False, True):
            prims = [p.primitive for p in self._prims if p.blend == blend]
            if prims:
                self.scene.add(pr.Mesh(primitives=prims))
        centre, height = face_frame(rig)
        yfov = np.radians(yfov_deg)
        distance = height / 2 / np.tan(yfov / 2)
        self.eye = centre + np.array([0.0, 0.0, distance])
        # Where a head turn pivots: about the middle of the head, behind the face (the frame's centre is on its front).
        self.pivot = centre - np.array([0.0, 0.0, height * 0.4])
        self._eyeballs = {side: _eyeball(rig, side) for side in ("left", "right")}
        camera = pr.PerspectiveCamera(yfov=float(yfov), aspectRatio=self.width / self.height, znear=1.0,
                                      zfar=float(distance * 3))
        self._camera_pose = _look_at_pose(self.eye, centre)
        self._camera = camera
        self.scene.add(camera, pose=self._camera_pose)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (n, 2) as (column, row) of world ``points`` (n, 3) in the rendered image."""
        p = np.c_[np.asarray(points, np.float64), np.ones(len(points))]
        view = np.linalg.inv(self._camera_pose)
        clip = p @ (self._camera.get_projection_matrix(self.width, self.height) @ view).T
        ndc = clip[:, :2] / clip[:, 3:4]
        return np.c_[(ndc[:, 0] + 1) / 2 * self.width, (1 - ndc[:, 1]) / 2 * self.height]

    def _first_draw(self) -> None:
        """Draw once so pyrender creates its buffers, then set the multisample count of its framebuffer."""
        from OpenGL import GL

        self._offscreen.render(self.scene, flags=self._pr.RenderFlags.FLAT)
        r = self._offscreen._renderer
        for buffer, fmt in ((r._main_cb_ms, GL.GL_RGBA), (r._main_db_ms, GL.GL_DEPTH_COMPONENT24)):
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, buffer)
            GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, self.msaa, fmt, self.width, self.height)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, 0)
        self._ready = True

    # -- frames ------------------------------------------------------------------------------------------------
    def set_identity(self, identity: np.ndarray | None) -> None:
        """Switch to another face (identity coefficients, None for the neutral); buffers update on the next frame."""
        self.base = self.rig.identity_base(identity)
        self._vertices = self.base.copy()

    def update(self, weights: np.ndarray, rotation: np.ndarray | None = None,
               eyes: tuple[np.ndarray, np.ndarray] | None = None, offset: np.ndarray | None = None) -> None:
        """Evaluate the rig for ARKit ``weights`` (52,), light it and write the vertex buffers in place.

        ``rotation`` (3, 3) turns the head by it about :attr:`pivot`, in the rig's frame (+x the face's left, +y up,
        +z out of the face, towards the camera), with the lights and camera left where they are. ``eyes`` (left,
        right), each (3, 3) in the same frame, turn each eyeball (sclera, iris, cornea) about its centre first: the
        rig's own ``eyeLook*`` shapes move only the lids. ``offset`` (3,) then moves the head, in the rig's units.
        """
        from OpenGL import GL

        vertices = self.rig.evaluate(weights, base=self.base, out=self._vertices)
        if eyes is not None:
            vertices = vertices.copy()  # the rig writes only what its shapes move into ``out``: leave it unturned
            for (indices, centre), turn in zip((self._eyeballs["left"], self._eyeballs["right"]), eyes, strict=True):
                turned_eye = (vertices[indices] - centre) @ np.asarray(turn, np.float64).T + centre
                vertices[indices] = turned_eye.astype(vertices.dtype)
        if rotation is not None:
            turned = (vertices - self.pivot) @ np.asarray(rotation, np.float64).T + self.pivot
            vertices = turned.astype(vertices.dtype)
        if offset is not None:
            vertices = vertices + np.asarray(offset, vertices.dtype)
        normals = self._normals(vertices)
        positions = np.take(vertices, self._draw, axis=0)
        colours = shade(positions, np.take(normals, self._draw, axis=0), self._albedo, self._specular,
                        self._shininess, self.eye)
        if not self._ready:
            self._first_draw()
        self._offscreen._platform.make_current()
        for p in self._prims:
            p.interleaved[:, 0:3] = positions[p.rows]
            p.interleaved[:, 3:6] = colours[p.rows]
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, p.primitive._buffers[0])
            # Respecify the whole store ("orphaning") rather than glBufferSubData: the driver hands the buffer
            # fresh memory instead of waiting for the last frame's draw to release it (3x slower on llvmpipe).
            GL.glBufferData(GL.GL_ARRAY_BUFFER, p.interleaved.nbytes, p.interleaved, GL.GL_STREAM_DRAW)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, 0)

    def draw(self) -> np.ndarray:
        """Draw the current buffers: (H, W, 3) uint8."""
        colour, _ = self._offscreen.render(self.scene, flags=self._pr.RenderFlags.FLAT)
        return np.ascontiguousarray(colour[:, :, :3])

    def render(self, weights: np.ndarray, rotation: np.ndarray | None = None,
               eyes: tuple[np.ndarray, np.ndarray] | None = None, offset: np.ndarray | None = None) -> np.ndarray:
        """The face for ARKit ``weights`` (52,), the head and eyes turned by ``rotation`` and ``eyes`` and the head
        moved by ``offset`` (see :meth:`update`): (H, W, 3) uint8 RGB."""
        self.update(weights, rotation, eyes, offset)
        return self.draw()

    def render_batch(self, weights: np.ndarray) -> list[np.ndarray]:
        """One image per row of ``weights`` (n, 52), reusing this renderer (thumbnails, previews)."""
        w = np.asarray(weights, np.float32)
        if w.ndim != 2:
            raise ValueError(f"weights must be (n, 52), got shape {w.shape}")
        return [self.render(row) for row in w]

    def close(self) -> None:
        """Release this renderer's OpenGL context (safe to call twice); other renderers keep working."""
        if self._offscreen is None:
            return
        platform = self._offscreen._platform
        platform.make_current()
        self._offscreen._renderer.delete()
        if hasattr(platform, "_egl_context"):
            # pyrender's own delete() calls eglTerminate on the process-wide EGL display, which kills every other
            # renderer's context too: destroy only this context and leave the display initialised.
            from OpenGL import EGL

            EGL.eglMakeCurrent(platform._egl_display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
            EGL.eglDestroyContext(platform._egl_display, platform._egl_context)
            # With no display left, the OffscreenRenderer's own __del__ (which would terminate it) does nothing.
            platform._egl_context = platform._egl_display = None
        else:
            platform.delete_context()
        self._offscreen = None

    def __del__(self) -> None:
        # A renderer dropped without close() must not leave pyrender's finaliser to terminate the shared display.
        try:
            self.close()
        except Exception:  # interpreter shutdown: OpenGL may already be gone
            pass

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_default: dict[tuple[int, int], Renderer] = {}


def render(weights: np.ndarray, *, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1]) -> np.ndarray:
    """The default rig's face for ARKit ``weights`` (52,) as (H, W, 3) uint8, from one cached renderer per size
    (per process; call from one thread)."""
    key = (int(width), int(height))
    if key not in _default:
        _default[key] = Renderer(width=width, height=height)
    return _default[key].render(weights)


def render_batch(weights: np.ndarray, *, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1]
                 ) -> list[np.ndarray]:
    """:func:`render` for each row of ``weights`` (n, 52)."""
    return [render(row, width=width, height=height) for row in np.asarray(weights, np.float32)]
