"""The inverse lighting solver (paper §4.2): painted colours -> L-SRBF coefficients.

For each RGB channel ``c`` the solver minimises (paper eqs. 11 and 12)

    sum_s a_s sum_{v in s} w_v (I'_{s,c} - T'_{v,c}(view_s) . L_c)^2  +  kappa |diag(W) L_c|^2,
    W = epsilon + sum_s a_s sum_{v in s} w_v W_v,              subject to L_c >= 0,

where ``s`` runs over the enabled strokes, ``v`` over a stroke's painted vertices with brush
weights ``w_v`` (:class:`ibrush.strokes.Stroke`), ``I'_s`` is the stroke's HDR colour and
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
direction (:meth:`ibrush.strokes.Stroke.weighted_reflection`: the view direction reflected about
each vertex normal, averaged with the brush weights), with bandwidth :func:`specular_bandwidth`:
the bandwidth of the next-finer icosphere level (about variance / 4: lambda ~ 12.6 on the 162 grid,
~ 50.3 on the 642 grid). The basis is ``base grid + one lobe per specular stroke`` in stroke
order; ``T'`` grows column-wise (the new column is ``samples @ kernel(lobe)``, with the engine's
folded kernel ``G_T P A`` for that one lobe), never recomputed.

Solving: the system is assembled in normal-equation form, ``H_c = sum a_s w_v t_v t_v^T + kappa
diag(W)^2`` (``n_l x n_l``) and ``g_c = sum a_s w_v I'_c t_v``, so the cost depends on the number of
lights and painted vertices, not on the mesh. Each stroke's contribution is cached (per stroke
id and view) and updated incrementally: a recolour touches only ``g``, a growing stroke adds the
outer products of its new or re-weighted vertices, a moved specular lobe recomputes one column.
The NNLS is an active-set method on ``(H, g)``: block principal pivoting (Kim & Park 2011, with
their single-exchange backup rule, so it terminates), warm-started from the previous solution's
passive set; channels warm-start from each other. If it does not converge in its iteration cap
it falls back to ``scipy.optimize.nnls`` (Lawson-Hanson) on the Cholesky factor of ``H``.

Per-stroke residuals (:class:`StrokeResult`) follow every solve, computed exactly from the
cached quadratic forms. Vertices whose rows are zero (back-facing from the stroke's camera, or
fully occluded) are *unreachable*: they cannot influence the solution, and a stroke with none
reachable is reported with ``status = "unreachable"`` (partly reachable: ``"partial"``) and a
warning, never dropped silently.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from . import srbf
from .errors import IbrushError
from .lighting import Lighting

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
#: a vertex is unreachable when its largest transfer is below this fraction of the view's largest
UNREACHABLE = 1e-9


def specular_bandwidth(n_base: int) -> float:
    """Bandwidth of the L-SRBF a specular stroke adds: that of the next icosphere level's
    ``4 n_base - 6`` uniform lobes (162 -> 642, 642 -> 2562: about a quarter of the variance of
    the base lobes; lambda 12.6 on the 162 grid, 50.3 on the 642 grid)."""
    return srbf.lighting_bandwidth(4 * int(n_base) - 6)


# --------------------------------------------------------------------------- NNLS
@dataclass
class NNLSInfo:
    iterations: int = 0
    method: str = "bpp"
    warm: bool = False


def nnls_gram(H, g, passive=None, *, max_iter: int | None = None) -> tuple[np.ndarray, NNLSInfo]:
    """Non-negative least squares in normal-equation form: ``argmin_{x >= 0} x^T H x / 2 - g^T x``
    for a symmetric positive definite ``H (n, n)`` (equivalently ``min |A x - b|`` with
    ``H = A^T A``, ``g = A^T b``).

    Block principal pivoting (Kim & Park, SIAM J. Sci. Comput. 33(6), 2011), an active-set
    method that exchanges whole groups of variables between the passive (free) and active
    (zero) sets, with the single-exchange backup rule that guarantees termination. ``passive``
    (bool ``(n,)``) warm-starts it from a previous passive set. Falls back to
    ``scipy.optimize.nnls`` on the Cholesky factor after ``max_iter`` (default ``5 n + 50``)
    exchanges. Returns ``(x (n,) float64 >= 0, NNLSInfo)``.
    """
    from scipy.linalg import LinAlgError, cho_factor, cho_solve

    H = np.asarray(H, np.float64)
    g = np.asarray(g, np.float64)
    n = len(g)
    info = NNLSInfo(warm=passive is not None and bool(np.any(passive)))
    if n == 0:
        return np.zeros(0), info
    scale = max(float(np.abs(g).max()), 1e-300)
    hscale = max(float(np.abs(np.diag(H)).max()), 1e-300)
    tol_y = 1e-11 * scale
    max_iter = 5 * n + 50 if max_iter is None else max_iter
    F = np.zeros(n, bool) if passive is None else np.asarray(passive, bool).copy()

    def solve_on(F):
        x = np.zeros(n)
        if F.any():
            HF = H[np.ix_(F, F)]
            try:
                x[F] = cho_solve(cho_factor(HF, check_finite=False), g[F], check_finite=False)
            except LinAlgError:
                HF = HF + np.eye(len(HF)) * (1e-12 * hscale)
                x[F] = np.linalg.solve(HF, g[F])
        y = H @ x - g
        y[F] = 0.0
        return x, y

    x, y = solve_on(F)
    alpha, beta = 3, n + 1
    for it in range(max_iter):
        tol_x = 1e-13 * max(float(np.abs(x).max()), 1e-300)
        bad = (F & (x < -tol_x)) | (~F & (y < -tol_y))
        nb = int(bad.sum())
        if nb == 0:
            info.iterations = it
            return np.maximum(x, 0.0), info
        if nb < beta:
            beta, alpha = nb, 3
            flip = bad
        elif alpha >= 1:
            alpha -= 1
            flip = bad
        else:
            flip = np.zeros(n, bool)
            flip[np.nonzero(bad)[0].max()] = True
        F ^= flip
        x, y = solve_on(F)
    # fallback: Lawson-Hanson on the Cholesky factor (min |R x - R^-T g|)
    from scipy.optimize import nnls

    info.method, info.iterations = "scipy", max_iter
    try:
        R = np.linalg.cholesky(H).T
    except np.linalg.LinAlgError:
        R = np.linalg.cholesky(H + np.eye(n) * (1e-12 * hscale)).T
    d = np.linalg.solve(R.T, g)
    x, _ = nnls(R, d, maxiter=50 * n)
    return x, info


_controller = None


def _blas_controller():
    """The process's :class:`threadpoolctl.ThreadpoolController` (created once: cheap limits)."""
    global _controller
    if _controller is None:
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController()
    return _controller


def _weighted_gram(R, w, R2=None) -> np.ndarray:
    """``R^T diag(w) R2`` (``R2`` defaults to ``R``) for rows ``(m, n)``, weights ``(m,)`` of either sign."""
    return (R * w[:, None]).T @ (R if R2 is None else R2)


# --------------------------------------------------------------------------- results
@dataclass
class StrokeResult:
    """How well the solved lighting renders one stroke (linear HDR RGB radiance).

    ``target``: the painted colour ``(3,)``; ``rendered``: the brush-weighted mean radiance over
    the stroke's reachable vertices ``(3,)``; ``rms``: root-mean-square error per channel over
    those vertices ``(3,)``; ``relative``: ``|rms| / |target|`` (0 = matched); ``status``:
    ``"ok"``, ``"partial"`` (some vertices unreachable), ``"unreachable"`` (none reachable: the
    stroke has no effect), or ``"disabled"``/``"empty"``.
    """

    id: str
    brush: str
    target: np.ndarray
    rendered: np.ndarray
    rms: np.ndarray
    relative: float
    n_vertices: int
    n_reachable: int
    status: str
    lobe: int | None = None  # index of the L-SRBF the stroke added (specular strokes)

    def to_dict(self) -> dict:
        return {"id": self.id, "brush": self.brush, "target": self.target.tolist(),
                "rendered": self.rendered.tolist(), "rms": self.rms.tolist(), "relative": float(self.relative),
                "n_vertices": self.n_vertices, "n_reachable": self.n_reachable, "status": self.status,
                "lobe": self.lobe}


@dataclass
class Solution:
    """The result of :meth:`Solver.solve`. ``seconds``: the solve, excluding the one-time
    construction of views (camera positions seen for the first time, ``timings["views"]``);
    ``timings`` also has ``assemble`` (per-stroke sums), ``nnls`` and ``total``."""

    lighting: Lighting
    results: list
    seconds: float
    warnings: list = field(default_factory=list)
    iterations: tuple = ()
    methods: tuple = ()
    n_painted: int = 0
    timings: dict = field(default_factory=dict)

    @property
    def n_lights(self) -> int:
        return self.lighting.n

    @property
    def n_added(self) -> int:
        return self.lighting.n - self.lighting.n_base

    def result(self, stroke_id) -> StrokeResult:
        for r in self.results:
            if r.id == stroke_id:
                return r
        raise KeyError(stroke_id)

    def to_dict(self) -> dict:
        return {"n_lights": self.n_lights, "n_base": self.lighting.n_base, "n_added": self.n_added,
                "n_painted_vertices": self.n_painted, "solve_seconds": self.seconds, "timings": self.timings,
                "nnls_iterations": list(self.iterations), "nnls_methods": list(self.methods),
                "warnings": list(self.warnings), "strokes": [r.to_dict() for r in self.results]}


# --------------------------------------------------------------------------- views
def _lobe_key(centre, bandwidth) -> bytes:
    return np.round(np.append(np.asarray(centre, np.float64), float(bandwidth)), 12).tobytes()


def _eye_key(eye) -> bytes:
    return np.round(np.asarray(eye, np.float64), 9).tobytes()


class _View:
    """T' of one camera position: base-grid components plus extra columns per added lobe."""

    def __init__(self, engine, eye, base_centres, base_bw, keep_samples=True):
        t0 = time.perf_counter()
        self.engine = engine
        self.eye = np.asarray(eye, np.float64)
        samples, colors, front = engine.transfer_samples(self.eye)
        K = engine.kernel(base_centres, base_bw)
        n = len(front)
        self.colors = colors  # (k, n, 3)
        self.front = front
        self.comps = []
        for k in range(engine.k):
            c = np.zeros((n, K.shape[1]), np.float32)
            c[front] = samples[k] @ K
            self.comps.append(c)
        self.samples = samples if keep_samples else None
        self.extra: dict[bytes, np.ndarray] = {}  # lobe key -> (k, n) float32
        self.tmax = float(self.row_scale(np.arange(n)).max()) if n else 0.0
        self.seconds = time.perf_counter() - t0

    def row_scale(self, ids) -> np.ndarray:
        """An upper bound ``(len(ids),)`` of each vertex's largest ``|T'|`` entry (0 exactly for
        back-facing and fully occluded vertices); colour components may carry either sign."""
        cabs = np.abs(self.colors[:, ids, :]).max(2)  # (k, m)
        out = np.zeros(len(ids))
        for k, c in enumerate(self.comps):
            out += np.abs(c[ids]).max(1) * cabs[k]
        return out

    def column(self, centre, bw) -> np.ndarray:
        key = _lobe_key(centre, bw)
        if key not in self.extra:
            eng = self.engine
            kvec = eng.kernel(np.asarray(centre, np.float64)[None], np.array([float(bw)]))[:, 0]
            samples = self.samples
            if samples is None:
                samples, _, _ = eng.transfer_samples(self.eye)
            col = np.zeros((eng.k, len(self.front)), np.float32)
            col[:, self.front] = samples @ kvec
            if len(self.extra) > 64:
                self.extra.pop(next(iter(self.extra)))
            self.extra[key] = col
        return self.extra[key]

    def component_rows(self, ids, lobes) -> np.ndarray:
        """``(k, len(ids), n_base + len(lobes))`` float64 rows of each colour component."""
        out = np.empty((len(self.comps), len(ids), self.comps[0].shape[1] + len(lobes)))
        nb = self.comps[0].shape[1]
        for k, c in enumerate(self.comps):
            out[k, :, :nb] = c[ids]
        for j, (centre, bw) in enumerate(lobes):
            out[:, :, nb + j] = self.column(centre, bw)[:, ids]
        return out


# --------------------------------------------------------------------------- per-stroke cache
class _Entry:
    """Cached quadratic form of one stroke in one view: ``H (3, n, n)``, ``m (3, n) = sum w t``,
    the weight sums ``W_*`` ``(n,)``, the brush-weight sums, for the column keys ``cols``."""

    __slots__ = ("cols", "ids", "w", "H", "m", "Wd", "Ws", "sum_w", "reach_w", "n_reach", "reach")

    def __init__(self):
        self.cols: list = []
        self.ids = np.zeros(0, np.int64)
        self.w = np.zeros(0)


class Solver:
    """The inverse lighting solver for one scene (see the module docstring).

    Parameters
    ----------
    scene : Scene
    engine : TransferEngine, optional
        Defaults to :func:`ibrush.pipeline.engine_for` (process cached).
    count : int
        Number of uniform base L-SRBFs: 162 (default), 642 or 2562.
    base : Lighting, optional
        Base lobes to use instead of the uniform grid (e.g. a rotated grid); its first
        ``n_base`` lobes are taken.
    kappa, epsilon : float
        Regularisation of eq. 11 and the W floor (defaults: the paper's 1e-4 and 2e-4).
    diffuse_exponent : float
        Exponent ``p`` of the diffuse brush's weights ``w = (t'/max t')^p``; 1 is the paper's
        rule exactly, the default 1/4 is explained in the module docstring.
    invisible : float
        Relative-transfer threshold below which a light is invisible from a vertex.
    specular_lobes : bool
        Adaptive control on (default) or off.
    normalize : "mean" or "sum"
        ``"sum"`` is the paper's objective and ``W`` (sums over all painted vertices);
        ``"mean"`` (default) averages both over each stroke's vertices, then over the strokes
        (module docstring).
    max_views : int
        Views (camera positions) kept in memory, least recently used dropped.
    blas_threads : int or None
        BLAS threads while solving (see :meth:`solve`); ``None`` leaves the process setting.

    The UI calls :meth:`solve` on every change of the stroke list; per-view transfer is
    computed once per camera position (:meth:`view`), per-stroke sums once per stroke version.
    A solver is not thread-safe: use one per session (or a lock).
    """

    def __init__(self, scene, engine=None, *, count: int = 162, base: Lighting | None = None, kappa: float = KAPPA,
                 epsilon: float = EPSILON, diffuse_exponent: float = DIFFUSE_EXPONENT, invisible: float = INVISIBLE,
                 specular_lobes: bool = True, normalize: str = "mean", max_views: int = 4, keep_samples: bool = True,
                 blas_threads: int | None = 1):
        if normalize not in NORMALIZE:
            raise ValueError(f"normalize must be one of {NORMALIZE}")
        if not np.isfinite(diffuse_exponent) or diffuse_exponent < 0:
            raise ValueError("diffuse_exponent must be a finite number >= 0")
        if engine is None:
            from .pipeline import engine_for

            engine = engine_for(scene, progress=False)
        self.scene = scene
        self.engine = engine
        if base is None:
            base = Lighting.uniform(count)
        nb = base.n_base if base.n_base > 0 else base.n
        self.base_centres = np.ascontiguousarray(base.centres[:nb])
        self.base_bandwidths = np.ascontiguousarray(base.bandwidths[:nb])
        self.n_base = nb
        self.kappa = float(kappa)
        self.epsilon = float(epsilon)
        self.diffuse_exponent = float(diffuse_exponent)
        self.normalize = normalize
        self.blas_threads = blas_threads
        self.invisible = float(invisible)
        self.specular_lobes = bool(specular_lobes)
        self.spec_bandwidth = specular_bandwidth(nb)
        self.max_views = int(max_views)
        self.keep_samples = keep_samples
        self._base_S = srbf.single_integral(self.base_bandwidths)
        self._views: dict[bytes, _View] = {}
        self._entries: dict[tuple, _Entry] = {}
        self._prev: tuple | None = None  # (column keys, x (3, n))
        self._full: dict = {}

    # ------------------------------------------------------------------ views
    def view(self, eye) -> _View:
        """The cached view of camera position ``eye`` (a Camera or a ``(3,)`` world point)."""
        eye = np.asarray(getattr(eye, "origin", eye), np.float64)
        key = _eye_key(eye)
        v = self._views.pop(key, None)
        if v is None:
            v = _View(self.engine, eye, self.base_centres, self.base_bandwidths, self.keep_samples)
            while len(self._views) >= self.max_views:
                old = next(iter(self._views))
                self._views.pop(old)
                for k in [k for k in self._entries if k[1] == old]:
                    del self._entries[k]
        self._views[key] = v  # most recently used last
        return v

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
        return [(s.id, s.weighted_reflection(self.scene), self.spec_bandwidth) for s in active if s.brush == "specular"]

    def view_transfer(self, eye, lighting: Lighting):
        """A full :class:`~ibrush.transfer.ViewTransfer` for ``lighting``'s lobes from ``eye``,
        built from the cached view when the lighting's base lobes are this solver's (its extra
        lobes become extra columns), else from the cached transfer samples with the engine's
        kernel for the lighting's lobes (a rotated lighting), else by :meth:`TransferEngine.view`.
        Cached per lighting basis. This is for display: where the engine fills buried vertices
        from their neighbours (``TransferEngine.fill_buried``) so does this; the solver's own rows
        are never filled (a buried vertex receives no light, so it is unreachable)."""
        from .transfer import ViewTransfer

        eye = np.asarray(getattr(eye, "origin", eye), np.float64)
        key = (_eye_key(eye), lighting.centres.tobytes(), lighting.bandwidths.tobytes())
        if key in self._full:
            return self._full[key]
        nb = self.n_base
        if (lighting.n >= nb and np.array_equal(lighting.centres[:nb], self.base_centres)
                and np.array_equal(lighting.bandwidths[:nb], self.base_bandwidths)):
            v = self.view(eye)
            lobes = list(zip(lighting.centres[nb:], lighting.bandwidths[nb:]))
            comps = []
            fill = getattr(self.engine, "_fill", None) if getattr(self.engine, "fill_buried", False) else None
            for k, c in enumerate(v.comps):
                if lobes:
                    extra = np.stack([v.column(ce, bw)[k] for ce, bw in lobes], 1)
                    c = np.concatenate([c, extra], 1)
                if fill is not None and len(fill[0]):  # display only: as TransferEngine.view does
                    c = c.copy() if not lobes else c
                    c[fill[0]] = fill[1] @ c
                comps.append(c)
            vt = ViewTransfer(comps, v.colors, v.front, eye, v.seconds)
        else:
            v = self.view(eye)
            if v.samples is not None:
                K = self.engine.kernel(lighting.centres, lighting.bandwidths)
                fill = getattr(self.engine, "_fill", None) if getattr(self.engine, "fill_buried", False) else None
                comps = []
                for k in range(len(v.comps)):
                    c = np.zeros((len(v.front), K.shape[1]), np.float32)
                    c[v.front] = v.samples[k] @ K
                    if fill is not None and len(fill[0]):
                        c[fill[0]] = fill[1] @ c
                    comps.append(c)
                vt = ViewTransfer(comps, v.colors, v.front, eye, v.seconds)
            else:
                vt = self.engine.view(eye, lighting.centres, lighting.bandwidths)
        if len(self._full) >= 2:
            self._full.pop(next(iter(self._full)))
        self._full[key] = vt
        return vt

    def radiance(self, eye, lighting: Lighting, quality: str = "full") -> np.ndarray:
        """Vertex radiance ``(n_vertices, 3)`` float32 toward ``eye`` under ``lighting`` (its sharp
        lights by :mod:`ibrush.sharp`, at ``quality`` "full" or "coarse")."""
        I = self.view_transfer(eye, lighting).radiance(lighting.coeffs)
        if getattr(lighting, "sharp", None):
            from .sharp import sharp_radiance

            I = I + sharp_radiance(self.engine, eye, lighting, quality)
        return I

    def rendered(self, stroke, lighting: Lighting) -> np.ndarray:
        """What ``lighting`` renders on a stroke from its own camera: the brush-weighted mean
        radiance ``(3,)`` over its reachable vertices (as :attr:`StrokeResult.rendered`; zeros
        if none is reachable)."""
        ids = stroke.vertex_ids
        if len(ids) == 0:
            return np.zeros(3)
        reach = self._reach(self.view(stroke.eye), ids)
        if not reach.any():
            return np.zeros(3)
        I = self.radiance(stroke.eye, lighting)[ids[reach]].astype(np.float64)
        w = stroke.weights[reach][:, None]
        return (w * I).sum(0) / w.sum()

    # ------------------------------------------------------------------ per-stroke sums
    def _vertex_terms(self, view: _View, ids, lobes):
        """Masked rows ``(3, m, n_l)``, per-vertex weight rows (diffuse, specular) ``(2, m, n_l)``
        and reachability ``(m,)`` for vertices ``ids``."""
        cr = view.component_rows(ids, lobes)  # (k, m, n_l)
        col = view.colors[:, ids, :]  # (k, m, 3)
        rows = np.einsum("kmc,kmj->cmj", col, cr)  # (3, m, n_l)
        tsum = rows.sum(0)  # (m, n_l)
        S = np.concatenate([self._base_S, srbf.single_integral(np.array([l[1] for l in lobes]))]) if lobes \
            else self._base_S
        per = tsum / S[None, :]
        nb = self.n_base
        mx = per[:, :nb].max(1) if len(ids) else np.zeros(0)
        reach = self._reach(view, ids) if len(ids) else np.zeros(0, bool)
        rel = np.clip(per / np.where(mx > 0, mx, 1.0)[:, None], 0.0, 1.0)
        vis = (rel > self.invisible) & reach[:, None]
        rows = rows * vis[None]
        Wv = np.stack([np.where(vis, rel ** self.diffuse_exponent, 0.0), np.where(vis, 1.0 - rel, 0.0)])
        # when every vertex has the same colour factors (one part), the three channel Grams are
        # combinations of the k(k+1)/2 component Grams: keep the masked component rows for that
        uniform = len(ids) > 0 and bool(np.all(col == col[:, :1, :]))
        comp = (cr * vis[None], col[:, 0, :]) if uniform else None
        return rows, Wv, reach, comp

    @staticmethod
    def _add_grams(H, rows, comp, w) -> None:
        """``H[c] += rows[c]^T diag(w) rows[c]``, through the component Grams when the colour
        factors are uniform (1 product instead of 3 for a Lambertian part)."""
        # only the lights some of these vertices see (invisible ones are zero columns)
        nz = np.flatnonzero(np.any(rows != 0, axis=(0, 1)))
        if len(nz) == 0:
            return
        n = H.shape[-1]
        if len(nz) > 0.75 * n:  # nearly all lights: dense products beat fancy-indexed updates
            nz = np.arange(n)
            sub = (slice(None), slice(None))
        else:
            sub = np.ix_(nz, nz)
        if comp is not None and comp[0].shape[0] * (comp[0].shape[0] + 1) // 2 < 3:
            cr, col = comp
            k = cr.shape[0]
            for a in range(k):
                for b in range(a, k):
                    G = _weighted_gram(cr[a][:, nz], w, cr[b][:, nz])
                    if b != a:
                        G = G + G.T
                    for c in range(3):
                        H[c][sub] += (col[a, c] * col[b, c]) * G
            return
        for c in range(3):
            H[c][sub] += _weighted_gram(rows[c][:, nz], w)

    def _entry(self, stroke, lobes, cols) -> _Entry:
        view = self.view(stroke.eye)
        key = (stroke.id, _eye_key(stroke.eye))
        e = self._entries.get(key)
        nl = self.n_base + len(lobes)
        ids, w = stroke.vertex_ids, stroke.weights
        if e is not None and e.cols != cols:
            self._remap_columns(e, view, lobes, cols)
        if e is None or len(e.cols) != nl:
            e = _Entry()
            e.cols = cols
            e.H = np.zeros((3, nl, nl))
            e.m = np.zeros((3, nl))
            e.Wd = np.zeros(nl)
            e.Ws = np.zeros(nl)
            e.sum_w = e.reach_w = 0.0
            e.n_reach = 0
            e.reach = np.zeros(0, bool)
            self._entries[key] = e
        if not (np.array_equal(e.ids, ids) and np.array_equal(e.w, w)):
            # weight change per vertex over the union of old and new vertices
            union = np.union1d(e.ids, ids)
            dw = np.zeros(len(union))
            dw[np.searchsorted(union, ids)] += w
            dw[np.searchsorted(union, e.ids)] -= e.w
            ch = np.nonzero(dw != 0)[0]
            full = len(ch) >= len(ids)
            if full:  # cheaper to rebuild from the new vertices
                vids, dws = ids, w
                e.H[:] = 0
                e.m[:] = 0
                e.Wd[:] = e.Ws[:] = 0
                e.sum_w = e.reach_w = 0.0
            else:
                vids, dws = union[ch], dw[ch]
            rows, Wv, reach, comp = self._vertex_terms(view, vids, lobes)
            self._add_grams(e.H, rows, comp, dws)
            for c in range(3):
                e.m[c] += dws @ rows[c]
            e.Wd += dws @ Wv[0]
            e.Ws += dws @ Wv[1]
            e.sum_w += float(dws.sum())
            e.reach_w += float(dws[reach].sum())
            e.ids, e.w = ids, w
            # reachability per vertex of the current stroke (cheap: one max per row)
            if full:
                e.reach = reach
            else:
                e.reach = self._reach(view, ids)
            e.n_reach = int(e.reach.sum())
        return e

    def _reach(self, view, ids) -> np.ndarray:
        return view.row_scale(ids) > UNREACHABLE * max(view.tmax, 1e-300)

    def _remap_columns(self, e: _Entry, view, lobes, cols) -> None:
        """Carry an entry over to a new basis with the same base grid: keep the blocks of the
        columns both share, compute the new columns from the rows of the entry's vertices."""
        nb = self.n_base
        old = {k: i for i, k in enumerate(e.cols)}
        nl = nb + len(lobes)
        keep_new = [j for j, k in enumerate(cols) if k in old]
        keep_old = [old[cols[j]] for j in keep_new]
        new = [j for j, k in enumerate(cols) if k not in old]
        H = np.zeros((3, nl, nl))
        m = np.zeros((3, nl))
        ix_n, ix_o = np.ix_(keep_new, keep_new), np.ix_(keep_old, keep_old)
        for c in range(3):
            H[c][ix_n] = e.H[c][ix_o]
        m[:, keep_new] = e.m[:, keep_old]
        Wd, Ws = np.zeros(nl), np.zeros(nl)
        for a, b in ((Wd, e.Wd), (Ws, e.Ws)):
            a[keep_new] = b[keep_old]
        if new and len(e.ids):
            rows, Wv, _, _ = self._vertex_terms(view, e.ids, lobes)
            for c in range(3):
                rw = rows[c] * e.w[:, None]
                Hn = rw.T @ rows[c][:, new]  # (nl, len(new))
                H[c][:, new] = Hn
                H[c][new, :] = Hn.T
                m[c, new] = rw[:, new].sum(0)
            Wd[new] = e.w @ Wv[0][:, new]
            Ws[new] = e.w @ Wv[1][:, new]
        e.H, e.m, e.Wd, e.Ws, e.cols = H, m, Wd, Ws, cols

    # ------------------------------------------------------------------ solve
    def default_lighting(self) -> Lighting:
        from .lighting import preset

        return preset(self.scene.default_lighting, self.n_base) if self.n_base in (162, 642, 2562) \
            else Lighting.uniform(self.n_base, (0.5, 0.5, 0.5))

    def solve(self, strokes, *, warm: bool = True) -> Solution:
        """Solve eqs. 11-12 for ``strokes`` (a list of :class:`~ibrush.strokes.Stroke`).

        Disabled strokes and strokes without vertices are skipped (and reported). With no
        stroke to fit, returns the scene's default lighting and a warning. ``warm`` starts
        the NNLS from the previous solve's passive set. The small dense algebra runs with
        ``blas_threads`` BLAS threads (1 by default: on a busy 2-core machine multi-threaded
        BLAS made these n_l-sized products and factorisations 10-30 times slower).
        """
        if self.blas_threads is None:
            return self._solve(strokes, warm)
        with _blas_controller().limit(limits=self.blas_threads, user_api="blas"):
            return self._solve(strokes, warm)

    def _solve(self, strokes, warm: bool) -> Solution:
        t0 = time.perf_counter()
        timings = {}
        strokes = list(strokes)
        ids_seen = set()
        for s in strokes:
            if s.id in ids_seen:
                raise IbrushError(f"stroke '{s.id}': duplicate stroke id", field="id")
            ids_seen.add(s.id)
            if s.n_vertices and int(s.vertex_ids.max()) >= self.scene.n_vertices:
                raise IbrushError(f"stroke '{s.id}': vertex id {int(s.vertex_ids.max())} is outside the mesh "
                                  f"({self.scene.n_vertices} vertices)", field="vertices")
        active = [s for s in strokes if s.enabled and s.n_vertices]
        warnings = []
        results = []
        if not active:
            L = self.default_lighting()
            warnings.append("no enabled strokes to fit: using the scene's default lighting "
                            f"'{self.scene.default_lighting}'")
            for s in strokes:
                z = np.zeros(3)
                results.append(StrokeResult(s.id, s.brush, s.color.copy(), z, z, float("nan"), s.n_vertices, 0,
                                            "disabled" if not s.enabled else "empty"))
            return Solution(L, results, time.perf_counter() - t0, warnings)
        lobes = [(l[1], l[2]) for l in self._lobes(active)]
        owners = [l[0] for l in self._lobes(active)] if lobes else []
        cols = [("base", j) for j in range(self.n_base)] + [_lobe_key(c, b) for c, b in lobes]
        nl = len(cols)
        # drop cached entries of strokes no longer present
        live = {s.id for s in active}
        for k in [k for k in self._entries if k[0] not in live]:
            del self._entries[k]
        tv = time.perf_counter()
        for eye in {_eye_key(s.eye): s.eye for s in active}.values():  # one-time per camera position
            self.view(eye)
        timings["views"] = time.perf_counter() - tv
        ta = time.perf_counter()
        entries = [self._entry(s, lobes, cols) for s in active]
        timings["assemble"] = time.perf_counter() - ta
        H = np.zeros((3, nl, nl))
        g = np.zeros((3, nl))
        W = np.zeros(nl)
        n_fit = sum(1 for e in entries if e.reach_w > 0)
        for s, e in zip(active, entries):
            if e.reach_w <= 0:
                continue
            f = 1.0 if self.normalize == "sum" else 1.0 / (n_fit * e.reach_w)
            H += f * e.H
            g += f * s.color[:, None] * e.m
            W += f * (e.Ws if s.brush == "specular" else e.Wd)
        W += self.epsilon
        reg = self.kappa * W * W
        idx = np.arange(nl)
        H[:, idx, idx] += reg[None, :]
        # warm start: previous solution mapped onto the current columns
        passive = None
        if warm and self._prev is not None:
            pcols, px = self._prev
            pos = {k: i for i, k in enumerate(pcols)}
            passive = np.zeros((3, nl), bool)
            for j, k in enumerate(cols):
                if k in pos:
                    passive[:, j] = px[:, pos[k]] > 0
        tn = time.perf_counter()
        X = np.zeros((3, nl))
        iters, methods = [], []
        for c in range(3):
            # lights no painted vertex sees in this channel have no data term (zero row and
            # column, g = 0): x = 0 is optimal for them, so they leave the NNLS
            live = np.nonzero(H[c][idx, idx] > reg * (1.0 + 1e-9))[0]
            if len(live) == 0:
                iters.append(0)
                methods.append("none")
                continue
            p0 = passive[c] if passive is not None else (X[c - 1] > 0 if c else None)
            Hc = H[c][np.ix_(live, live)]
            X[c, live], info = nnls_gram(Hc, g[c, live], None if p0 is None else p0[live])
            iters.append(info.iterations)
            methods.append(info.method)
        timings["nnls"] = time.perf_counter() - tn
        self._prev = (cols, X.copy())
        centres = np.vstack([self.base_centres] + [np.asarray(c)[None] for c, _ in lobes]) if lobes else self.base_centres
        bws = np.concatenate([self.base_bandwidths, [b for _, b in lobes]])
        L = Lighting(centres, bws, X.T.copy(), name="solved", n_base=self.n_base)
        # residuals
        n_painted = 0
        by_id = {s.id: (s, e) for s, e in zip(active, entries)}
        lobe_of = {o: self.n_base + j for j, o in enumerate(owners)}
        for s in strokes:
            if s.id not in by_id:
                z = np.zeros(3)
                results.append(StrokeResult(s.id, s.brush, s.color.copy(), z, z, float("nan"), s.n_vertices, 0,
                                            "disabled" if not s.enabled else "empty"))
                continue
            _, e = by_id[s.id]
            n_painted += s.n_vertices
            results.append(self._result(s, e, X, lobe_of.get(s.id)))
            r = results[-1]
            if r.status == "unreachable":
                warnings.append(f"stroke '{s.id}': none of its {s.n_vertices} vertices can be lit from its view "
                                "(back-facing or fully occluded); it has no effect")
            elif r.status == "partial":
                warnings.append(f"stroke '{s.id}': {s.n_vertices - r.n_reachable} of {s.n_vertices} vertices are "
                                "back-facing or fully occluded from its view and cannot be lit")
        timings["total"] = time.perf_counter() - t0
        sec = timings["total"] - timings["views"]
        return Solution(L, results, sec, warnings, tuple(iters), tuple(methods), n_painted, timings)

    def _result(self, s, e: _Entry, X, lobe) -> StrokeResult:
        b = s.color
        if e.n_reach == 0 or e.reach_w <= 0:
            z = np.zeros(3)
            return StrokeResult(s.id, s.brush, b.copy(), z, b.copy(), 1.0, s.n_vertices, 0, "unreachable", lobe)
        rendered = np.einsum("cj,cj->c", e.m, X) / e.reach_w
        quad = np.array([X[c] @ e.H[c] @ X[c] for c in range(3)])
        mse = (b * b * e.reach_w - 2 * b * np.einsum("cj,cj->c", e.m, X) + quad) / e.reach_w
        rms = np.sqrt(np.maximum(mse, 0.0))
        rel = float(np.linalg.norm(rms) / max(np.linalg.norm(b), 1e-12)) if np.linalg.norm(b) > 0 \
            else float(np.linalg.norm(rms))
        status = "ok" if e.n_reach == s.n_vertices else "partial"
        return StrokeResult(s.id, s.brush, b.copy(), rendered, rms, rel, s.n_vertices, e.n_reach, status, lobe)


def solve(scene, strokes, *, count: int = 162, engine=None, **kw) -> Solution:
    """One-shot convenience: ``Solver(scene, engine, count=count, **kw).solve(strokes)``."""
    return Solver(scene, engine, count=count, **kw).solve(strokes)
