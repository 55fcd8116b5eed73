"""Where a vertex's rays start: off the surfaces a vertex touches from behind.

Every ray cast *from a vertex* (its visibility bits, the sharp lights' per-vertex weights, a stroke's
transfer rows, the key light's reach, the PRT image's per-pixel correction of the smooth part) starts at
``q + eps n`` with ``n`` the vertex normal, ``eps`` the visibility offset (1e-4 of the scene's diagonal)
and ``q`` the vertex's *ray point* from :func:`ray_points`. For almost every vertex ``q`` is the vertex
itself. It is not where the vertex lies on another surface seen from behind:

* a closed object standing on a ground: the bottom rim of the statue's pedestal (y = 0, on the ground
  plane) has its normal bent 45 degrees down by the pedestal's hidden bottom disc, so ``x + eps n`` lies
  under the ground; its rays up meet the ground's underside and its rays down escape to the lighting
  below the horizon, which no painted stroke constrains. The pixels of the pedestal's foot just above
  the rim see the opposite (the sky above, the ground below): the rim's radiance was 2.5-3 where
  Mitsuba's is 1.1, interpolated up the 3 cm band (91 % of the page's squared error under a key light);
* parts that overlap (the robe sunk into the pedestal, an arm into the body): a vertex on the
  visible side of the intersection curve whose offset point lies just inside the other part.

Such a *contact* vertex is found by :data:`PROBES` probe rays from ``x + eps n`` over its hemisphere:
when at least :data:`CONTACT_FRACTION` of them meet the **back** of a triangle (its geometric normal
along the ray) within :data:`CONTACT_REACH` ``x eps``, the offset point is behind a surface. Its ray point
then moves a fraction :data:`NUDGE` of the way (at most :data:`MAX_SHIFT` ``x eps``) toward the centroid of each
triangle of its fan, and the
candidate whose probes (:data:`CANDIDATE_PROBES`, at any distance) meet the fewest back faces is kept if
that is at most half the vertex's own share (the same probes)
(a vertex deep inside another part, where every candidate is as enclosed, keeps its own point). The
hemisphere stays the vertex normal's: only the origin moves, onto the nearby surface the vertex's
triangles show.

The ray points are computed once per mesh content and ``eps`` and kept in the library's content store
(``ray-points/<key>.npz``, :func:`ibrush.core.store.cached_arrays`) and in memory.

Units: scene units; world frame (+Y up); arrays ``(n_vertices, 3)`` float32.
"""
from __future__ import annotations

import numpy as np

from ..core.backend import drjit, mitsuba
from ..core.cache import bounded_cache
from ..core.store import cached_arrays, content_key
from .raycast import scene_for

#: version of the rule below (with its constants, :func:`rule_key`: in every cache key of what is cast from ray points)
VERSION = 2  # 2: probes cast and counted in Dr.Jit (float32 origins)
#: probe directions over the sphere (a spherical Fibonacci set; about half lie in a vertex's hemisphere)
PROBES = 64
#: probe directions for a contact vertex's candidate points (few vertices: a finer set, any distance)
CANDIDATE_PROBES = 256
#: a probe meets a surface from behind "at" the vertex within this many ``eps``
CONTACT_REACH = 8.0
#: share of a vertex's probes that must meet a back face for the vertex to count as a contact
CONTACT_FRACTION = 0.1
#: how far a contact vertex's ray point moves toward a fan triangle's centroid (fraction of the way) ...
NUDGE = 0.25
#: ... and at most this many ``eps`` (on a coarse mesh a quarter of the way would leave the vertex's corner)
MAX_SHIFT = 16.0

_memo = bounded_cache(8)


def probe_directions(count: int) -> np.ndarray:
    """``(count, 3)`` float64 unit directions, a spherical Fibonacci set (deterministic)."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5.0**0.5) * i
    return np.stack([r * np.cos(phi), z, r * np.sin(phi)], 1)


def back_hit_share(mi_scene, origins, normals, reach: float, count: int = PROBES) -> np.ndarray:
    """``(n,)`` float64: the share of the ``count`` probe rays from each ``origins[i]`` over the hemisphere of
    ``normals[i]`` that meet the back of a triangle within ``reach`` (world units). Built and reduced inside
    Dr.Jit with gathers, as :func:`ibrush.geometry.raycast.hemisphere_ray_test` (no ``n x count`` arrays in
    numpy)."""
    mi, dr = mitsuba(), drjit()
    n = len(origins)
    if n == 0:
        return np.zeros(0)
    O = mi.Point3f(np.ascontiguousarray(origins, np.float32).T)
    N = mi.Vector3f(np.ascontiguousarray(normals, np.float32).T)
    D = mi.Vector3f(np.ascontiguousarray(probe_directions(count), np.float32).T)
    i = dr.arange(mi.UInt32, n * count)
    vi, di = i // count, i % count
    d = dr.gather(mi.Vector3f, D, di)
    up = dr.dot(dr.gather(mi.Vector3f, N, vi), d) > 0
    si = mi_scene.ray_intersect(mi.Ray3f(dr.gather(mi.Point3f, O, vi), d), up)
    back = up & si.is_valid() & (si.t < min(float(reach), 3e38)) & (dr.dot(si.n, d) > 0)
    hits = dr.zeros(mi.Float, n)
    tot = dr.zeros(mi.Float, n)
    dr.scatter_add(hits, dr.select(back, 1.0, 0.0), vi)
    dr.scatter_add(tot, dr.select(up, 1.0, 0.0), vi)
    h, t = np.array(hits, np.float64), np.array(tot, np.float64)
    return h / np.maximum(t, 1.0)


def _compute(scene, eps: float) -> dict:
    P = np.asarray(scene.vertices, np.float64)
    N = np.asarray(scene.normals, np.float64)
    F = np.asarray(scene.faces, np.int64)
    ms = scene_for(scene)
    reach = CONTACT_REACH * eps
    share = back_hit_share(ms, P + eps * N, N, reach)
    contact = np.nonzero(share >= CONTACT_FRACTION)[0]
    points = P.copy()
    if len(contact):
        # every (contact vertex, fan triangle) pair: the candidate point toward the triangle's centroid
        is_contact = np.zeros(len(P), bool)
        is_contact[contact] = True
        fi, corner = np.nonzero(is_contact[F])
        v = F[fi, corner]
        step = NUDGE * (P[F[fi]].mean(axis=1) - P[v])
        length = np.linalg.norm(step, axis=1, keepdims=True)
        cand = P[v] + step * np.minimum(1.0, MAX_SHIFT * eps / np.maximum(length, 1e-300))
        s = back_hit_share(ms, cand + eps * N[v], N[v], np.inf, CANDIDATE_PROBES)
        own = back_hit_share(ms, P[contact] + eps * N[contact], N[contact], np.inf, CANDIDATE_PROBES)
        own_of = np.zeros(len(P))
        own_of[contact] = own
        order = np.lexsort((s, v))            # per vertex, its candidates by share, fewest first
        v, cand, s = v[order], cand[order], s[order]
        first = np.ones(len(v), bool)
        first[1:] = v[1:] != v[:-1]
        v, cand, s = v[first], cand[first], s[first]
        better = s <= 0.5 * own_of[v]
        points[v[better]] = cand[better]
    return {"points": points.astype(np.float32)}


def rule_key() -> str:
    """A key of the rule (its version and constants): part of the cache key of everything cast from ray
    points, so that a change of the rule never reads what the old one cast."""
    return content_key({"version": VERSION, "probes": PROBES, "candidate_probes": CANDIDATE_PROBES,
                        "reach": CONTACT_REACH, "fraction": CONTACT_FRACTION, "nudge": NUDGE,
                        "max_shift": MAX_SHIFT})[:16]


def ray_points(scene, eps: float) -> np.ndarray:
    """``(n_vertices, 3)`` float32: the point each vertex's rays start from, before the ``eps n`` offset
    (module docstring); read-only. Computed once per mesh content and ``eps``."""
    key = content_key({"ray_points": rule_key(), "mesh": scene.mesh_hash, "eps": float(eps)},
                      np.ascontiguousarray(scene.normals, np.float32))

    def make():
        arrays, _, _ = cached_arrays("ray-points", key, lambda: _compute(scene, float(eps)), compress=True)
        pts = np.ascontiguousarray(arrays["points"], np.float32)
        pts.setflags(write=False)
        return pts

    return _memo.get_or_make(key, make)


def moved_vertices(scene, eps: float) -> np.ndarray:
    """``(k,)`` int64: the vertices whose ray point is not the vertex itself."""
    pts = ray_points(scene, eps)
    return np.nonzero(np.any(pts != np.asarray(scene.vertices, np.float32), axis=1))[0]
