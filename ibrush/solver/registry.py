"""The solvers of a session by name, and the multi-scale solver as one of them.

A session, ``ibrush solve`` and the web app hold their solver as a
:class:`~ibrush.solver.protocol.SessionSolver` (``solve``, ``results``, ``rendered``, ``radiance``,
``view_transfer``) made by name (:func:`make_solver`, :data:`SOLVERS`, :data:`REGISTRY`), so none of them
tests which solver it has:

* ``"paper"``: :class:`ibrush.solver.paper.Solver` (paper §4.2: one uniform grid plus a lobe per specular
  stroke); one per base grid;
* ``"multiscale"``: :class:`MultiscaleFront` over :class:`ibrush.solver.multiscale.MultiscaleSolver` (lobes
  from 32 to 4 degrees chosen sparsely on exact per-stroke transfer); its dictionary does not depend on
  the base, so a session keeps one. Its solution becomes the lighting the engine renders
  (:meth:`ibrush.solver.multiscale.MultiscaleSolver.engine_lighting`): the 162- and 642-level lobes as
  L-SRBFs on an 804-lobe grid (``n_base`` = 804), the finer lobes as one grid-quadrature region
  sharp light, suns as discs.

The per-stroke results of a multi-scale solve are *not* the solver's own fit: they are what the engine
renders at each stroke's vertices from the stroke's camera -- the PRT rows of the lobes plus the sharp
lights by :mod:`ibrush.engine.sharp_radiance` -- through the one residual function
(:func:`ibrush.solver.residuals.stroke_residual`, :class:`ibrush.solver.front.StrokeFront`), so the report,
the app's stroke list, the PRT view and the exported Mitsuba scene describe the same lighting.

Sharp lights the user placed (a key light, an imported sun) are the ``fixed`` lights of a solve; the sharp
lights the multi-scale solver makes carry the names :data:`ibrush.solver.multiscale.FINE_NAME` / ``SUN_NAME``
and are replaced at every solve (:func:`solver_made`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..core.errors import IbrushError
from ..core.threads import SOLVER_BLAS_THREADS, blas_threads
from ..geometry import sphere
from ..lighting import srbf
from ..lighting.model import Lighting, preset
from . import residuals as _res
from .front import StrokeFront
from .multiscale import FINE_NAME, PRT_LEVELS, SUN_NAME, MultiscaleSolver
from .paper import DIFFUSE_EXPONENT, Solver
from .protocol import SessionSolver, Solution
from .views import by_eye


def check_solver(kind, file=None, field="solver") -> str:
    """``kind`` if it names a solver, else an :class:`~ibrush.core.errors.IbrushError`."""
    if kind not in REGISTRY:
        raise IbrushError(f"unknown solver {kind!r} (solvers: {', '.join(REGISTRY)})", file=file, field=field)
    return kind


def solver_made(light) -> bool:
    """Whether a sharp light was made by the multi-scale solver (replaced at every solve)."""
    return getattr(light, "name", "") in (FINE_NAME, SUN_NAME)


def prt_grid(levels=None) -> Lighting:
    """The L-SRBF grid of the multi-scale solver's PRT levels (all their lobes, zero coefficients,
    ``n_base`` = their count)."""
    levels = PRT_LEVELS if levels is None else levels
    c = np.concatenate([sphere.icosphere_directions(n) for n in levels])
    b = np.concatenate([np.full(n, srbf.lighting_bandwidth(n)) for n in levels])
    return Lighting(c, b, np.zeros((len(c), 3)), name="multiscale")



def grid_key(lighting: Lighting) -> tuple:
    """Cache key of a lighting's base grid (its first :attr:`~ibrush.lighting.model.Lighting.n_grid` lobes)."""
    nb = lighting.n_grid
    return (lighting.centres[:nb].tobytes(), lighting.bandwidths[:nb].tobytes())


class MultiscaleFront(StrokeFront):
    """:class:`ibrush.solver.multiscale.MultiscaleSolver` as a session's solver (module docstring): its
    :meth:`solve` is the sparse solve, its display and report (:class:`~ibrush.solver.front.StrokeFront`) are
    on the 804-lobe grid of :func:`prt_grid`. ``scene``, ``engine``, ``max_views`` as for the paper's solver;
    ``**kw`` go to :class:`~ibrush.solver.multiscale.MultiscaleSolver` (``levels``, ``mu``, ``suns``, ...)."""

    def __init__(self, scene, engine=None, *, max_views: int = 4, **kw):
        super().__init__(scene, engine, prt_grid(), max_views)
        self.ms = MultiscaleSolver(scene, **kw)

    def default_lighting(self) -> Lighting:
        return preset(self.scene.default_lighting, 162)

    def solve(self, strokes, *, warm: bool = True, fixed=()) -> Solution:
        """Solve ``strokes`` with the multi-scale solver; the :class:`~ibrush.solver.protocol.Solution`'s
        lighting is the engine's (:meth:`~ibrush.solver.multiscale.MultiscaleSolver.engine_lighting`) and its
        results what the engine renders (:meth:`results`). ``fixed``: sharp lights that stay as they
        are (the user's key light, an imported sun; the ones this solver made, :func:`solver_made`, are
        dropped): what they give each stroke (brush-weighted mean of
        :func:`ibrush.engine.sharp_radiance.sharp_radiance` at its vertices) is taken off its colour before the fit, and
        they are part of the returned lighting (first) and of its results. ``timings``: ``rows`` (exact transfer of
        strokes not seen before), ``nnls`` (the sparse solve), ``views`` (PRT views of camera
        positions seen for the first time), ``residuals``, ``total``; ``seconds`` excludes ``views``. ``warm`` is
        accepted (the protocol's) and not used: the solve always starts from the coarse grid (see below)."""
        t0 = time.perf_counter()
        strokes = list(strokes)
        self._check(strokes)
        active = [s for s in strokes if s.enabled and s.n_vertices]
        fixed = [x for x in (fixed or []) if not solver_made(x)]
        if not active:
            sol = self._nothing_to_fit(strokes, t0)
            sol.lighting.sharp = [x.copy() for x in fixed] + sol.lighting.sharp
            return sol
        offset = self._fixed_offset(active, fixed) if fixed else None
        with blas_threads(SOLVER_BLAS_THREADS):
            # always from the coarse grid, whatever ``warm`` says: with a few strokes and 13,608 columns the
            # problem is flat, and where the column generation starts moves the answer far beyond the
            # 1e-6 the page, the files and ``ibrush solve`` must agree to (two neighbouring lobes traded 15 %
            # of their power at objectives 7e-8 apart after an undo / redo). A warm start made the page's
            # lighting depend on its edit history; cold, it is a function of the strokes (1.4-1.6x the
            # re-solve time on the 200-stroke painted task: 0.26-0.35 s -> 0.38-0.49 s)
            msol = self.ms.solve(active, warm=False, offset=offset)
        L = self.ms.engine_lighting(msol)
        L.sharp = [x.copy() for x in fixed] + L.sharp
        tv = time.perf_counter()
        for g in by_eye(active).values():
            self.view(g[0].eye)
        views = time.perf_counter() - tv
        tr = time.perf_counter()
        results = self.results(strokes, L)
        t_res = time.perf_counter() - tr
        warnings = [w for w in map(_res.reach_warning, results) if w is not None]
        total = time.perf_counter() - t0
        timings = {"rows": msol.rows_seconds, "nnls": msol.seconds, "views": views, "residuals": t_res,
                   "total": total, "per_level": msol.per_level, "working": msol.working, "rounds": msol.rounds}
        return Solution(L, results, total - views, warnings, (msol.rounds,), ("multiscale",),
                        int(sum(s.n_vertices for s in active)), timings)

    def _fixed_offset(self, strokes, lights) -> np.ndarray:
        """``(m, 3)``: each stroke's brush-weighted mean radiance under ``lights`` (sharp lights)."""
        out = np.zeros((len(strokes), 3))
        for i, (s, I) in enumerate(zip(strokes, self.sharp_at_strokes(strokes, lights))):
            w = np.asarray(s.weights, np.float64)
            out[i] = (w[:, None] * I.astype(np.float64)).sum(0) / w.sum()
        return out


# ----------------------------------------------------------------------------- the solvers by name
@dataclass(frozen=True)
class SolverKind:
    """One solver a session can use: its ``name`` (saved with each history state), how it is made
    (``make(scene, engine, *, count, base, diffuse_exponent, max_views)`` -> a
    :class:`~ibrush.solver.protocol.SessionSolver`) and whether its basis is the base grid
    (``per_grid``: a session keeps one per grid) or fixed (one per session)."""

    name: str
    make: Callable[..., SessionSolver]
    per_grid: bool

    def key(self, base: Lighting | None, count: int) -> tuple:
        """Cache key of this kind's solver for the base lighting ``base`` (``None``: the uniform grid of
        ``count`` lobes): solvers with equal keys solve alike."""
        if not self.per_grid:
            return (self.name,)
        return ("uniform", int(count)) if base is None else grid_key(base)


def _paper(scene, engine, *, count, base, diffuse_exponent, max_views) -> Solver:
    p = DIFFUSE_EXPONENT if diffuse_exponent is None else diffuse_exponent
    if base is None:
        return Solver(scene, engine, count=count, diffuse_exponent=p, max_views=max_views)
    return Solver(scene, engine, base=base, count=base.n_grid, diffuse_exponent=p, max_views=max_views)


def _multiscale(scene, engine, *, count, base, diffuse_exponent, max_views) -> MultiscaleFront:
    return MultiscaleFront(scene, engine, max_views=max_views)  # its dictionary is fixed


#: the solvers a session can use, by name; the first is the default
REGISTRY = {k.name: k for k in (SolverKind("paper", _paper, True), SolverKind("multiscale", _multiscale, False))}
#: their names
SOLVERS = tuple(REGISTRY)


def solver_key(kind: str, base: Lighting | None, count: int) -> tuple:
    """:meth:`SolverKind.key` of the solver ``kind`` (:data:`SOLVERS`)."""
    return REGISTRY[check_solver(kind)].key(base, count)


def make_solver(kind: str, scene, engine=None, *, count: int = 162, base: Lighting | None = None,
                diffuse_exponent: float | None = None, max_views: int = 4) -> SessionSolver:
    """The solver ``kind`` (:data:`SOLVERS`) for ``scene``: the paper's :class:`~ibrush.solver.paper.Solver`
    on ``base``'s grid (or the uniform grid of ``count``) with ``diffuse_exponent``, or a
    :class:`MultiscaleFront` (its dictionary is fixed: ``count``, ``base`` and the exponent do not
    apply)."""
    return REGISTRY[check_solver(kind)].make(scene, engine, count=count, base=base,
                                             diffuse_exponent=diffuse_exponent, max_views=max_views)
