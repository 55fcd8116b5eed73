"""Dragging a stroke along the surface (paper §4.3, Figure 10): :func:`move_stroke` and the grabbed
edge, :func:`nearest_edge` (world units, +Y up)."""
from __future__ import annotations

import math

import numpy as np

from ..core.errors import IbrushError
from ..geometry.camera import Camera
from .painting import recover
from .record import Stroke
from .surface import surface_index


def _project_tangent(v, n):
    v = np.asarray(v, float)
    return v - np.dot(v, n) * n


def _rotation_between(a, b) -> np.ndarray:
    """The smallest rotation ``(3, 3)`` taking unit vector ``a`` to unit vector ``b`` (about ``a x b``)."""
    axis = np.cross(a, b)
    s = float(np.linalg.norm(axis))
    c = float(np.clip(np.dot(a, b), -1.0, 1.0))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])  # a half turn
        return _axis_angle(perp / np.linalg.norm(perp), math.pi)
    return _axis_angle(axis / s, math.atan2(s, c))


def _axis_angle(axis, angle) -> np.ndarray:
    """Rodrigues' rotation matrix about the unit ``axis``."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _screen_vectors(camera: Camera, points, origin) -> np.ndarray:
    """World vectors in the image plane ``(n, 3)`` (units: pixels) that look on ``camera``'s screen as the
    offsets of ``points (n, 3)`` from ``origin (3,)`` do."""
    c, r, _ = camera.project(np.vstack([np.asarray(origin, np.float64)[None], points]))
    left, up, _ = camera.frame()
    return -np.outer(c[1:] - c[0], left) - np.outer(r[1:] - r[0], up)  # screen +col is -left, +row is -up


def _lift(vectors, camera: Camera, normal) -> np.ndarray:
    """Image-plane vectors ``(n, 3)`` moved along the view axis onto the plane of ``normal``, so that they
    look the same on screen (the plane seen edge-on: projected along the normal instead)."""
    _, _, fwd = camera.frame()
    fn = float(np.dot(fwd, normal))
    if abs(fn) < 0.05:
        return vectors - np.outer(vectors @ normal, normal)
    return vectors - np.outer(vectors @ normal / fn, fwd)


def move_stroke(scene, stroke: Stroke, grab: int, target, *, camera: Camera | None = None, anchor=None) -> Stroke:
    """Drag a stroke along the surface (paper §4.3, Figure 10).

    Parameters
    ----------
    grab : int
        Index ``i`` of the grabbed edge ``(p_i, p_{i+1})`` of ``stroke.points`` (use
        :func:`nearest_edge` to find it from a clicked surface point).
    target : (3,) array
        The surface point under the cursor (world units): the new location of ``anchor``.
    camera : Camera, optional
        The view being dragged in (default: the stroke's own camera). The stroke keeps its
        orientation on this camera's screen.
    anchor : (3,) array, optional
        The point of the stroke that goes to ``target`` (the clicked point on the grabbed edge;
        default ``p_i``, which then lands on ``target`` exactly).

    A guide first: the polyline moved as one rigid body that follows the surface's orientation, each
    point then put on its closest surface point. The rotation turns the surface's mean normal around the
    anchor (vertex normals within the stroke's extent of it,
    :meth:`~ibrush.strokes.surface.SurfaceIndex.mean_normal`) onto the mean normal around the target, and
    twists about it so that the stroke keeps its screen orientation (the points' screen offsets from the
    anchor, lifted along the view onto the target's tangent plane, matched in the least-squares sense).
    Then the edges are laid on the surface outward from the grabbed edge, each traced geodesically from
    its placed end toward its guide point at its own length (:class:`ibrush.geometry.geodesic.Tracer`, which
    also works on non-manifold scans). On a sphere or a plane that is exact (a rotation about the centre,
    a rigid motion in the plane: edge lengths and turning angles kept); on a scan the shape is kept up to
    how far the surface departs from the moved stroke. (Re-tracing each edge with the original turning
    angles, the previous rule, bent a straight stroke on a scan into a J: the same turning angles where
    the surface curves otherwise, and the scan's noise in the geodesics, add up along the stroke; issue
    23.) The moved stroke is re-covered with the same radius.
    """
    idx = surface_index(scene)
    cam = camera or stroke.camera
    P = np.asarray(stroke.points, np.float64)
    m = len(P)
    if m == 0:
        raise IbrushError(f"stroke '{stroke.id}': has no polyline to move", field="points")
    grab = int(np.clip(grab, 0, max(m - 2, 0)))
    tp, tf, tb = idx.closest_points(np.asarray(target, np.float64)[None])
    if tf[0] < 0:
        raise IbrushError(f"stroke '{stroke.id}': the target point is not on the surface", field="target")
    if m == 1:
        return recover(scene, stroke, points=tp, faces=tf)
    g = P[grab] if anchor is None else np.asarray(anchor, np.float64).reshape(3)
    _, gf, gb = idx.closest_points(g[None])
    scale = max(float(np.linalg.norm(P - g, axis=1).max()), 3.0 * idx.mean_edge)
    n_src = idx.mean_normal(g, scale, idx.normals_at(gf, gb)[0])
    n_dst = idx.mean_normal(tp[0], scale, idx.normals_at(tf, tb)[0])
    R = _rotation_between(n_src, n_dst)
    # the twist about the target's normal: the stroke keeps its orientation on the camera's screen (each
    # point's screen offset from the anchor, lifted onto the target's tangent plane along the view)
    V = P - g
    want = _lift(_screen_vectors(cam, P, g), cam, n_dst)
    have = V @ R.T
    have = have - np.outer(have @ n_dst, n_dst)
    turn = float(np.sum(np.cross(have, want) @ n_dst)), float(np.sum(np.einsum("ij,ij->i", have, want)))
    if np.hypot(*turn) > 1e-12:
        R = _axis_angle(n_dst, math.atan2(*turn)) @ R
    guide, gf2, gb2 = idx.closest_points((P - g) @ R.T + tp[0])
    if anchor is None:
        guide[grab], gf2[grab], gb2[grab] = tp[0], tf[0], tb[0]
    # each edge re-traced on the surface from its placed end toward the guide, at its own length
    new, newf, newb = guide.copy(), gf2.copy(), gb2.copy()
    for b, k in [(k - 1, k) for k in range(grab + 1, m)] + [(k + 1, k) for k in range(grab - 1, -1, -1)]:
        n_b = idx.normals_at(newf[b:b + 1], newb[b:b + 1])[0]
        d = _project_tangent(guide[k] - new[b], n_b)
        L = float(np.linalg.norm(P[k] - P[b]))
        nd = float(np.linalg.norm(d))
        end = new[b].copy() if nd < 1e-12 or L < 1e-12 else idx.trace(newf[b], newb[b], d / nd * L)
        ep, ef, eb = idx.closest_points(end[None])
        new[k], newf[k], newb[k] = ep[0], ef[0], eb[0]
    return recover(scene, stroke, points=new, faces=newf)


def nearest_edge(stroke: Stroke, point) -> int:
    """Index ``i`` of the polyline edge ``(p_i, p_{i+1})`` closest to a world point."""
    P = stroke.points
    if len(P) < 2:
        return 0
    q = np.asarray(point, np.float64)
    a, b = P[:-1], P[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
    d = np.linalg.norm(a + t[:, None] * ab - q, axis=1)
    return int(np.argmin(d))
