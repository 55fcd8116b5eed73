"""The inverse lighting solver (paper §4.2): painted colours -> L-SRBF coefficients.

For each RGB channel ``c`` the solver minimises (paper eqs. 11 and 12)

    sum_s a_s sum_{v in s} w_v (I'_{s,c} - T'_{v,c}(view_s) . L_c)^2  +  kappa |diag(W) L_c|^2,
    W = epsilon + sum_s a_s sum_{v in s} w_v W_v,              subject to L_c >= 0,

where ``s`` runs over the enabled strokes, ``v`` over a stroke's painted vertices with brush
weights ``w_v`` (:class:`ibrush.strokes.record.Stroke`), ``I'_s`` is the stroke's HDR colour and
``T'_v(view_s)`` the vertex's row of ``T'`` seen from the camera the stroke was painted from
(specular appearance is view dependent, so strokes from different views each keep their own
rows). ``kappa = 1e-4`` (:data:`KAPPA`), ``epsilon = 2e-4`` (:data:`EPSILON`).

Stroke factors ``a_s`` (``normalize``): the paper sums over all painted vertices, ``a_s = 1``
(``normalize="sum"``). Then the regulariser grows with the square of the number of painted
vertices and the data term only linearly, so what a stroke renders depends on its size: a
2,000-vertex stroke comes out 20-35 % darker than painted, and a small highlight stroke next to
large diffuse ones is regularised away (``tests/test_solve.py`` measures both). The default
``normalize="mean"`` uses ``a_s = 1 / (S * sum_{v in s} w_v)`` over the ``S`` strokes that reach
any vertex: each stroke's mean squared error and mean weights, averaged over the strokes, so
every stroke counts the same whatever its size and ``kappa`` keeps the meaning it has for one
painted vertex (for single-vertex strokes the two agree up to the number of strokes).

Weights ``W_v`` (§4.2): per painted vertex ``x`` and light ``j``, with the relative transfer
``r_xj = (t'_xj / S_j) / max_{i in base} (t'_xi / S_i)`` clipped to [0, 1] (``t'`` summed over
RGB, ``S_j = int G_j`` the lobe's integral, so lobes of different bandwidths compare per unit of
power; for the uniform base grid this is exactly the paper's ``t'_xj / max_i t'_xi``):

* specular brush: ``w_xj = 1 - r_xj`` (the paper);
* diffuse brush: ``w_xj = r_xj ** p`` with ``p = diffuse_exponent``: the paper's rule is
  ``p = 1`` (``w ∝ t' / max t'``); the default is ``p = 1/4`` (:data:`DIFFUSE_EXPONENT`). Why:
  the regulariser's cost of producing a unit of radiance at ``x`` through light ``j`` is
  ``(w_xj / t'_xj)^2 ∝ t'^(2p - 2)``, so the minimiser sets coefficients ``l_j ∝ t'_xj^(1 - 2p)``.
  With the paper's ``p = 1`` every visible light gets an equal share of the radiance and
  coefficients ``∝ 1 / t'``: the lights ``x`` barely sees (grazing, mostly occluded) get the
  largest coefficients and light the rest of the object. Measured on the glossy sphere at 642
  L-SRBFs for one grey dab, the brightest unpainted vertex renders 3.0 times the painted colour
  (138 times with the paper's sums) against 1.5 (1.2) times with ``p = 1/4``. ``p = 1/4`` keeps
  the paper's ordering (the lights off the specular axis have the smaller weights and change
  most; ``l ∝ sqrt(t')`` is broader than the plain ridge's ``l ∝ t'`` and far broader than the
  specular brush). ``tests/test_solve.py`` measures both rules.
* **invisible lights**: light ``j`` is invisible from ``x`` when ``r_xj <= tau`` (:data:`INVISIBLE`,
  1e-3: the lobe delivers less than 0.1 % of the strongest base lobe's transfer per unit power;
  that is a lobe below the horizon, behind an occluder, or the T-SRBF projection's leakage).
  Its weight from ``x`` is 0 as in the paper, *and* its entry of ``x``'s row is treated as 0 in
  the fit: otherwise the zero weight makes the leaked, nearly-zero transfer the cheapest way to
  produce radiance and the solve puts huge coefficients on lights that ``x`` does not see.

Adaptive control (§4.2): every enabled specular stroke adds one L-SRBF at its mirror-reflection
direction (:meth:`ibrush.strokes.record.Stroke.weighted_reflection`: the view direction reflected about
each vertex normal, averaged with the brush weights). Its bandwidth (``specular_width``): by default
(``"brdf"``, issue 13) the width of the material's own BRDF lobe at the stroke, clipped to
``[grid rule, 50]`` (:func:`ibrush.materials.lobe_width.width_rule`: a diffuse or very rough part keeps the grid
rule; 50 is the sharpest lobe the PRT view renders within 7 % of Mitsuba); ``"grid"``: the paper's
rule, :func:`specular_bandwidth`, the bandwidth of the next-finer icosphere level (about variance / 4:
lambda ~ 12.6 on the 162 grid, ~ 50.3 on the 642 grid). The basis is ``base grid + one lobe per specular stroke`` in stroke
order; ``T'`` grows column-wise (the new column is ``samples @ kernel(lobe)``, with the engine's
folded kernel ``G_T P A`` for that one lobe), never recomputed.

Solving: the system is assembled in normal-equation form, ``H_c = sum a_s w_v t_v t_v^T + kappa
diag(W)^2`` (``n_l x n_l``) and ``g_c = sum a_s w_v I'_c t_v``, so the cost depends on the number of
lights and painted vertices, not on the mesh. The parts (package :mod:`ibrush.solver`):

* :mod:`ibrush.solver.front` -- what the solver shows and reports for any lighting (row views, stroke
  radiance, results, the display's transfer), shared with the multi-scale solver; the solve itself
  (:meth:`Solver.solve`, :class:`ibrush.solver.protocol.LightingSolver`) is this module's;
* :mod:`ibrush.solver.views` -- rows of ``T'`` per camera position, computed only for the painted
  vertices (:class:`~ibrush.solver.views.RowView`); the full ``T'`` for display
  (:class:`~ibrush.solver.views.DisplayViews`, through the engine's public
  :meth:`~ibrush.engine.transfer.TransferEngine.display_transfer` columns);
* :mod:`ibrush.solver.system` -- per stroke its masked rows and the cheap sums (never an
  ``n_l x n_l`` matrix per stroke), and *one* ``(3, n_l, n_l)`` system updated by differences: a
  recolour touches only ``g``, a growing stroke adds the rank-``k`` update of its new or re-weighted
  vertices, a moved specular lobe computes one column from the rows, a removed stroke is
  subtracted (or the system rebuilt from the rows);
* :mod:`ibrush.solver.nnls` -- the NNLS, an active-set method on ``(H, g)``: block principal
  pivoting (Kim & Park 2011, with their single-exchange backup rule, so it terminates),
  warm-started from the previous solution's passive set; channels warm-start from each other. If it
  does not converge in its iteration cap it falls back to ``scipy.optimize.nnls`` (Lawson-Hanson)
  on the Cholesky factor of ``H``;
* :mod:`ibrush.solver.residuals` -- the one residual computation (the web app uses it too).

Memory: ``painted vertices x n_l`` rows plus two ``3 n_l^2`` float64 systems; before a large
allocation the solver checks the memory budget (:mod:`ibrush.core.budget`) and stops with a
:class:`~ibrush.core.budget.MemoryBudgetError` instead.

Per-stroke residuals (:class:`StrokeResult`) follow every solve, computed from each stroke's
fitted rows (:func:`ibrush.solver.residuals.stroke_residual`). Vertices whose rows are zero (back-facing from the stroke's camera, or
fully occluded) are *unreachable*: they cannot influence the solution, and a stroke with none
reachable is reported with ``status = "unreachable"`` (partly reachable: ``"partial"``) and a
warning, never dropped silently.
"""
from __future__ import annotations

import contextvars
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..core import budget
from ..core.cancel import checkpoint
from ..lighting import srbf
from ..lighting.model import Lighting, preset
from ..materials.lobe_width import stroke_bandwidth
from . import residuals as _res
from .front import UNREACHABLE, StrokeFront
from .nnls import NNLSInfo, blas_controller, nnls_gram
from .nnls import idle_cores as _idle_cores
from .protocol import Solution
from .residuals import StrokeResult, stroke_residual
from .system import NormalSystem, StrokeRows, build_rows, gram_threads, update_rows, vertex_terms
from .views import RowView, by_eye, eye_key, lobe_key

__all__ = ["KAPPA", "EPSILON", "INVISIBLE", "DIFFUSE_EXPONENT", "NORMALIZE", "UNREACHABLE", "specular_bandwidth",
           "NNLSInfo", "nnls_gram", "StrokeResult", "stroke_residual", "Solution", "Solver", "solve"]

log = logging.getLogger(__name__)

#: regularisation factor kappa of eq. 10/11 (the paper's 1.0e-4)
KAPPA = 1e-4
#: epsilon added to every element of W (the paper's 2.0e-4)
EPSILON = 2e-4
#: relative transfer at or below which a light counts as invisible from a vertex
INVISIBLE = 1e-3
#: default exponent of the diffuse brush's weights (1 = the paper's rule, see the module docstring)
DIFFUSE_EXPONENT = 0.25
#: how painted vertices are summed: "mean" (default: per stroke, then over strokes) or "sum" (the paper)
NORMALIZE = ("mean", "sum")
#: rows x L-SRBFs of new or changed strokes from which their rows are computed on several threads
PARALLEL_ROWS_FROM = 200_000


_POOL = None
_POOL_LOCK = threading.Lock()


def _pool():
    """The solvers' two worker threads, shared by every solver of the process (created once; their
    jobs only read shared data and never submit jobs themselves, so they cannot deadlock)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(2, thread_name_prefix="ibrush-solver")
        return _POOL


def specular_bandwidth(n_base: int) -> float:
    """Bandwidth of the L-SRBF a specular stroke adds: that of the next icosphere level's
    ``4 n_base - 6`` uniform lobes (162 -> 642, 642 -> 2562: about a quarter of the variance of
    the base lobes; lambda 12.6 on the 162 grid, 50.3 on the 642 grid)."""
    return srbf.lighting_bandwidth(4 * int(n_base) - 6)


class Solver(StrokeFront):
    """The inverse lighting solver for one scene (see the module docstring): the fit of eqs. 11-12 over
    the row views, display and report of :class:`~ibrush.solver.front.StrokeFront`, the stroke system
    (:class:`~ibrush.solver.system.NormalSystem`), the NNLS (:func:`nnls_gram`) and the residuals
    (:func:`stroke_residual`). A :class:`~ibrush.solver.protocol.SessionSolver`.

    Parameters
    ----------
    scene : Scene
    engine : TransferEngine, optional
        Defaults to :func:`ibrush.engine.pipeline.engine_for` (process cached).
    count : int
        Number of uniform base L-SRBFs: 162 (default), 642 or 2562.
    base : Lighting, optional
        Base lobes to use instead of the uniform grid (e.g. a rotated grid); its first
        :attr:`~ibrush.lighting.model.Lighting.n_grid` lobes are taken.
    kappa, epsilon : float
        Regularisation of eq. 11 and the W floor (defaults: the paper's 1e-4 and 2e-4).
    diffuse_exponent : float
        Exponent ``p`` of the diffuse brush's weights ``w = (t'/max t')^p``; 1 is the paper's
        rule exactly, the default 1/4 is explained in the module docstring.
    invisible : float
        Relative-transfer threshold below which a light is invisible from a vertex.
    specular_lobes : bool
        Adaptive control on (default) or off.
    specular_width : "brdf" or "grid"
        Width of a specular stroke's lobe: the material's BRDF lobe clipped to ``[grid rule, 50]``
        (default, :func:`ibrush.materials.lobe_width.width_rule`) or the paper's next grid level
        (:func:`specular_bandwidth`).
    normalize : "mean" or "sum"
        ``"sum"`` is the paper's objective and ``W`` (sums over all painted vertices);
        ``"mean"`` (default) averages both over each stroke's vertices, then over the strokes
        (module docstring).
    max_views : int
        Row views (camera positions) kept in memory, least recently used dropped (they hold rows
        of the painted vertices only, so they are small).
    blas_threads : int or None
        BLAS threads while solving (see :meth:`solve`); ``None`` leaves the process setting.
    gram_threads : int, optional
        Threads of a solve: BLAS threads for the large rank-m products of the normal equations
        (more than 1e8 multiply-adds: a new 2,000-vertex stroke set at 642 lobes), and with 2 the
        rows of new strokes (:data:`PARALLEL_ROWS_FROM`) on two worker threads. Default
        (:func:`~ibrush.solver.nnls.idle_cores`): 2 when a second core is free (the 1-minute load
        average, which counts the solver's own thread, is at most ``cores - 0.75``), else 1 -- on a
        busy machine a second thread made these steps slower, not faster. The results do not
        depend on it, to the bit (OpenBLAS gives the same bits on 1 or 2 threads for these
        products; ``tests/test_solve_threads.py``).

    The UI calls :meth:`solve` on every change of the stroke list; rows of ``T'`` are computed
    once per painted vertex and camera position, per-stroke data once per stroke version, and the
    normal equations are updated by differences. A solver is not thread-safe: use one per session
    (or a lock).
    """

    def __init__(self, scene, engine=None, *, count: int = 162, base: Lighting | None = None, kappa: float = KAPPA,
                 epsilon: float = EPSILON, diffuse_exponent: float = DIFFUSE_EXPONENT, invisible: float = INVISIBLE,
                 specular_lobes: bool = True, normalize: str = "mean", max_views: int = 4,
                 blas_threads: int | None = 1, gram_threads: int | None = None, specular_width: str = "brdf"):
        if normalize not in NORMALIZE:
            raise ValueError(f"normalize must be one of {NORMALIZE}")
        if not np.isfinite(diffuse_exponent) or diffuse_exponent < 0:
            raise ValueError("diffuse_exponent must be a finite number >= 0")
        super().__init__(scene, engine, Lighting.uniform(count) if base is None else base, max_views)
        self.kappa = float(kappa)
        self.epsilon = float(epsilon)
        self.diffuse_exponent = float(diffuse_exponent)
        self.normalize = normalize
        self.blas_threads = blas_threads
        self.gram_threads = gram_threads
        self.invisible = float(invisible)
        self.specular_lobes = bool(specular_lobes)
        self.spec_bandwidth = specular_bandwidth(self.n_base)
        if specular_width not in ("grid", "brdf"):
            raise ValueError("specular_width must be 'grid' (the next grid level) or 'brdf' (the material's lobe)")
        self.specular_width = specular_width
        self._base_S = srbf.single_integral(self.base_bandwidths)
        self.system = NormalSystem()
        self._rows: dict[tuple, StrokeRows] = {}  # (stroke id, eye key) -> the stroke's rows
        self._prev: tuple | None = None  # (column keys, x (3, n))
        self._H: tuple | None = None  # (key, H + regulariser) of the last solve
        self._threads = 1  # threads of the solve in progress (gram_threads or idle_cores)

    def reset(self) -> None:
        """Forget every stroke (rows, normal equations, warm start); keep the views."""
        self.system.clear()
        self._rows.clear()
        self._prev = None
        self._H = None

    def _view_dropped(self, key: bytes) -> None:
        for k in [k for k in self._rows if k[1] == key]:
            del self._rows[k]

    def basis(self, strokes) -> tuple[np.ndarray, np.ndarray, list]:
        """The lighting basis for a stroke list: ``(centres (n, 3), bandwidths (n,), owners)``
        where ``owners[j]`` is ``None`` for base lobes and the stroke id for added lobes."""
        lobes = self._lobes([s for s in strokes if s.enabled and s.n_vertices])
        c = np.vstack([self.base_centres] + [l[1][None] for l in lobes]) if lobes else self.base_centres.copy()
        b = np.concatenate([self.base_bandwidths, [l[2] for l in lobes]])
        return c, b, [None] * self.n_base + [l[0] for l in lobes]

    def _lobes(self, active) -> list:
        if not self.specular_lobes:
            return []
        if self.specular_width == "brdf":  # the material's own lobe width, clipped (ibrush.materials.lobe_width)

            bw = lambda s: stroke_bandwidth(self.scene, s, self.spec_bandwidth)  # noqa: E731
        else:
            bw = lambda s: self.spec_bandwidth  # noqa: E731
        return [(s.id, s.weighted_reflection(self.scene), bw(s)) for s in active if s.brush == "specular"]

    # ------------------------------------------------------------------ per-stroke rows
    def _vertex_terms(self, view: RowView, ids, lobes, rows: bool = True):
        """:func:`ibrush.solver.system.vertex_terms` of vertices ``ids``: masked channel rows
        ``(3, m, n_l)`` (``None`` with one colour component or ``rows=False``, as the solver itself
        asks: its system is built from the component rows), weight rows (diffuse, specular)
        ``(2, m, n_l)``, reachability ``(m,)``, and the masked component rows with their colours
        and the lights they see."""
        ids = np.asarray(ids, np.int64)
        lobe_S = srbf.single_integral(np.array([l[1] for l in lobes])) if lobes else np.zeros(0)
        reach = self._reach(view, ids) if len(ids) else np.zeros(0, bool)
        return vertex_terms(view, ids, lobes, self._base_S, lobe_S, self.n_base, self.invisible,
                            self.diffuse_exponent, reach, rows)

    def _all_stroke_rows(self, strokes, lobes, cols, threads: int) -> list:
        """The :class:`StrokeRows` of each stroke (kept in ``self._rows``): built for a new stroke,
        rebuilt when the columns changed, updated when its vertices or weights changed. The views
        and the added lobes' columns are fetched here; the per-stroke work, which only reads them,
        runs on ``threads`` threads when there is enough of it (numpy releases the GIL in it)."""
        jobs = []
        for s in strokes:
            checkpoint()
            view = self.view(s.eye)
            key = (s.id, eye_key(s.eye))
            rec = self._rows.get(key)
            # everything the work below reads is computed here, before any thread reads it: the
            # rows of the vertices (no-ops unless the view was just re-created) and lobe columns
            view.ensure(s.vertex_ids)
            if rec is not None:
                view.ensure(rec.ids)
            for centre, bw in lobes:
                view.column(centre, bw)
            jobs.append((key, view, rec, s.vertex_ids, s.weights))

        def work(job):
            key, view, rec, ids, w = job
            checkpoint()
            if rec is not None and rec.cols != cols:
                rec = build_rows(self._vertex_terms(view, rec.ids, lobes, False), rec.ids, rec.w, cols, view.eye)
            if rec is None:
                rec = build_rows(self._vertex_terms(view, ids, lobes, False), ids, w, cols, view.eye)
            elif not (np.array_equal(rec.ids, ids) and np.array_equal(rec.w, w)):
                rec = update_rows(rec, ids, w, lambda v: self._vertex_terms(view, v, lobes, False))[0]
            return rec

        todo = [j for j in jobs if j[2] is None or j[2].cols != cols or not np.array_equal(j[2].ids, j[3])
                or not np.array_equal(j[2].w, j[4])]
        size = sum(len(j[3]) for j in todo) * len(cols)
        if threads > 1 and len(todo) > 1 and size >= PARALLEL_ROWS_FROM:
            # each job in a copy of this thread's context: the pool's threads see its deadline
            ctxs = [contextvars.copy_context() for _ in todo]
            done = dict(zip([id(j) for j in todo], _pool().map(lambda cj: cj[0].run(work, cj[1]), zip(ctxs, todo))))
            recs = [done[id(j)] if id(j) in done else j[2] for j in jobs]
        else:
            recs = [work(j) for j in jobs]
        for j, rec in zip(jobs, recs):
            self._rows[j[0]] = rec
        return recs

    # ------------------------------------------------------------------ solve
    def default_lighting(self) -> Lighting:
        return preset(self.scene.default_lighting, self.n_base) if self.n_base in (162, 642, 2562) \
            else Lighting.uniform(self.n_base, (0.5, 0.5, 0.5))

    def solve(self, strokes, *, warm: bool = True, fixed=()) -> Solution:
        """Solve eqs. 11-12 for ``strokes`` (a list of :class:`~ibrush.strokes.record.Stroke`).

        Disabled strokes and strokes without vertices are skipped (and reported). With no
        stroke to fit, returns the scene's default lighting and a warning. ``warm`` starts
        the NNLS from the previous solve's passive set. ``fixed``: sharp lights that stay as they are
        (a key light the user set, an imported sun): the lobes are fitted around them -- what they give
        each painted vertex (:meth:`sharp_at_strokes`, exact ray-cast visibility) is taken off that
        vertex's target in ``g`` -- and they are part of the returned lighting (copies, first in its
        ``sharp``) and of its results, so a solve after any edit keeps what the key light did (issue
        23: without them in the fit, toggling one stroke turned the smooth part into a full sky). The
        small dense algebra runs with
        ``blas_threads`` BLAS threads (1 by default: on a busy 2-core machine multi-threaded
        BLAS made these n_l-sized products and factorisations 10-30 times slower). Raises
        :class:`~ibrush.core.budget.MemoryBudgetError` before allocating more than the memory budget.
        """
        strokes, fixed = list(strokes), list(fixed or ())
        active = [s for s in strokes if s.enabled and s.n_vertices]
        sun = dict(zip([s.id for s in active], self.sharp_at_strokes(active, fixed))) if fixed and active else {}
        self._threads = self.gram_threads if self.gram_threads is not None else _idle_cores()
        with gram_threads(self._threads):
            if self.blas_threads is None:
                sol = self._solve(strokes, warm, sun)
            else:
                with blas_controller().limit(limits=self.blas_threads, user_api="blas"):
                    sol = self._solve(strokes, warm, sun)
        sol.lighting.sharp = [x.copy() for x in fixed] + sol.lighting.sharp
        return sol

    def _solve(self, strokes, warm: bool, sun: dict) -> Solution:
        """The phases of a solve, one method each: columns, views and rows, the normal equations,
        the NNLS per channel, the lighting, the residuals. ``sun``: stroke id -> the fixed sharp
        lights' radiance ``(m, 3)`` at its vertices (taken off the targets, added to the results)."""
        t0 = time.perf_counter()
        timings = {}
        strokes = list(strokes)
        self._check(strokes)
        active = [s for s in strokes if s.enabled and s.n_vertices]
        if not active:
            return self._nothing_to_fit(strokes, t0)
        lobes, owners, cols = self._columns(active)
        timings["views"], timings["rows"] = self._prepare_views(active)
        ta = time.perf_counter()
        recs, H, g, seen, factors = self._assemble(active, lobes, cols, sun)
        timings["assemble"] = time.perf_counter() - ta
        tn = time.perf_counter()
        X, iters, methods = self._nnls(H, g, seen, factors, self._warm_start(cols) if warm else None)
        timings["nnls"] = time.perf_counter() - tn
        del H
        self._prev = (cols, X.copy())
        L = self._lighting(X, lobes)
        tres = time.perf_counter()
        results, warnings, n_painted = self._residuals(strokes, active, recs, owners, X, sun)
        timings["residuals"] = time.perf_counter() - tres
        timings["total"] = time.perf_counter() - t0
        sec = timings["total"] - timings["views"]
        return Solution(L, results, sec, warnings, tuple(iters), tuple(methods), n_painted, timings)

    def _columns(self, active) -> tuple[list, list, tuple]:
        """The basis of this solve: the added lobes ``[(centre (3,), bandwidth)]``, the stroke owning
        each, and the column keys (base grid, then one per added lobe); checks the memory budget of
        the normal equations."""
        lobe_list = self._lobes(active)
        lobes = [(l[1], l[2]) for l in lobe_list]
        owners = [l[0] for l in lobe_list]
        cols = tuple([("base", j) for j in range(self.n_base)] + [lobe_key(c, b) for c, b in lobes])
        nl = len(cols)
        budget.require(8 * 3 * nl * nl * 3, f"the solver's normal equations ({nl} L-SRBFs)",
                       held=self.system.nbytes if self.system.n == nl else 0)
        return lobes, owners, cols

    def _prepare_views(self, active) -> tuple[float, float]:
        """The row views of the strokes' camera positions (one-time each), then the rows of the
        vertices painted for the first time, one product per view: ``(views s, rows s)``."""
        tv = time.perf_counter()
        groups = by_eye(active)
        views = {k: self.view(g[0].eye) for k, g in groups.items()}
        t_views = time.perf_counter() - tv
        tr = time.perf_counter()
        for k, g in groups.items():
            checkpoint()  # a view's product (ibrush.core.cancel)
            views[k].ensure(np.concatenate([s.vertex_ids for s in g]))
        return t_views, time.perf_counter() - tr

    def _assemble(self, active, lobes, cols, sun):
        """Per-stroke rows, the system updated by differences, then this solve's ``H`` (with the
        regulariser ``kappa W^2``), ``g (3, n_l)`` (each stroke's colour less the fixed lights'
        radiance ``sun[id]`` at its vertices) and the lights each channel's fitted rows see
        ``seen (3, n_l)`` bool: ``(recs, H, g, seen, factors)``; ``H`` and its Cholesky ``factors`` are
        kept while the strokes' vertices and weights do not change (a recolour changes only ``g``)."""
        live = {(s.id, eye_key(s.eye)) for s in active}
        for k in [k for k in self._rows if k not in live]:
            del self._rows[k]
        recs = self._all_stroke_rows(active, lobes, cols, self._threads)
        wanted = {}
        for s, r in zip(active, recs):
            if r.reach_w > 0:
                wanted[(s.id, eye_key(s.eye))] = (r, 1.0 if self.normalize == "sum" else 1.0 / r.reach_w)
        n_fit = len(wanted)

        def remap(key, rec):
            cur = self._rows.get(key)
            if cur is not None and cur.cols == cols and np.array_equal(cur.ids, rec.ids) \
                    and np.array_equal(cur.w, rec.w):
                return cur
            view = self.view(rec.eye)
            return build_rows(self._vertex_terms(view, rec.ids, lobes, False), rec.ids, rec.w, cols, view.eye)

        self.system.update(wanted, cols, remap)
        scale = 1.0 if self.normalize == "sum" else 1.0 / max(n_fit, 1)
        nl = len(cols)
        g = np.zeros((3, nl))
        W = np.zeros(nl)
        seen = np.zeros((3, nl), bool)  # per channel: the lights some fitted row sees (the live lights)
        for s, r in zip(active, recs):
            if r.reach_w <= 0:
                continue
            seen |= r.clights
            f = 1.0 if self.normalize == "sum" else 1.0 / (n_fit * r.reach_w)
            g += f * s.color[:, None] * r.msum
            if s.id in sun:
                g -= f * r.weighted_sum(sun[s.id])
            W += f * (r.Ws if s.brush == "specular" else r.Wd)
        W += self.epsilon
        reg = self.kappa * W * W
        # the matrix changes only with the strokes' vertices and weights, not with their colours
        hkey = (self.system.version, scale, reg.tobytes())
        if self._H is not None and self._H[0] == hkey:
            H, factors = self._H[1], self._H[2]
        else:
            self._H = None
            H = self.system.matrix(scale)
            idx = np.arange(nl)
            H[:, idx, idx] += reg[None, :]
            factors = [{}, {}, {}]  # Cholesky factors of passive blocks of this H, per channel
            self._H = (hkey, H, factors)
        return recs, H, g, seen, factors

    def _warm_start(self, cols):
        """The previous solution's passive set mapped onto the current columns ``(3, n_l)`` bool
        (``None`` before the first solve)."""
        if self._prev is None:
            return None
        pcols, px = self._prev
        pos = {k: i for i, k in enumerate(pcols)}
        passive = np.zeros((3, len(cols)), bool)
        for j, k in enumerate(cols):
            if k in pos:
                passive[:, j] = px[:, pos[k]] > 0
        return passive

    def _nnls(self, H, g, seen, factors, passive):
        """The NNLS per RGB channel (:func:`nnls_gram`): ``(X (3, n_l), iterations, methods)``.
        Lights no painted vertex sees in a channel (``seen (3, n_l)``, from the strokes' rows) have no
        data term (zero row and column, g = 0): x = 0 is optimal for them, so they leave the NNLS.
        They are decided from the rows (exact), not from ``H``'s diagonal: ``H`` is kept by
        differences, and a subtracted stroke leaves rounding (1e-16 of its part) on the lights only
        it saw, which a test against the regulariser would count as a data term of the incremental
        ``H`` only (issue 23: coefficients up to 1e-6 on lights no stroke sees, at 642 lobes).
        Warm: each channel from its own previous passive set; cold: each from the previous
        channel's solution. (On two worker threads the channels gained nothing on the 2-core
        machine: the cold red channel dominates and BLAS's spinning threads compete.)"""
        nl = g.shape[1]
        X = np.zeros((3, nl))
        iters, methods = [0, 0, 0], ["none"] * 3
        for c in range(3):
            p0 = passive[c] if passive is not None else (X[c - 1] > 0 if c else None)
            live_l = np.flatnonzero(seen[c])
            if len(live_l) == 0:
                continue
            lk = live_l.tobytes()
            if lk not in factors[c]:
                factors[c].clear()
                factors[c][lk] = (H[c] if len(live_l) == nl else H[c][np.ix_(live_l, live_l)], {})
            Hc, fac = factors[c][lk]
            x, info = nnls_gram(Hc, g[c, live_l], None if p0 is None else p0[live_l], factors=fac)
            X[c, live_l] = x
            iters[c], methods[c] = info.iterations, info.method
        return X, iters, methods

    def _lighting(self, X, lobes) -> Lighting:
        """The solved :class:`~ibrush.lighting.model.Lighting`: the base grid and the added lobes with
        the coefficients ``X (3, n_l)``."""
        centres = np.vstack([self.base_centres] + [np.asarray(c)[None] for c, _ in lobes]) if lobes \
            else self.base_centres
        bws = np.concatenate([self.base_bandwidths, [b for _, b in lobes]])
        return Lighting(centres, bws, X.T.copy(), name="solved", n_base=self.n_base)

    def _residuals(self, strokes, active, recs, owners, X, sun) -> tuple[list, list, int]:
        """The residuals of the fitted model (the masked rows, plus the fixed lights' ``sun``), one
        function for all (:mod:`ibrush.solver.residuals`): ``(results in stroke order, warnings,
        painted vertices)``."""
        results, warnings = [], []
        n_painted = 0
        by_id = {s.id: r for s, r in zip(active, recs)}
        lobe_of = {o: self.n_base + j for j, o in enumerate(owners)}
        for s in strokes:
            if s.id not in by_id:
                results.append(_res.inactive(s))
                continue
            r = by_id[s.id]
            n_painted += s.n_vertices
            I = r.radiance(X)
            if s.id in sun:
                I += sun[s.id]
            res = _res.result(s, I, r.reach, lobe_of.get(s.id))
            results.append(res)
            if (w := _res.reach_warning(res)) is not None:
                warnings.append(w)
        return results, warnings, n_painted


def solve(scene, strokes, *, count: int = 162, engine=None, **kw) -> Solution:
    """One-shot convenience: ``Solver(scene, engine, count=count, **kw).solve(strokes)``."""
    return Solver(scene, engine, count=count, **kw).solve(strokes)
