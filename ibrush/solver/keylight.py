"""Key-light search: one sharp light (a sun) set by its effect, then the smooth part.

The user paints where the light should fall (``lit`` strokes) and where its shadow should be
(``shadow`` strokes), with the colours they want there, plus any other strokes; this module finds
the sun's direction, size and power and the smooth L-SRBF part that, together, give those colours:

1. **search**: every candidate direction of an icosphere (default 10,242, ~2 degrees apart) is
   scored by ray-cast visibility (:func:`ibrush.engine.visibility.cast` against the scene's mesh, from each
   painted vertex): the fraction of lit-stroke vertices the direction reaches (facing it and
   unoccluded) plus the fraction of shadow-stroke vertices it does not reach, brush-weighted and
   averaged over the strokes. The best-scoring directions are the consistent ones.
2. **fit**: for each consistent candidate, the colours of *all* strokes are fitted by a
   non-negative least squares over ``[sun column, smooth columns]`` (the sun's column: each stroke's
   brush-weighted ``f_r cos V`` toward the direction times the disc's solid angle, so its
   coefficient is the disc's radiance; the smooth columns: the 162 L-SRBFs through the exact
   per-stroke transfer of :class:`ibrush.engine.stroke_transfer.StrokeTransfer`); the residual ranks them.
3. **refinement**: a local search on finer and finer rings of directions around the best
   (steps halving from the candidate spacing down to ``refine_to`` radians) with the same fit.
4. **size** (``fit_radius``, default on): the disc's angular radius by a bounded 1-D search of the
   same fit, now with each vertex's *penumbra* column: the disc's transfer averaged over
   :data:`DISC_SAMPLES` directions spread uniformly (in solid angle) over the cap, ray-cast like the
   rest. A log-spaced scan of ``radius_bounds`` (default 0.05 to 10 degrees, 17 radii) brackets the
   best radius and two zooms of 9 radii narrow the bracket to ~2 % (each scan one batch of rays); then
   the direction and the size are refined in turn (rings of directions with the disc's penumbra, a
   zoomed scan of radii within a factor of 2) until the direction stops moving. Only strokes in a penumbra (partly lit
   vertices, e.g. painted across the lit/shadow transition) tell sizes apart: when the best radius
   lowers the residual by less than :data:`SIZE_GAIN` (relative) against the user's radius, the
   user's radius is kept (``radius_fitted`` False), so sharp lit / shadow strokes leave the size alone;
   the direction is then still refined with the penumbra of the user's disc (kept if the residual
   falls), so a stroke in a narrow penumbra does not pull a point-sun fit off.

The user's angular radius (default :data:`ibrush.lighting.sharp.SUN_RADIUS`, a 0.5 degree sun) starts the
search and is kept when the strokes cannot tell sizes apart. The result
is a :class:`ibrush.lighting.model.Lighting` whose lobes are the smooth part and whose ``sharp`` list holds
the sun (:class:`ibrush.lighting.sharp.SharpLight`, kind ``"disc"``). :meth:`KeyLightSearch.solve` is the
search as a :class:`~ibrush.solver.protocol.LightingSolver` (the strokes, which of them are lit and which in
shadow), and :func:`set_key_light` makes it a session's edit.

Frames: world space, +Y up; directions point *toward* the light; colours linear HDR radiance.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..core.errors import IbrushError
from ..core.threads import SOLVER_BLAS_THREADS, blas_threads
from ..engine.stroke_transfer import StrokeTransfer, _diffuse_albedo
from ..engine.visibility import cast
from ..geometry import sphere
from ..geometry.ray_origins import ray_points
from ..geometry.raycast import scene_for
from ..lighting import srbf
from ..lighting.model import Lighting
from ..lighting.sharp import SUN_RADIUS, SharpLight, cap_solid_angle
from . import residuals as _res
from .nnls import nnls_gram
from .protocol import Solution
from .ringsearch import ring_search

#: directions per disc for its penumbra column (sunflower spiral, uniform in solid angle over the cap)
DISC_SAMPLES = 64
#: relative residual gain below which the size search keeps the user's radius: a penumbra stroke the
#: user's size cannot render cuts the residual by far more (a 2-degree sun on the statue: 5x); strokes
#: that no sun renders well (the fit 40 % off) gain a few % from any extra freedom, and keep the size
SIZE_GAIN = 0.2
#: default bounds of the size search (angular radius, radians)
RADIUS_BOUNDS = (np.deg2rad(0.05), np.deg2rad(10.0))


@dataclass
class KeyLightResult(Solution):
    """A key-light solve: a :class:`~ibrush.solver.protocol.Solution` whose ``lighting`` is the smooth
    lobes plus the sun (``sharp``) and whose ``results`` are the fit's, per stroke (the search fits each
    stroke's brush-weighted mean colour, so a result's ``rendered`` is that mean and its ``rms`` the
    error of the mean; what the engine renders at each vertex is ``Session.stroke_results``), and what the
    search found: ``direction (3,)`` unit, toward the sun; ``radiance (3,)`` the disc's radiance;
    ``radius`` its angular radius (radians); ``score`` the visibility agreement of the search, in [0, 1];
    ``residual`` the relative RMS of the fit over all strokes; ``rendered (m, 3)`` what each fitted stroke
    renders under ``lighting`` (lit, shadow, then the other strokes); ``radius_fitted``: the size search
    moved the radius off the user's. ``timings``: ``search``, ``fit``, ``refine``, ``size`` (seconds),
    ``candidates``, ``residual_user_radius``."""

    direction: np.ndarray = None
    radiance: np.ndarray = None
    radius: float = 0.0
    score: float = 0.0
    residual: float = 0.0
    rendered: np.ndarray = None
    radius_fitted: bool = False


class KeyLightSearch:
    """Find a key light from ``lit`` / ``shadow`` strokes (module docstring).

    ``scene``: :class:`ibrush.geometry.scene.Scene`; ``candidates``: icosphere size of the search;
    ``count``: smooth L-SRBFs; ``resolution``: cube-map resolution of the exact stroke transfer."""

    def __init__(self, scene, *, candidates: int = 10242, count: int = 162, resolution: int = 32):
        self.scene = scene
        self.candidates = sphere.icosphere_directions(candidates)
        self.spacing = float(np.arccos(np.clip(np.sort(self.candidates @ self.candidates[0])[-2], -1, 1)))
        self.transfer = StrokeTransfer(scene, resolution)
        self.smooth = Lighting.uniform(count)
        B = srbf.evaluate(self.transfer.directions, self.smooth.centres, self.smooth.bandwidths)
        self._B = B.astype(np.float32)

    # ------------------------------------------------------------------ pieces
    def _vertices(self, strokes):
        ids = np.unique(np.concatenate([s.vertex_ids for s in strokes])) if strokes else np.zeros(0, np.int64)
        return ids

    def reach(self, vertex_ids, directions) -> np.ndarray:
        """``(n, k)`` float: ``max(0, n . d)`` where direction ``d`` is unoccluded from the vertex, else 0."""
        sc = self.scene
        ids = np.asarray(vertex_ids, np.int64)
        D = np.asarray(directions, np.float64).reshape(-1, 3)
        N = sc.normals[ids].astype(np.float64)
        eps = 1e-4 * sc.bbox_diagonal()
        bits = cast(ray_points(sc, eps)[ids], N, scene_for(sc), D, eps, progress=False)
        vis = 1.0 - np.unpackbits(bits, axis=1, count=len(D)).astype(np.float64)
        return vis * np.maximum(N @ D.T, 0.0)

    def _brdf_scale(self, strokes, ids):
        """Per vertex ``f_r`` toward the light for a Lambertian part: albedo / pi ``(n, 3)``
        (the key light's column; glossy parts use their diffuse albedo approximation)."""
        out = np.zeros((len(ids), 3))
        part = self.scene.vertex_part[ids]
        for p in np.unique(part):
            a = _diffuse_albedo(self.scene.parts[int(p)].bsdf)
            out[part == p] = (a if a is not None else np.full(3, 0.5)) / np.pi
        return out

    def _stroke_mean(self, strokes, ids, per_vertex):
        """Brush-weighted mean over each stroke's vertices of ``per_vertex (n, ...)``: ``(m, ...)``."""
        pos = {int(v): i for i, v in enumerate(ids)}
        out = []
        for s in strokes:
            w = np.asarray(s.weights, np.float64)
            rows = per_vertex[[pos[int(v)] for v in s.vertex_ids]]
            out.append(np.tensordot(w / w.sum(), rows, axes=(0, 0)))
        return np.array(out)

    def score(self, lit, shadow, directions) -> np.ndarray:
        """Visibility agreement ``(k,)`` in [0, 1] of each direction with the lit / shadow strokes."""
        groups = [(s, True) for s in lit] + [(s, False) for s in shadow]
        ids = self._vertices([s for s, _ in groups])
        R = self.reach(ids, directions) > 0                       # (n, k)
        pos = {int(v): i for i, v in enumerate(ids)}
        total = np.zeros(len(directions))
        for s, want in groups:
            w = np.asarray(s.weights, np.float64)
            hit = R[[pos[int(v)] for v in s.vertex_ids]]
            frac = (w[:, None] * hit).sum(0) / w.sum()
            total += frac if want else 1.0 - frac
        return total / max(len(groups), 1)

    def disc_reach(self, vertex_ids, direction, radius, samples: int = DISC_SAMPLES) -> np.ndarray:
        """``(n,)``: the mean of :meth:`reach` over ``samples`` directions of the disc of angular
        ``radius`` around ``direction`` (its penumbra: 1 = the whole disc seen head-on, 0 = hidden)."""
        return self.reach(vertex_ids, disc_directions(direction, radius, samples)).mean(1)

    def fit(self, strokes, direction, radius):
        """NNLS of all strokes' colours on ``[sun, smooth lobes]`` for one direction.
        Returns ``(relative residual, sun radiance (3,), smooth coeffs (count, 3), rendered (m, 3))``."""
        ids = self._vertices(strokes)
        f = self._brdf_scale(strokes, ids)
        sun = self._stroke_mean(strokes, ids, f * self.reach(ids, direction[None])[:, :1]) * cap_solid_angle(radius)
        return self._fit_with(strokes, sun)

    def _smooth_rows(self, strokes):
        R = self.transfer.rows(strokes)                                   # (3, m, D)
        return np.einsum("cmd,dj->cmj", R, self._B).astype(np.float64)   # (3, m, count)

    def _fit_with(self, strokes, sun, smooth=None):

        A = self._smooth_rows(strokes) if smooth is None else smooth
        Y = np.array([s.color for s in strokes], np.float64)
        m = len(strokes)
        coeffs = np.zeros((A.shape[2], 3))
        sun_rad = np.zeros(3)
        rendered = np.zeros((m, 3))
        P = srbf.single_integral(self.smooth.bandwidths)
        for c in range(3):
            a = np.concatenate([sun[:, c:c + 1], A[c]], 1)
            abar = float((A[c].mean(0) / P).max()) + 1e-30
            quad = np.concatenate([[0.0], 1e-6 * (abar * P) ** 2])
            H = a.T @ a / m + np.diag(quad)
            x, _ = nnls_gram(H, a.T @ Y[:, c] / m)
            sun_rad[c], coeffs[:, c] = x[0], x[1:]
            rendered[:, c] = a @ x
        res = float(np.linalg.norm(rendered - Y) / max(np.linalg.norm(Y), 1e-30))
        return res, sun_rad, coeffs, rendered

    # ------------------------------------------------------------------ search
    def search(self, lit, shadow, others=(), **kw) -> KeyLightResult:
        """The key light for ``lit`` and ``shadow`` strokes (lists of :class:`ibrush.strokes.record.Stroke`,
        each with its target colour) and the smooth part for those and ``others``. Keywords:
        ``radius`` (the disc's angular radius, radians: the start of the size search and the size kept
        when the strokes cannot tell sizes apart), ``fit_radius`` (the size search, default True),
        ``radius_bounds`` (its bounds, radians), ``keep`` (score margin of the candidates that are
        fitted), ``max_fit``, ``refine_to`` (final step, radians)."""
        with blas_threads(SOLVER_BLAS_THREADS):   # many tiny products: threads only add overhead
            return self._search(lit, shadow, others, **kw)

    def _search(self, lit, shadow, others=(), *, radius: float = SUN_RADIUS, keep: float = 0.02,
                max_fit: int = 400, refine_to: float = np.deg2rad(0.1), fit_radius: bool = True,
                radius_bounds: tuple = RADIUS_BOUNDS) -> KeyLightResult:
        t0 = time.perf_counter()
        lit, shadow, others = [s for s in lit if s.enabled], [s for s in shadow if s.enabled], list(others)
        if not lit or not shadow:
            raise IbrushError("the key light needs at least one lit stroke and one shadow stroke", field="strokes")
        strokes = lit + shadow + [s for s in others if s.enabled]
        sc = self.score(lit, shadow, self.candidates)
        best = float(sc.max())
        cand = np.nonzero(sc >= best - keep)[0]
        if len(cand) > max_fit:
            cand = cand[np.argsort(sc[cand])[::-1][:max_fit]]
        t1 = time.perf_counter()
        ids = self._vertices(strokes)
        f = self._brdf_scale(strokes, ids)
        omega = cap_solid_angle(radius)
        smooth = self._smooth_rows(strokes)

        def evaluate(dirs):
            # the disc's penumbra at the user's radius (a vertex near the shadow edge is partly lit)
            K = DISC_SAMPLES
            disc = np.concatenate([disc_directions(q, radius, K) for q in dirs])
            reach = self.reach(ids, disc).reshape(len(ids), len(dirs), K).mean(2)      # (n, k)
            cols = self._stroke_mean(strokes, ids, f[:, :, None] * reach[:, None, :]) * omega  # (m, 3, k)
            return [self._fit_with(strokes, cols[:, :, k], smooth) for k in range(len(dirs))]

        fits = evaluate(self.candidates[cand])
        k = int(np.argmin([r[0] for r in fits]))
        d, fbest = self.candidates[cand[k]], fits[k]
        t2 = time.perf_counter()
        d, fbest, _ = ring_search(d, fbest, evaluate, self.spacing / 2, refine_to)
        t3 = time.perf_counter()
        fitted, start = False, None
        if fit_radius:
            d2, r2, f2, fitted, start = self._fit_size(strokes, ids, f, smooth, d, radius, radius_bounds, refine_to)
            if fitted or f2[0] < fbest[0]:   # else the point-sun fit of step 3 stands
                d, radius, fbest = d2, r2, f2
        t4 = time.perf_counter()
        res, sun_rad, coeffs, rendered = fbest
        L = Lighting(self.smooth.centres, self.smooth.bandwidths, coeffs, name="key light",
                     sharp=[SharpLight("disc", direction=d, radius=radius, radiance=sun_rad, name="key")])
        # the fit is on the strokes' means: each stroke's result is its fitted mean at every vertex
        results = [_res.result(s, np.broadcast_to(rendered[i], (s.n_vertices, 3)), None)
                   for i, s in enumerate(strokes)]
        return KeyLightResult(L, results, t4 - t0, n_painted=int(sum(s.n_vertices for s in strokes)),
                              timings={"search": t1 - t0, "fit": t2 - t1, "refine": t3 - t2, "size": t4 - t3,
                                       "candidates": int(len(cand)), "residual_user_radius": start},
                              direction=d, radiance=sun_rad, radius=float(radius),
                              score=float(self.score(lit, shadow, d[None])[0]), residual=res, rendered=rendered,
                              radius_fitted=fitted)

    def solve(self, strokes, *, warm: bool = True, fixed=(), lit=(), shadow=(), **kw) -> KeyLightResult:
        """The :class:`~ibrush.solver.protocol.LightingSolver` form of :meth:`search`: ``lit`` / ``shadow``
        are ids of ``strokes`` (where the sun should and should not reach; an unknown id is an
        :class:`IbrushError`), every other stroke feeds the smooth part. ``results`` in stroke order
        (disabled strokes reported, not fitted); ``fixed`` sharp lights are carried first in the
        lighting's ``sharp``, not fitted around; ``warm`` has no meaning here. ``kw``:
        :meth:`search`'s keywords."""
        strokes = list(strokes)
        by_id = {s.id: s for s in strokes}
        for sid in list(lit) + list(shadow):
            if sid not in by_id:
                raise IbrushError(f"no stroke with id '{sid}'", field="id")
        marked = set(lit) | set(shadow)
        res = self.search([by_id[i] for i in lit], [by_id[i] for i in shadow],
                          [s for s in strokes if s.id not in marked], **kw)
        fitted = {r.id: r for r in res.results}
        res.results = [fitted.get(s.id) or _res.inactive(s) for s in strokes]
        res.lighting.sharp = [x.copy() for x in fixed] + res.lighting.sharp
        return res

    def calibrate(self, res: KeyLightResult, front, lit) -> None:
        """Scale the found sun's radiance (per RGB channel, in place in ``res.lighting``) so that the
        engine's rendering of it gives the ``lit`` strokes what this search's model of it gives them:
        the search rates the disc on :data:`DISC_SAMPLES` visibility samples with a Lambertian BRDF,
        the engine (:meth:`ibrush.solver.front.StrokeFront.sharp_at_strokes` of ``front``: ray-cast
        visibility, the material's BRDF) renders it a few per cent apart, and a session's solves fit
        the lobes around the sun as the engine renders it: uncalibrated, the lobes made up that
        difference and lit the shadow strokes with it. The factor is clipped to ``[0.5, 2]``."""
        lit = [s for s in lit if s.n_vertices]
        if not lit or not res.lighting.sharp:
            return
        sun = res.lighting.sharp[-1]
        ids = self._vertices(lit)
        reach = self.reach(ids, disc_directions(sun.direction, sun.radius)).mean(1)
        model = self._stroke_mean(lit, ids, self._brdf_scale(lit, ids) * reach[:, None])
        model = model.sum(0) * cap_solid_angle(sun.radius) * np.asarray(sun.radiance, np.float64)
        got = np.zeros(3)
        for s, I in zip(lit, front.sharp_at_strokes(lit, [sun])):
            w = np.asarray(s.weights, np.float64)
            got += (w[:, None] * I).sum(0) / w.sum()
        k = np.clip(np.where(got > 0, model / np.where(got > 0, got, 1.0), 1.0), 0.5, 2.0)
        sun.radiance = np.asarray(sun.radiance, np.float64) * k
        res.radiance = sun.radiance.copy()

    def _fit_size(self, strokes, ids, f, smooth, d, radius, bounds, refine_to):
        """Step 4 of the module docstring: ``(direction, radius, fit, fitted, residual at the user's radius)``."""
        lo, hi = float(bounds[0]), float(bounds[1])
        if not 0 < lo < hi:
            raise IbrushError("radius bounds must be 0 < low < high", field="radius_bounds")
        r0 = float(np.clip(radius, lo, hi))

        K = DISC_SAMPLES

        def fit_many(pairs):
            """Fits for ``[(direction, radius)]``, their disc directions ray-cast in one batch."""
            dirs = np.concatenate([disc_directions(q, r, K) for q, r in pairs])
            reach = self.reach(ids, dirs).reshape(len(ids), len(pairs), K).mean(2)      # (n, k)
            cols = self._stroke_mean(strokes, ids, f[:, :, None] * reach[:, None, :])    # (m, 3, k)
            return [self._fit_with(strokes, cols[:, :, k] * cap_solid_angle(r), smooth)
                    for k, (_, r) in enumerate(pairs)]

        def fit_at(direction, r):
            return fit_many([(direction, r)])[0]

        def size_at(direction, a, b, n=9):
            """The best radius in ``exp([a, b])`` for ``direction``: an ``n``-point scan in log radius,
            then two zooms of 9 points into the bracket around the best (each scan one ray batch)."""
            best = None
            for _ in range(3):
                grid = np.linspace(a, b, n)
                fits = fit_many([(direction, float(np.exp(g))) for g in grid])
                k = int(np.argmin([x[0] for x in fits]))
                if best is None or fits[k][0] < best[1][0]:
                    best = (float(np.exp(grid[k])), fits[k])
                a, b, n = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)], 9
            return best

        base = fit_at(d, r0)
        r_best, best = size_at(d, np.log(lo), np.log(hi), 17)
        fitted = bool(best[0] < base[0] * (1.0 - SIZE_GAIN))
        if not fitted:   # the user's size; its direction is still refined with the disc's penumbra below
            r_best, best = float(radius), base
        for _ in range(3):   # alternate: the direction with the penumbra, then the size around it
            # (the direction is already refined to refine_to without the penumbra: start at 4 refine_to)
            d, best, moved = ring_search(d, best, lambda ring: fit_many([(q, r_best) for q in ring]),
                                         4.0 * refine_to, refine_to)
            if not moved or not fitted:
                break
            r_new, f_new = size_at(d, max(np.log(lo), np.log(r_best) - 0.7), min(np.log(hi), np.log(r_best) + 0.7))
            if f_new[0] < best[0]:
                r_best, best = r_new, f_new
        return d, r_best, best, fitted, base[0]


def disc_directions(direction, radius, samples: int = DISC_SAMPLES) -> np.ndarray:
    """``(samples, 3)`` unit directions spread uniformly in solid angle over the cap of angular
    ``radius`` around ``direction`` (a sunflower spiral: equal-area rings, golden-angle turns)."""
    d = np.asarray(direction, np.float64)
    t, b = sphere.tangent_frame(d)
    t, b = np.asarray(t).reshape(3), np.asarray(b).reshape(3)
    i = np.arange(samples) + 0.5
    cos_t = 1.0 - (i / samples) * (1.0 - np.cos(radius))
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t ** 2))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return (cos_t[:, None] * d + sin_t[:, None] * (np.cos(phi)[:, None] * t + np.sin(phi)[:, None] * b))


def find_key_light(scene, lit, shadow, others=(), **kw) -> KeyLightResult:
    """One-call form of :meth:`KeyLightSearch.search` (``kw``: its keywords and the constructor's)."""
    ctor = {k: kw.pop(k) for k in ("candidates", "count", "resolution") if k in kw}
    return KeyLightSearch(scene, **ctor).search(lit, shadow, others, **kw)


def set_key_light(session, lit_ids, shadow_ids, *, search: KeyLightSearch | None = None, commit: bool = True,
                  **kw) -> KeyLightResult:
    """The key-light tool on a :class:`ibrush.session.model.Session`: strokes ``lit_ids`` / ``shadow_ids``
    (stroke ids of the session) mark where the sun should and should not reach; every other enabled
    stroke feeds the smooth part. The sun becomes a fixed light of the session and its lobes are then
    solved around it by the session's own solve (:meth:`ibrush.session.model.Session.solve`), as every
    later edit solves them: so an edit and its undo (a stroke toggled off and on) give back this very
    state, and ``ibrush solve SESSION`` re-derives it. The result is one history state (``"key light"``:
    undoable; saved with the session and exported like every sharp light, since it is a
    :class:`ibrush.lighting.sharp.SharpLight` disc); the returned result's ``lighting`` is the
    session's. ``kw``: :meth:`KeyLightSearch.search` keywords. Unknown ids raise :class:`IbrushError`."""
    ks = search or KeyLightSearch(session.scene, count=session.count)
    res = ks.solve(session.strokes, lit=lit_ids, shadow=shadow_ids, **kw)
    ks.calibrate(res, session.solver, [session.stroke(i) for i in lit_ids])
    session.set_lighting(res.lighting, "key light", commit=False)
    if any(s.enabled and s.n_vertices for s in session.strokes):
        session.solve(commit=False)
    res.lighting = session.lighting
    if commit:
        session.commit("key light", force=True)
    return res
