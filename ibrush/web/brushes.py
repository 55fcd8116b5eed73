"""Adapter between the web app and the stroke, solver and rotation modules (issue 3):
:mod:`ibrush.strokes`, :mod:`ibrush.solve`, :mod:`ibrush.rotation`.

Everything the server needs from them goes through this module, so the server depends on a
handful of calls only:

* strokes as stored in a session document (:class:`ibrush.strokes.Stroke`, immutable) and
  their JSON form (``Stroke.to_dict`` with coverage, parsed back with the stroke-file parser);
* painting: a stroke starts from the surface points the browser ray cast, in the page's camera,
  with a brush radius in canvas pixels; it grows incrementally (only the new segment is
  re-covered, merged by the maximum weight, which equals re-covering the whole polyline);
* the solve (:class:`ibrush.solve.Solver`, one per session and base grid, warm-started);
* the view transfer of the display (the solver's cached views, so painting from the current
  view reuses the rows the display already has);
* the rotation tool (:class:`ibrush.rotation.RotationDrag`).
"""
from __future__ import annotations

import weakref

import numpy as np

from ..errors import IbrushError


def available() -> bool:
    try:
        import ibrush.solve  # noqa: F401
        import ibrush.strokes  # noqa: F401
    except ImportError:
        return False
    return True


def rotation_available() -> bool:
    try:
        import ibrush.rotation  # noqa: F401
    except ImportError:
        return False
    return True


# ----------------------------------------------------------------------------- stroke records
def copy_stroke(s):
    return s  # Stroke is immutable


def stroke_to_dict(s) -> dict:
    return s.to_dict(include_coverage=True)


def stroke_from_dict(d, scene=None):
    """One saved stroke (``Stroke.to_dict`` form) for ``scene``, validated by the stroke-file
    parser of :mod:`ibrush.strokes` (schema, vertex ids inside the mesh, finite colours)."""
    from ..strokes import strokes_from_dict

    if scene is None:
        raise IbrushError("strokes need the scene to be loaded", field="strokes")
    f = {"format": "ibrush-strokes", "version": 1,
         "scene": {"name": scene.name, "mesh_hash": scene.mesh_hash, "n_vertices": scene.n_vertices},
         "strokes": [d]}
    strokes, _ = strokes_from_dict(f, scene)
    return strokes[0]


_geometry_cache = weakref.WeakKeyDictionary()


def _stroke_geometry(s, scene) -> dict:
    """The polyline to draw (at most ~400 points) with a normal per point (mean of the vertex
    normals of the triangle it lies on), cached per stroke object (strokes are immutable)."""
    g = _geometry_cache.get(s)
    if g is not None:
        return g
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
    from ..strokes import world_radii

    rw = float(np.mean(world_radii(P, s.camera, s.radius, s.radius_units))) if len(P) else 0.0
    g = {"points": P[idx].round(6).tolist(), "normals": normals, "radius_world": rw}
    _geometry_cache[s] = g
    return g


def stroke_public(s, tonemap, result=None, scene=None) -> dict:
    """What the page shows of a stroke: polyline (thinned for drawing), colour, state."""
    from .state import camera_to_request

    out = {"id": s.id, "brush": s.brush, "hdr": [float(x) for x in s.color], "enabled": s.enabled,
           **_stroke_geometry(s, scene), "n_vertices": s.n_vertices,
           "radius": float(s.radius), "radius_units": s.radius_units, "camera": camera_to_request(s.camera)}
    if result is not None:
        out["residual"] = None if not np.isfinite(result.relative) else float(result.relative)
        out["status"] = result.status
        out["rendered"] = [float(x) for x in result.rendered]
        out["unreachable"] = result.status == "unreachable"
    return out


# ----------------------------------------------------------------------------- painting
def new_stroke(scene, sid: str, brush: str, color, radius_px: float, points, camera, screen=None):
    """A stroke from surface points ``(m, 3)`` the browser ray cast, painted from ``camera``
    (an ibrush Camera) with a brush of ``radius_px`` canvas pixels."""
    from ..strokes import from_world_points

    s = from_world_points(scene, np.asarray(points, np.float64), np.asarray(color, np.float64), brush,
                          camera=camera, radius=float(radius_px), radius_units="pixels", id=sid)
    if screen is not None:
        s = s.replace(screen=np.asarray(screen, np.float64).reshape(-1, 2))
    return s


def extend_stroke(scene, stroke, points, screen=None):
    """``stroke`` with surface points appended; only the new segment is covered and merged."""
    from ..strokes import cover, densify, surface_index, world_radii

    idx = surface_index(scene)
    q = np.asarray(points, np.float64).reshape(-1, 3)
    p, f, _ = idx.closest_points(q)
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
    """The stroke dragged along the surface (§4.3): the edge nearest ``grab_point`` follows
    ``target``, the rest walks the surface (``ibrush.strokes.move_stroke``)."""
    from ..strokes import move_stroke, nearest_edge

    edge = nearest_edge(stroke, np.asarray(grab_point, np.float64))
    return move_stroke(scene, stroke, edge, np.asarray(target, np.float64), camera=camera)


# ----------------------------------------------------------------------------- solving
class Painter:
    """A session's solver (one per base grid) and the view transfers of its display."""

    def __init__(self, loaded):
        self.loaded = loaded
        self.solver = None
        self._base_key = None

    def solver_for(self, base):
        """The Solver whose base grid is the first ``base.n_base`` lobes of ``base``."""
        from ..solve import Solver

        nb = base.n_base if 0 < base.n_base <= base.n else base.n
        key = (base.centres[:nb].tobytes(), base.bandwidths[:nb].tobytes())
        if self.solver is None or key != self._base_key:
            self.solver = Solver(self.loaded.scene, self.loaded.engine, base=base, count=nb, max_views=3)
            self._base_key = key
        return self.solver

    def solve(self, doc):
        """Solve the document's strokes on its base grid. Returns ``(lighting, solution)``;
        with no enabled stroke the lighting is the document's base lighting."""
        base = doc.base_lighting if doc.base_lighting is not None else doc.lighting
        if not any(s.enabled and s.n_vertices for s in doc.strokes):
            sol = self.solver_for(base).solve(doc.strokes) if doc.strokes else None
            return base.copy(), sol
        sol = self.solver_for(base).solve(doc.strokes)
        L = sol.lighting
        L.name = "painted"
        return L, sol

    def view_transfer(self, eye, lighting):
        return self.solver_for(lighting).view_transfer(np.asarray(eye, np.float64), lighting)


class Result:
    """How well the lighting renders one stroke (what the stroke list shows): ``rendered``
    (brush-weighted mean radiance over the reachable vertices), ``relative`` (RMS error over
    them / |target|), ``status`` ("ok", "partial", "unreachable", "disabled")."""

    def __init__(self, rendered, relative, status):
        self.rendered, self.relative, self.status = rendered, relative, status


def stroke_results(painter: Painter, strokes, lighting) -> dict:
    """Per-stroke results computed from the display's view transfers (a vertex is reachable
    when its row of T' from the stroke's view is not all zero), so the stroke list reports exactly
    what the page shows under the current lighting -- also after a rotation or an undo, when the
    last solve's own report (``Solution.results``) describes another lighting."""
    out = {}
    for s in strokes:
        if not s.enabled or not s.n_vertices:
            out[s.id] = Result(np.zeros(3), float("nan"), "disabled" if not s.enabled else "empty")
            continue
        vt = painter.view_transfer(s.eye, lighting)
        ids = s.vertex_ids
        reach = np.zeros(len(ids), bool)
        for comp in vt.components:
            reach |= np.abs(comp[ids]).max(1) > 0
        if not reach.any():
            out[s.id] = Result(np.zeros(3), 1.0, "unreachable")
            continue
        I = vt.radiance(lighting.coeffs)[ids[reach]].astype(np.float64)
        w = s.weights[reach]
        rendered = (w[:, None] * I).sum(0) / w.sum()
        rms = np.sqrt((w[:, None] * (I - s.color) ** 2).sum(0) / w.sum())
        nb = np.linalg.norm(s.color)
        rel = float(np.linalg.norm(rms) / nb) if nb > 0 else float(np.linalg.norm(rms))
        out[s.id] = Result(rendered, rel, "ok" if reach.all() else "partial")
    return out


def retarget(painter: Painter, strokes, lighting) -> list:
    """Every enabled stroke recoloured to the brush-weighted mean radiance it shows under
    ``lighting`` from its own view (what :meth:`ibrush.session.Session.end_rotation` does), so
    that the next solve keeps a rotation instead of undoing it."""
    out = []
    for s in strokes:
        if s.enabled and s.n_vertices:
            I = painter.view_transfer(s.eye, lighting).radiance(lighting.coeffs)[s.vertex_ids].astype(np.float64)
            c = (s.weights[:, None] * I).sum(0) / s.weights.sum()
            out.append(s.recolored(np.maximum(c, 0.0)))
        else:
            out.append(s)
    return out


def rotation_drag(loaded, eye, lighting, face: int, bary):
    """A rotation-tool drag grabbed at the surface point (face, bary) (§4.4)."""
    from ..rotation import RotationDrag

    return RotationDrag(loaded.engine, np.asarray(eye, np.float64), lighting, (int(face), np.asarray(bary, float)))
