"""The surface index of a mesh: what painting and dragging look up on it.

Per mesh (process-cached by ``mesh_hash``): a KD-tree of the vertices, vertex -> face adjacency,
closest points on the surface with their triangle and barycentric coordinates (world units, +Y
up), interpolated normals, and the geodesic tracer of :mod:`ibrush.geometry.geodesic`.
"""
from __future__ import annotations

import threading

import numpy as np

from ..core.cache import bounded_cache
from ..core.cancel import checkpoint
from ..geometry.geodesic import Tracer


#: points :meth:`SurfaceIndex.closest_points` handles at once (~0.4 s on the 2-core machine)
CHUNK = 8192


class SurfaceIndex:
    """Per-mesh look-up structures: a KD-tree of the vertices, vertex -> face adjacency,
    closest points on the surface, a geodesic tracer (:mod:`ibrush.geometry.geodesic`), built lazily."""

    def __init__(self, scene):
        from scipy.spatial import cKDTree

        self.V = np.asarray(scene.vertices, np.float64)
        self.F = np.asarray(scene.faces, np.int64)
        self.N = np.asarray(scene.normals, np.float64)
        self.tree = cKDTree(self.V)
        nf = len(self.F)
        vf_v = self.F.ravel()
        vf_f = np.repeat(np.arange(nf), 3)
        order = np.argsort(vf_v, kind="stable")
        self._vf_faces = vf_f[order]
        self._vf_start = np.searchsorted(vf_v[order], np.arange(len(self.V) + 1))
        e = np.linalg.norm(self.V[self.F[:, 1]] - self.V[self.F[:, 0]], axis=1)
        self.mean_edge = float(e.mean()) if len(e) else 1.0
        self._tracer = None
        self._lock = threading.Lock()

    def vertex_faces(self, v) -> np.ndarray:
        return self._vf_faces[self._vf_start[v]:self._vf_start[v + 1]]

    def closest_points(self, points, k: int = 8):
        """Closest surface points of ``points (n, 3)``: ``(p (n,3), face (n,), bary (n,3))``.

        Searches the triangles around the ``k`` nearest vertices (exact for points near the
        surface, which is what strokes are), all points at once: the KD-tree gives the candidate
        faces, ``trimesh.triangles.closest_point`` the closest point on each. (``trimesh.proximity``
        would find the candidates with an r-tree, the ``rtree`` package, which ibrush does not
        depend on, and one Python call per point.) Of equally close triangles the lowest face id
        wins; a point with no candidate face gets face -1. Long inputs go in chunks of
        :data:`CHUNK` points (each point's answer is its own), with a cancellation checkpoint
        (:func:`ibrush.core.cancel.checkpoint`) between them."""
        import trimesh  # deferred (tests/test_layering.DEFERRED): a session that only opens does not paint
        q = np.asarray(points, np.float64).reshape(-1, 3)
        if len(q) > CHUNK:
            parts = []
            for a in range(0, len(q), CHUNK):
                checkpoint()
                parts.append(self.closest_points(q[a:a + CHUNK], k))
            return tuple(np.concatenate(x) for x in zip(*parts))
        out_p = np.zeros_like(q)
        out_f = np.full(len(q), -1, np.int64)
        out_b = np.zeros((len(q), 3))
        if len(q) == 0 or len(self.V) == 0:
            return out_p, out_f, out_b
        k = min(k, len(self.V))
        _, nv = self.tree.query(q, k=k)
        nv = nv.reshape(len(q), -1)
        # every (point, face around one of its k vertices) pair, sorted by point then face, once
        start = self._vf_start[nv].ravel()
        count = self._vf_start[nv + 1].ravel() - start
        at = np.repeat(start - np.cumsum(count) + count, count) + np.arange(count.sum())
        nf = max(len(self.F), 1)
        pair = np.sort(np.repeat(np.arange(len(q)), nv.shape[1]).repeat(count) * nf + self._vf_faces[at])
        pair = pair[np.r_[True, pair[1:] != pair[:-1]]]
        qi, fi = pair // nf, pair % nf
        tri = self.V[self.F[fi]]
        cp = trimesh.triangles.closest_point(tri, q[qi])
        d = np.einsum("ij,ij->i", cp - q[qi], cp - q[qi])
        order = np.lexsort((d, qi))  # stable: of equal distances the lower face id
        best = order[np.r_[0, np.flatnonzero(np.diff(qi[order])) + 1]]
        i = qi[best]
        out_p[i], out_f[i] = cp[best], fi[best]
        out_b[i] = _barycentric(tri[best], cp[best])
        return out_p, out_f, out_b

    def barycentric_on(self, faces, points) -> np.ndarray:
        """Barycentric coordinates ``(n, 3)`` of the closest point to each of ``points (n, 3)`` on its
        own triangle ``faces (n,)``."""
        import trimesh  # deferred (tests/test_layering.DEFERRED)

        tri = self.V[self.F[np.asarray(faces, np.int64)]]
        return _barycentric(tri, trimesh.triangles.closest_point(tri, np.asarray(points, np.float64).reshape(-1, 3)))

    def normals_at(self, faces, bary) -> np.ndarray:
        """Interpolated unit vertex normals at surface points ``(n, 3)``."""
        n = np.einsum("ij,ijk->ik", bary, self.N[self.F[faces]])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def mean_normal(self, point, radius: float, side) -> np.ndarray:
        """The surface's orientation around ``point (3,)`` at the scale ``radius``: the unit mean of the
        vertex normals within ``radius`` of it that face the same side as ``side (3,)`` (so a thin part's
        far side does not cancel it); ``side`` itself where no vertex is that near."""
        side = np.asarray(side, np.float64)
        ids = self.tree.query_ball_point(np.asarray(point, np.float64), max(float(radius), 0.0))
        n = self.N[np.asarray(ids, np.int64)] if len(ids) else np.zeros((0, 3))
        n = n[n @ side > 0].sum(0)
        norm = float(np.linalg.norm(n))
        return n / norm if norm > 1e-12 else side / max(float(np.linalg.norm(side)), 1e-12)

    def tracer(self):
        """The mesh's :class:`ibrush.geometry.geodesic.Tracer` (potpourri3d on an oriented manifold, the
        straightest-geodesic walk on anything else), built on first use."""
        with self._lock:
            if self._tracer is None:
                self._tracer = Tracer(self.V, self.F)
            return self._tracer

    def trace(self, face: int, bary, direction) -> np.ndarray:
        """Endpoint ``(3,)`` of the geodesic from the point (face, bary) along the tangent vector
        ``direction`` (its length is the geodesic length); works on non-manifold meshes."""
        return self.tracer().trace(face, bary, direction)[0]


_index_cache = bounded_cache(5)
_index_lock = threading.Lock()


def surface_index(scene) -> SurfaceIndex:
    """The (process-cached, by mesh hash) :class:`SurfaceIndex` of a scene."""
    key = scene.mesh_hash
    with _index_lock:
        if key not in _index_cache:
            _index_cache[key] = SurfaceIndex(scene)
        return _index_cache[key]


def _barycentric(tri, points):
    """Barycentric coordinates ``(m, 3)`` of ``points (m, 3)`` lying on triangles ``tri (m, 3, 3)``
    (``trimesh.triangles.points_to_barycentric``), clipped to [0, 1] and summing to 1."""
    import trimesh  # deferred (tests/test_layering.DEFERRED)

    bary = np.clip(np.nan_to_num(trimesh.triangles.points_to_barycentric(tri, points)), 0.0, 1.0)
    return bary / np.maximum(bary.sum(1, keepdims=True), 1e-300)
