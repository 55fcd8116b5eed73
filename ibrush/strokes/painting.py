"""Painting: the vertices a brush covers, and strokes made from a screen polyline, world points or
vertices (paper §3.1, §4.3).

Points are world space (+Y up, scene units), screen points pixels of a camera (column, row; origin
top-left); a brush radius is in ``"pixels"`` (converted at each point from its depth) or ``"world"``
units. Every bad input raises :class:`~ibrush.core.errors.IbrushError` naming the stroke and field.

The work is bounded before it starts: a pixel radius needs the points in front of the camera
(:func:`check_in_view`: behind it the radius would be about zero and the densified polyline
endless), and a polyline is densified to at most :data:`MAX_BRUSH_SAMPLES` samples
(:func:`densify` refuses more, naming the limit, before allocating them).
"""
from __future__ import annotations

import math
import uuid

import numpy as np

from ..core import budget
from ..core.cancel import checkpoint
from ..core.errors import IbrushError
from ..geometry.camera import Camera
from ..geometry.raycast import first_hits, surface_points
from .record import DEFAULT_RADIUS_PX, Stroke
from .surface import surface_index

#: weights below this are dropped from a stroke's coverage
MIN_WEIGHT = 1e-3
#: brush samples one densified polyline may have (one request's new segment, or one stroke re-covered
#: after a drag): samples lie half a brush radius apart, so this is a stroke 25,000 brush widths long
#: (a 5,000-pixel stroke with the smallest, 0.5-pixel brush); covering this many takes ~2.5 s on the
#: 2-core machine on the 30k-vertex statue (the closest surface points dominate)
MAX_BRUSH_SAMPLES = 50_000


def check_on_surface(scene, points, *, field: str = "points", tolerance: float = 0.01, what: str = "point"):
    """Closest surface points ``(p, face, bary)`` of ``points (n, 3)`` (world units), or an
    :class:`IbrushError` naming the first point farther than ``tolerance`` x the bounding-box
    diagonal from the surface (a point the browser did not ray cast onto the model, such as
    ``(1e5, 1e5, 1e5)``, is refused rather than silently moved onto the model)."""
    q = np.asarray(points, np.float64).reshape(-1, 3)
    if not np.isfinite(q).all():
        raise IbrushError(f"every {what} must be finite", field=field)
    p, f, b = surface_index(scene).closest_points(q)
    d = np.linalg.norm(p - q, axis=1)
    far = np.nonzero((d > tolerance * scene.bbox_diagonal()) | (f < 0))[0]
    if len(far):
        i = int(far[0])
        raise IbrushError(f"{what} {i} ({', '.join(f'{x:.6g}' for x in q[i])}) is not on the model's surface "
                          f"({d[i]:.3g} world units from it; at most {tolerance * scene.bbox_diagonal():.3g})",
                          field=f"{field}[{i}]" if len(q) > 1 else field)
    return p, f, b


def check_in_view(camera: Camera, points, *, field: str = "points", image_margin: float | None = None,
                  what: str = "point") -> None:
    """An :class:`IbrushError` naming the first of ``points (n, 3)`` that ``camera`` does not see:
    not in front of it (its depth along the view axis at most 1e-3 of its distance: more than 89.94 degrees
    off the axis, whatever the scene's scale; a 1e-4-wide scan is painted from 3e-4 away, inside the
    default ``near_clip``), or, with ``image_margin``, projected
    outside the image grown on every side by that fraction of its longer side. A brush radius in
    pixels means nothing behind the camera (:func:`world_radii` would make it ~1e-12 world units)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if not len(p):
        return
    col, row, z = camera.project(p)
    near = 1e-3 * np.linalg.norm(p - np.asarray(camera.origin, np.float64), axis=1)
    bad = ~(z > near)
    if image_margin is not None:
        m = float(image_margin) * max(camera.width, camera.height)
        with np.errstate(invalid="ignore"):
            bad |= ~((col >= -m) & (col <= camera.width + m) & (row >= -m) & (row <= camera.height + m))
    far = np.nonzero(bad)[0]
    if len(far):
        i = int(far[0])
        where = ("behind the camera" if not z[i] > near[i] else
                 f"outside its {camera.width} x {camera.height} image (pixel {col[i]:.0f}, {row[i]:.0f})")
        raise IbrushError(f"the camera does not see {what} {i} ({', '.join(f'{x:.6g}' for x in p[i])}): it is "
                          f"{where}; paint with the camera the points were picked in",
                          field=f"{field}[{i}]" if len(p) > 1 else field)


def world_radii(points, camera: Camera, radius: float, units: str) -> np.ndarray:
    """Brush radius in world units at each point ``(m, 3)``: ``radius`` itself for ``"world"``;
    for ``"pixels"``, the world size of ``radius`` pixels at the point's depth in ``camera``."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if units == "world":
        return np.full(len(p), float(radius))
    _, _, z = camera.project(p)
    t = math.tan(math.radians(camera.x_fov()) / 2)
    return float(radius) * 2.0 * np.maximum(z, 1e-9) * t / camera.width


def densify(points, spacing, *, max_points: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Insert points along a polyline ``(m, d)`` so that consecutive points are at most
    ``spacing`` apart (scalar or per point ``(m,)``); returns ``(points, source index (n,))``
    where ``source`` is the index of the segment start each new point came from.

    The count is known before anything is made: over ``max_points`` (default
    :data:`MAX_BRUSH_SAMPLES`) it is an :class:`IbrushError` naming the limit, and the arrays are
    checked against the memory budget (:func:`ibrush.core.budget.require`)."""
    p = np.asarray(points, np.float64)
    if len(p) < 2:
        return p.copy(), np.zeros(len(p), np.int64)
    limit = MAX_BRUSH_SAMPLES if max_points is None else int(max_points)
    sp = np.broadcast_to(np.asarray(spacing, np.float64), (len(p),))
    seg = p[1:] - p[:-1]
    L = np.linalg.norm(seg, axis=1)
    step = np.maximum(np.minimum(sp[:-1], sp[1:]), 1e-12)
    with np.errstate(over="ignore", invalid="ignore"):
        want = np.ceil(L / step)
    total = 1.0 + float(np.sum(np.maximum(want, 1.0)))
    if not np.isfinite(total) or total > limit:
        raise IbrushError(f"the stroke needs {total:,.0f} brush samples (one every half brush radius along it), "
                          f"over the limit of {limit:,} per stroke: paint a shorter stroke or use a larger brush",
                          field="points")
    n = np.maximum(want, 1.0).astype(np.int64)
    budget.require(int(n.sum() + 1) * (p.shape[1] * 8 * 4 + 8), "the stroke's brush samples")
    src = np.repeat(np.arange(len(seg), dtype=np.int64), n)
    # the parameter of each new point along its segment: 1/n, 2/n, ..., 1
    first = np.cumsum(n) - n
    k = np.arange(len(src), dtype=np.int64) - first[src] + 1
    t = (k / n[src])[:, None]
    out = p[src] + t * seg[src]
    return np.concatenate([p[:1], out]), np.concatenate([np.zeros(1, np.int64), src])


def cover(scene, points, faces, radii, *, bary=None, camera: Camera | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Vertices painted by a brush of world radius ``radii (m,)`` swept along surface points
    ``points (m, 3)`` lying on triangles ``faces (m,)``.

    A vertex is covered when it lies within the radius of a sample point and on the same side
    of the surface (its normal within 90 degrees of the surface normal at that point, so that
    the other side of a thin part is not painted). Weight: 1 within half the radius, a raised
    cosine down to 0 at the radius. Every sample also paints its triangle's nearest vertex,
    so a brush smaller than the triangles still paints something. With ``camera``, only
    vertices that camera sees are covered (facing it and not occluded: a ray from the vertex,
    offset along its normal, reaches the camera), as when painting on the screen.

    Returns ``(vertex_ids (k,) int64 sorted, weights (k,) float64 in (0, 1])``.
    """
    idx = surface_index(scene)
    p = np.asarray(points, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1)
    r = np.asarray(radii, np.float64).reshape(-1)
    ok = f >= 0
    if not ok.any():
        return np.zeros(0, np.int64), np.zeros(0)
    p, f, r = p[ok], f[ok], r[ok]
    if bary is None:
        bary = idx.barycentric_on(f, p)
    else:
        bary = np.asarray(bary, np.float64).reshape(-1, 3)[ok]
    n_p = idx.normals_at(f, bary)
    lists = idx.tree.query_ball_point(p, r)
    vv, dd = [], []
    for i, lst in enumerate(lists):
        if i % 4096 == 0:
            checkpoint()  # a long stroke is stoppable (ibrush.core.cancel)
        if not lst:
            continue
        lst = np.asarray(lst, np.int64)
        keep = idx.N[lst] @ n_p[i] > 0.0
        lst = lst[keep]
        vv.append(lst)
        dd.append(np.linalg.norm(idx.V[lst] - p[i], axis=1) / r[i])
    # the nearest vertex of each sample's triangle
    near = idx.F[f, np.argmax(bary, axis=1)]
    vv.append(near)
    dd.append(np.zeros(len(near)))
    v = np.concatenate(vv)
    d = np.concatenate(dd)
    uniq, inv = np.unique(v, return_inverse=True)
    dmin = np.full(len(uniq), np.inf)
    np.minimum.at(dmin, inv, d)
    t = np.clip((dmin - 0.5) / 0.5, 0.0, 1.0)
    w = 0.5 * (1.0 + np.cos(np.pi * t))
    keep = w >= MIN_WEIGHT
    uniq, w = uniq[keep], w[keep]
    if camera is not None and len(uniq):
        vis = seen_from(scene, uniq, camera)
        uniq, w = uniq[vis], w[vis]
    return uniq, w


def seen_from(scene, vertex_ids, camera: Camera) -> np.ndarray:
    """Which of ``vertex_ids`` the camera sees: facing it and unoccluded, ``(k,)`` bool."""
    ids = np.asarray(vertex_ids, np.int64)
    P = scene.vertices[ids].astype(np.float64)
    N = scene.normals[ids].astype(np.float64)
    wo = camera.view_directions(P)
    facing = np.einsum("ij,ij->i", wo, N) > 0
    out = np.zeros(len(ids), bool)
    if facing.any():
        eps = 1e-4 * scene.bbox_diagonal()
        o = P[facing] + eps * N[facing]
        dist = np.linalg.norm(np.asarray(camera.origin)[None] - o, axis=1)
        t, _ = first_hits(scene, o, wo[facing])
        out[facing] = ~(t < dist)
    return out


def _new_id(prefix="s") -> str:
    return f"{prefix}{uuid.uuid4().hex[:10]}"


# --------------------------------------------------------------------------- constructors
def from_screen(scene, camera: Camera, screen_points, color, brush: str = "diffuse", *,
                radius: float = DEFAULT_RADIUS_PX, radius_units: str = "pixels", id: str | None = None,
                enabled: bool = True) -> Stroke:
    """A stroke painted on the screen: ``screen_points (m, 2)`` in pixels (column, row; origin
    top-left, pixel centres at k + 0.5) of ``camera``.

    The polyline is densified to half a brush radius in screen space, ray cast onto the mesh
    (:func:`ibrush.geometry.raycast.surface_points`); samples that miss the object are skipped.
    Raises :class:`IbrushError` if every sample misses.
    """
    sid = id or _new_id()
    s = np.asarray(screen_points, np.float64).reshape(-1, 2)
    if len(s) == 0 or not np.isfinite(s).all():
        raise IbrushError(f"stroke '{sid}': screen polyline must be a non-empty list of finite [col, row]",
                          field="screen")
    spacing = 0.5 * radius if radius_units == "pixels" else 2.0
    dense, _ = densify(s, max(spacing, 0.5))
    o, d = camera.pixel_rays(dense[:, 0], dense[:, 1])
    p, prim, bary = surface_points(scene, o, d)
    hit = prim >= 0
    if not hit.any():
        raise IbrushError(f"stroke '{sid}': the stroke misses the object (no screen point hits the mesh)",
                          field="screen")
    p, prim, bary = p[hit], prim[hit], bary[hit]
    radii = world_radii(p, camera, radius, radius_units)
    ids, w = cover(scene, p, prim, radii, bary=bary, camera=camera)
    if len(ids) == 0:
        raise IbrushError(f"stroke '{sid}': the brush covers no vertex the camera sees", field="screen")
    return Stroke(sid, ids, w, color, brush, camera, p, radius, radius_units, enabled, prim, s)


def from_world_points(scene, points, color, brush: str = "diffuse", *, camera: Camera | None = None,
                      radius: float | None = None, radius_units: str = "world", id: str | None = None,
                      enabled: bool = True) -> Stroke:
    """A stroke from world-space points ``(m, 3)`` near the surface: they are projected onto the
    closest surface points, the polyline densified to half a radius, and the brush swept along.

    ``radius`` defaults to twice the mean edge length of the mesh (world units); ``camera``
    to the scene's camera.
    """
    sid = id or _new_id()
    cam = camera or scene.camera
    q = np.asarray(points, np.float64).reshape(-1, 3)
    if len(q) == 0 or not np.isfinite(q).all():
        raise IbrushError(f"stroke '{sid}': points must be a non-empty list of finite [x, y, z]", field="points")
    idx = surface_index(scene)
    if radius is None:
        radius, radius_units = 2.0 * idx.mean_edge, "world"
    p, f, b = idx.closest_points(q)
    if radius_units == "pixels":
        check_in_view(cam, p, image_margin=0.5)
    radii = world_radii(p, cam, radius, radius_units)
    dense, _ = densify(p, 0.5 * radii)
    dp, df, db = idx.closest_points(dense)
    ids, w = cover(scene, dp, df, world_radii(dp, cam, radius, radius_units), bary=db)
    return Stroke(sid, ids, w, color, brush, cam, p, radius, radius_units, enabled, f)


def from_vertices(scene, vertex_ids, color, brush: str = "diffuse", *, weights=None, camera: Camera | None = None,
                  id: str | None = None, radius: float | None = None, radius_units: str = "world",
                  enabled: bool = True) -> Stroke:
    """A stroke painting exactly the given vertices (weights default to 1); its polyline is the
    vertex positions. Raises :class:`IbrushError` for ids outside the mesh."""
    sid = id or _new_id()
    ids = np.asarray(vertex_ids).reshape(-1)
    check_vertex_ids(scene, ids, sid)
    ids = ids.astype(np.int64)
    w = np.ones(len(ids)) if weights is None else weights
    idx = surface_index(scene)
    faces = np.array([idx.vertex_faces(v)[0] if len(idx.vertex_faces(v)) else -1 for v in ids], np.int64)
    return Stroke(sid, ids, w, color, brush, camera or scene.camera, scene.vertices[ids].astype(np.float64),
                  radius if radius is not None else idx.mean_edge, radius_units, enabled, faces)


def check_vertex_ids(scene, ids, stroke_id="?", file=None, field="vertices") -> None:
    ids = np.asarray(ids).reshape(-1)
    if len(ids) == 0:
        raise IbrushError(f"stroke '{stroke_id}': no vertices", file=file, field=field)
    if not np.issubdtype(ids.dtype, np.integer):
        if not np.all(np.isfinite(ids)) or np.any(ids != np.round(ids)):
            raise IbrushError(f"stroke '{stroke_id}': vertex ids must be integers", file=file, field=field)
    bad = (ids < 0) | (ids >= scene.n_vertices)
    if bad.any():
        raise IbrushError(f"stroke '{stroke_id}': vertex id {int(ids[bad][0])} is outside the mesh "
                          f"(it has {scene.n_vertices} vertices)", file=file, field=field)


def recover(scene, stroke: Stroke, *, points=None, faces=None, radius=None, radius_units=None) -> Stroke:
    """The stroke re-projected onto the vertices it covers now (after its points, faces or
    radius changed): the polyline is densified to half a radius and the brush swept again.
    A stroke painted on the screen keeps covering only vertices its camera sees (unless none
    are, then the geometric coverage is kept and the solver reports it unreachable)."""
    idx = surface_index(scene)
    pts = stroke.points if points is None else np.asarray(points, np.float64)
    rad = stroke.radius if radius is None else radius
    units = stroke.radius_units if radius_units is None else radius_units
    if units == "pixels":  # a pixel radius needs depth: the points may leave the image, not go behind the camera
        check_in_view(stroke.camera, pts, what="moved point")
    radii = world_radii(pts, stroke.camera, rad, units)
    dense, _ = densify(pts, 0.5 * radii)
    dp, df, db = idx.closest_points(dense)
    dr = world_radii(dp, stroke.camera, rad, units)
    ids, w = cover(scene, dp, df, dr, bary=db, camera=stroke.camera if stroke.screen is not None else None)
    if len(ids) == 0:  # nothing the camera sees: keep the geometric coverage (reported unreachable)
        ids, w = cover(scene, dp, df, dr, bary=db)
    if faces is None:
        _, faces, _ = idx.closest_points(pts)
    return stroke.replace(vertex_ids=ids, weights=w, points=pts, faces=faces, radius=rad, radius_units=units)


#: a saved stroke point farther than this fraction of the mesh's bounding-box diagonal from the surface of
#: the mesh it is opened on cannot be placed there (:func:`recover_on_mesh`)
MAX_MOVE = 0.02


def recover_on_mesh(scene, strokes, *, what: str = "session") -> tuple[list, list]:
    """Strokes saved on another preparation of ``scene``'s mesh (its ``mesh_hash`` differs: a newer
    loader made the winding consistent, merged vertices, ...) placed on this one: each stroke's world
    points go to their closest surface points and its brush is swept again from its own camera
    (:func:`recover`; the saved vertex ids are not used), so a session or stroke file survives an
    upgrade. Returns ``(strokes, moves)``: per stroke, the largest distance a point moved (scene
    units; :func:`recovery_warning` says it). A stroke whose points lie farther than :data:`MAX_MOVE`
    of the bounding-box diagonal from this surface cannot be placed: an :class:`IbrushError` (the
    file belongs to another mesh)."""
    idx = surface_index(scene)
    diag = _diagonal(scene)
    out, moves = [], []
    for s in strokes:
        pts = np.asarray(s.points, np.float64).reshape(-1, 3)
        if len(pts) == 0:
            raise IbrushError(f"the {what} belongs to another mesh, and stroke '{s.id}' has no points to place "
                              "it by")
        cp, faces, _ = idx.closest_points(pts)
        move = float(np.linalg.norm(cp - pts, axis=1).max())
        if not move <= MAX_MOVE * diag:
            raise IbrushError(f"the {what} belongs to another mesh: stroke '{s.id}' lies {move:.3g} from this "
                              f"surface ({100 * move / diag:.1f} % of its size)")
        out.append(recover(scene, s.replace(vertex_ids=np.zeros(0, np.int64), weights=np.zeros(0)), points=cp,
                           faces=faces))
        moves.append(move)
    return out, moves


def recovery_warning(scene, strokes, moves, what: str = "session") -> str:
    """The one warning of a file whose ``strokes`` :func:`recover_on_mesh` re-covered (``moves``:
    theirs; the versions of one stroke in a history count once, by its id)."""
    diag = _diagonal(scene)
    per: dict = {}
    for s, m in zip(strokes, moves):
        per[s.id] = max(per.get(s.id, 0.0), m)
    moves = list(per.values())
    top = max(moves, default=0.0)
    n_moved = sum(m > 1e-7 * diag for m in moves)
    return (f"the mesh changed since this {what} was saved (its mesh_hash differs): {len(moves)} strokes "
            f"re-covered from their points and cameras, {n_moved} of them moved, by at most {top:.3g} "
            f"({100 * top / diag:.2g} % of the mesh's size)")


def _diagonal(scene) -> float:
    return float(np.linalg.norm(np.ptp(np.asarray(scene.vertices, np.float64), axis=0)))
