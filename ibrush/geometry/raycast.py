"""Ray casting against a scene's mesh with Mitsuba (LLVM variant).

One Mitsuba scene holding the whole mesh (all parts, no BSDF needed) is built per mesh content
(:attr:`ibrush.geometry.scene.Scene.mesh_hash`) and kept while it is among the
:data:`SCENES_CACHED` most recently used. Ray origins and directions are world space ``(n, 3)``.
:func:`hemisphere_ray_test` is the one loop that casts visibility rays from surface points (the
visibility precomputation and the sharp lights' weights both use it).
"""
from __future__ import annotations

import numpy as np

from ..core.backend import drjit, mitsuba
from ..core.cache import bounded_cache
from ..core.cancel import checkpoint

#: Mitsuba ray-casting scenes kept (one per mesh; the web app keeps as many engines, engine_for)
SCENES_CACHED = 5
_scenes = bounded_cache(SCENES_CACHED)


def mitsuba_mesh(vertices, faces, normals=None, name="mesh", bsdf=None, emitter=None, vertex_colors=None):
    """A ``mi.Mesh`` from arrays: vertices ``(n, 3)``, faces ``(m, 3)``,
    optional normals ``(n, 3)`` and per-vertex colors ``(n, 3)`` (attribute ``vertex_color``)."""
    mi = mitsuba()
    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = bsdf if not isinstance(bsdf, dict) else mi.load_dict(bsdf)
    if emitter is not None:
        props["emitter"] = emitter if not isinstance(emitter, dict) else mi.load_dict(emitter)
    V = np.ascontiguousarray(vertices, np.float32)
    F = np.ascontiguousarray(faces, np.uint32)
    m = mi.Mesh(name, vertex_count=len(V), face_count=len(F), props=props, has_vertex_normals=normals is not None)
    if vertex_colors is not None:
        m.add_attribute("vertex_color", 3, mi.Float(np.ascontiguousarray(vertex_colors, np.float32).ravel()))
    p = mi.traverse(m)
    p["vertex_positions"] = mi.Float(V.ravel())
    p["faces"] = mi.UInt32(F.ravel())
    if normals is not None:
        p["vertex_normals"] = mi.Float(np.ascontiguousarray(normals, np.float32).ravel())
    p.update()
    return m


def scene_for(scene) -> object:
    """The cached Mitsuba ray-casting scene of an :class:`ibrush.geometry.scene.Scene` (keyed by its
    mesh content; built once per mesh even when several threads ask at the same time)."""

    def build():
        m = mitsuba_mesh(scene.vertices, scene.faces, scene.normals)
        return mitsuba().load_dict({"type": "scene", "mesh": m})

    return _scenes.get_or_make(scene.mesh_hash, build)


def hemisphere_ray_test(mi_scene, points, normals, directions, eps: float, *, chunk_rays: int = 1 << 24,
                        chunk_points: int | None = None):
    """Mitsuba ``ray_test`` from each point toward each direction above its tangent plane.

    ``points (n, 3)``, unit ``normals (n, 3)``, unit ``directions (D, 3)``, world space; each ray starts
    at ``p + eps n`` (``eps`` in world units). Only the ``(point, direction)`` pairs with ``n . d > 0``
    are cast, built and reduced inside Dr.Jit with gathers (no ``n x D`` array in numpy; MITSUBA.md
    section 1). Points go in chunks of ``chunk_points`` (default ``chunk_rays // D``); for each chunk
    ``[start, end)`` this yields ``(start, end, idx, cos, hit)``: ``idx`` (Dr.Jit UInt32) the pairs
    cast, as ``(i - start) * D + j`` for point ``i`` and direction ``j``; ``cos`` (Float) their
    ``n . d``; ``hit`` (Bool) whether the ray met the mesh. ``idx``, ``cos``, ``hit`` are None for a
    chunk with no pair above a tangent plane. The caller scatters what it needs into a chunk-wide array."""
    mi, dr = mitsuba(), drjit()
    P = mi.Point3f(np.ascontiguousarray(points, np.float32).T)
    N = mi.Vector3f(np.ascontiguousarray(normals, np.float32).T)
    D = mi.Vector3f(np.ascontiguousarray(directions, np.float32).T)
    n, nd = len(points), len(directions)
    per = chunk_points if chunk_points is not None else max(1, chunk_rays // max(nd, 1))
    for s in range(0, n, per):
        checkpoint()  # a long cast is stoppable (ibrush.core.cancel)
        e = min(n, s + per)
        i = dr.arange(mi.UInt32, (e - s) * nd)
        vi = i // nd + dr.opaque(mi.UInt32, s)
        di = i % nd
        idx = dr.compress(dr.dot(dr.gather(mi.Vector3f, N, vi), dr.gather(mi.Vector3f, D, di)) > 0)
        if dr.width(idx) == 0:
            yield s, e, None, None, None
            continue
        vi_c = dr.gather(mi.UInt32, vi, idx)
        nn = dr.gather(mi.Vector3f, N, vi_c)
        d = dr.gather(mi.Vector3f, D, dr.gather(mi.UInt32, di, idx))
        hit = mi_scene.ray_test(mi.Ray3f(dr.gather(mi.Point3f, P, vi_c) + dr.opaque(mi.Float, eps) * nn, d))
        yield s, e, idx, dr.dot(nn, d), hit


def first_hits(scene, origins, directions):
    """Nearest intersection along each ray: ``(t (n,) float64, inf where missed; prim (n,) int64)``."""
    mi = mitsuba()
    ms = scene_for(scene)
    o = mi.Point3f(np.ascontiguousarray(origins, np.float32).T)
    d = mi.Vector3f(np.ascontiguousarray(directions, np.float32).T)
    si = ms.ray_intersect(mi.Ray3f(o, d))
    t = np.array(si.t, np.float64)
    valid = np.array(si.is_valid(), bool)
    prim = np.array(si.prim_index, np.int64)
    t[~valid] = np.inf
    prim[~valid] = -1
    return t, prim


def surface_points(scene, origins, directions):
    """Ray casting that returns hit positions ``(n, 3)``, triangle ids ``(n,)`` (-1 = miss)
    and barycentric weights ``(n, 3)`` of the hit triangle's vertices."""
    t, prim = first_hits(scene, origins, directions)
    hit = prim >= 0
    p = np.asarray(origins, np.float64) + np.where(hit, t, 0.0)[:, None] * np.asarray(directions, np.float64)
    bary = np.zeros((len(p), 3))
    if hit.any():
        f = scene.faces[prim[hit]]
        a, b, c = (scene.vertices[f[:, k]].astype(np.float64) for k in range(3))
        v0, v1, v2 = b - a, c - a, p[hit] - a
        d00 = np.einsum("ij,ij->i", v0, v0)
        d01 = np.einsum("ij,ij->i", v0, v1)
        d11 = np.einsum("ij,ij->i", v1, v1)
        d20 = np.einsum("ij,ij->i", v2, v0)
        d21 = np.einsum("ij,ij->i", v2, v1)
        den = np.where(np.abs(d00 * d11 - d01 * d01) < 1e-30, 1.0, d00 * d11 - d01 * d01)
        bv = (d11 * d20 - d01 * d21) / den
        bw = (d00 * d21 - d01 * d20) / den
        bary[hit] = np.stack([1 - bv - bw, bv, bw], 1)
    return p, prim, bary
