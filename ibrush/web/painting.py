"""Painting in the web app: strokes from what the page sends, and a stroke as the page shows it.

* :func:`new_stroke` / :func:`extend_stroke`: a stroke starts from the surface points the browser
  ray cast, in the page's camera, with a brush radius in canvas pixels; it grows incrementally
  (only the new segment is re-covered, merged by the maximum weight, which equals re-covering
  the whole polyline) -- :mod:`ibrush.strokes.painting` does the covering;
* :func:`move`: the stroke dragged along the surface (§4.3, :func:`ibrush.strokes.dragging.move_stroke`);
* :func:`stroke_public`: its polyline (thinned for drawing, with normals), colour and per-stroke
  result for the page.

Solving, re-targeting after a rotation, the rotation tool and the per-stroke results are the
session's (:class:`ibrush.session.model.Session`).
"""
from __future__ import annotations

import numpy as np

from ..core.cache import bounded_cache
from ..core.tonemap import brightness_warning as warn
from ..core.tonemap import readable_delta
from ..geometry.camera import to_request as camera_to_request
from ..strokes.dragging import move_stroke, nearest_edge
from ..strokes.painting import check_in_view, check_on_surface, cover, densify, from_world_points, world_radii
from ..strokes.surface import surface_index

#: id(stroke) -> (stroke, geometry): the entry holds the stroke, so its id is not reused while it is cached
_geometry_cache = bounded_cache(2048)


def _stroke_geometry(s, scene) -> dict:
    """The polyline to draw (at most ~400 points) with a normal per point (mean of the vertex
    normals of the triangle it lies on), cached per stroke object (strokes are immutable)."""
    return _geometry_cache.get_or_make(id(s), lambda: (s, _geometry(s, scene)))[1]


def _geometry(s, scene) -> dict:
    P = np.asarray(s.points)
    step = max(1, len(P) // 400)
    idx = np.arange(0, len(P), step)
    if len(P) and idx[-1] != len(P) - 1:
        idx = np.append(idx, len(P) - 1)
    normals = None
    if scene is not None and len(P):
        f = np.asarray(s.faces)[idx]
        ok = (f >= 0) & (f < len(scene.faces))
        n = np.zeros((len(idx), 3))
        n[ok] = scene.normals[scene.faces[f[ok]]].astype(np.float64).sum(1)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        normals = n.round(5).tolist()

    rw = float(np.mean(world_radii(P, s.camera, s.radius, s.radius_units))) if len(P) else 0.0
    return {"points": P[idx].round(6).tolist(), "normals": normals, "radius_world": rw}


def stroke_public(s, tonemap, result=None, scene=None) -> dict:
    """What the page shows of a stroke: polyline (thinned for drawing), colour, state."""
    out = {"id": s.id, "brush": s.brush, "hdr": [float(x) for x in s.color], "enabled": s.enabled,
           **_stroke_geometry(s, scene), "n_vertices": s.n_vertices,
           "radius": float(s.radius), "radius_units": s.radius_units, "camera": camera_to_request(s.camera)}
    if result is not None:
        out["residual"] = None if not np.isfinite(result.relative) else float(result.relative)
        out["delta"] = readable_delta(s.color, result.rendered, result.relative)
        out["status"] = result.status
        out["rendered"] = [float(x) for x in result.rendered]
        out["unreachable"] = result.status == "unreachable"
    return out


# ----------------------------------------------------------------------------- painting
def new_stroke(scene, sid: str, brush: str, color, radius_px: float, points, camera, screen=None):
    """A stroke from surface points ``(m, 3)`` the browser ray cast, painted from ``camera``
    (an ibrush Camera) with a brush of ``radius_px`` canvas pixels."""
    check_on_surface(scene, points)
    s = from_world_points(scene, np.asarray(points, np.float64), np.asarray(color, np.float64), brush,
                          camera=camera, radius=float(radius_px), radius_units="pixels", id=sid)
    if screen is not None:
        s = s.replace(screen=np.asarray(screen, np.float64).reshape(-1, 2))
    return s


def brightness_warning(stroke, radiance) -> str | None:
    """:func:`ibrush.core.tonemap.brightness_warning` for a new stroke against the display radiance
    ``(n, 3)`` it is painted on (brush-weighted mean over its vertices), before it is solved; a
    specular stroke's says what it changes (the highlight, through a lobe of its own), so it is not
    the diffuse stroke's text again (which the page counts as one toast, "(x2)": issue 23)."""
    ids = np.asarray(stroke.vertex_ids)
    if len(ids) == 0:
        return None
    w = np.asarray(stroke.weights, np.float64)
    now = (np.asarray(radiance, np.float64)[ids] * w[:, None]).sum(0) / max(w.sum(), 1e-300)
    msg = warn(stroke.color, now)
    if msg is None or stroke.brush != "specular":
        return msg
    return "specular stroke: " + msg.replace("the lighting will", "the highlight's light (a lobe of its own) will")


def extend_stroke(scene, stroke, points, screen=None):
    """``stroke`` with surface points appended; only the new segment is covered and merged."""
    idx = surface_index(scene)
    q = np.asarray(points, np.float64).reshape(-1, 3)
    p, f, _ = check_on_surface(scene, q)
    if stroke.radius_units == "pixels":
        check_in_view(stroke.camera, p, image_margin=0.5)
    seg = np.vstack([stroke.points[-1:], p]) if len(stroke.points) else p
    radii = world_radii(seg, stroke.camera, stroke.radius, stroke.radius_units)
    dense, _ = densify(seg, 0.5 * radii)
    dp, df, db = idx.closest_points(dense)
    ids, w = cover(scene, dp, df, world_radii(dp, stroke.camera, stroke.radius, stroke.radius_units), bary=db)
    all_ids = np.concatenate([stroke.vertex_ids, ids])
    all_w = np.concatenate([stroke.weights, w])
    uniq, inv = np.unique(all_ids, return_inverse=True)
    wm = np.zeros(len(uniq))
    np.maximum.at(wm, inv, all_w)
    changes = dict(vertex_ids=uniq, weights=wm, points=np.vstack([stroke.points, p]),
                   faces=np.concatenate([stroke.faces, f]))
    if screen is not None:
        sc = np.asarray(screen, np.float64).reshape(-1, 2)
        changes["screen"] = sc if stroke.screen is None else np.vstack([stroke.screen, sc])
    return stroke.replace(**changes)


def move(scene, stroke, grab_point, target, camera):
    """The stroke dragged along the surface (§4.3): the point of the edge nearest ``grab_point``
    that is nearest it (where the cursor took the stroke) goes to ``target``, the rest follows as
    one piece (``ibrush.strokes.dragging.move_stroke``)."""
    check_on_surface(scene, [target], field="to", what="target")
    q = np.asarray(grab_point, np.float64)
    edge = nearest_edge(stroke, q)
    P = np.asarray(stroke.points, np.float64)
    anchor = None
    if len(P) > 1:
        a, b = P[edge], P[edge + 1]
        t = float(np.clip(np.dot(q - a, b - a) / max(float(np.dot(b - a, b - a)), 1e-300), 0.0, 1.0))
        anchor = a + t * (b - a)
    return move_stroke(scene, stroke, edge, np.asarray(target, np.float64), camera=camera, anchor=anchor)
