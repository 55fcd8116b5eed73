"""The strokes' normal equations, assembled from rows and kept incrementally.

Per stroke and view the solver keeps a :class:`StrokeRows`: the stroke's vertices and brush
weights, its masked rows of ``T'`` per colour component ``(k, m, n_l)`` float64 (invisible lights
and unreachable vertices zeroed, see :func:`vertex_terms`), the colour factors ``(k, m, 3)``, and
the cheap sums ``m_c = sum_v w_v t_vc`` ``(3, n_l)`` and ``W`` (diffuse and specular)
``(n_l,)``. Never a per-stroke ``n_l x n_l`` matrix.

:class:`NormalSystem` holds *one* ``(3, n_l, n_l)`` system, ``sum_s a_s R_s^T diag(w_s) R_s`` per
RGB channel (``R_s`` the stroke's channel rows, ``a_s`` its factor: 1 for the paper's sums,
``1 / reach_w`` for per-stroke means), updated by differences:

* a new stroke adds its rank-``m`` update: the rows of all new strokes are stacked
  :data:`CHUNK_ROWS` at a time into one product buffer per channel, scaled by ``sqrt(a_s w)`` and the
  colours on the way (no channel rows are kept), one BLAS ``syrk`` per chunk and channel;
* a recoloured stroke changes nothing here (only the right-hand side ``g``, assembled from ``m``);
* a grown or re-weighted stroke adds the update of its changed vertices; when its factor ``a_s``
  changes too (per-stroke means), the stroke becomes the *hot* stroke whose unscaled matrix is kept
  apart (one more ``(3, n_l, n_l)``), so that further growth stays a rank-``k`` update;
* a removed stroke subtracts its contribution, or the system is rebuilt from the rows when that is
  cheaper; after :data:`MAX_SUBTRACTIONS` subtractions it is rebuilt from the rows anyway, so
  rounding does not accumulate;
* a basis change (specular lobes added, moved, removed) keeps the shared blocks and computes only
  the new columns from the rows.

Memory: ``painted vertices x n_l x (8 k + ...)`` bytes of rows plus two ``3 n_l^2`` float64 systems.
"""
from __future__ import annotations

import contextlib

import numpy as np

from ..core import budget
from ..core.cancel import Cancelled, checkpoint
from .nnls import blas_controller

#: subtractions after which the system is rebuilt from the strokes' rows
MAX_SUBTRACTIONS = 100
#: rows stacked per product (strokes' rows are batched, a longer stroke sliced)
CHUNK_ROWS = 2048


# --------------------------------------------------------------------------- per-vertex terms
def channel_rows(col, cr) -> np.ndarray:
    """``rows[c] = sum_k col[k, :, c] cr[k]``: ``(3, m, n)`` float64 channel rows from component rows
    ``cr (k, m, n)`` and colour factors ``col (k, m, 3)`` (scalar products when the colours are
    the same for every row)."""
    k, m, n = cr.shape
    out = np.empty((3, m, n))
    uniform = m > 0 and bool(np.all(col == col[:, :1, :]))
    for c in range(3):
        for j in range(k):
            f = np.float64(col[j, 0, c]) if uniform else col[j, :, c, None].astype(np.float64)
            if j == 0:
                np.multiply(cr[j], f, out=out[c])
            else:
                out[c] += cr[j] * f
    return out


def _power(x, p: float) -> np.ndarray:
    if p == 0.25:
        return np.sqrt(np.sqrt(x))
    if p == 0.5:
        return np.sqrt(x)
    if p == 1.0:
        return x.copy()
    return x ** p


def vertex_terms(view, ids, lobes, base_S, lobe_S, n_base: int, invisible: float, diffuse_exponent: float,
                 reach, rows: bool = True) -> tuple:
    """Masked rows, weight rows and reachability for the vertices ``ids`` of one view.

    ``lobes``: ``[(centre (3,), bandwidth)]`` added after the ``n_base`` base lobes; ``base_S``,
    ``lobe_S``: the lobes' integrals ``int G``; ``reach (m,)`` bool. Returns ``(rows, Wv, reach,
    (crm, col, lights))``: ``rows (3, m, n_l)`` float64 the masked channel rows (``None`` with one
    colour component, or when ``rows=False``: the solver's system builds what it needs from
    ``crm``), ``Wv = (diffuse, specular)`` weight rows ``(m, n_l)`` each, ``crm (k, m, n_l)`` the
    masked component rows with their colours ``col (k, m, 3)`` (``rows = sum_k col_k crm_k``),
    ``lights (n_l,)`` bool: the lights some of these rows see. Rows of light ``j`` with relative
    transfer ``r <= invisible`` (or of an unreachable vertex) are 0.
    """
    cr = view.component_rows(ids, lobes)  # (k, m, n_l) float64, a new array: masked in place below
    col = view.colors[:, ids, :]  # (k, m, 3)
    # relative transfer per unit power: t' summed over RGB, divided by int G, by the base maximum
    csum = col.astype(np.float64).sum(2)  # (k, m)
    one = len(ids) > 0 and bool(np.all(csum == csum[:, :1]))  # one colour per component (one material)
    fac = (lambda j: csum[j, 0]) if one else (lambda j: csum[j][:, None])
    per = np.multiply(cr[0], fac(0))
    if cr.shape[0] > 1:
        tmp = np.empty_like(per)
        for j in range(1, cr.shape[0]):
            per += np.multiply(cr[j], fac(j), out=tmp)
    S = np.concatenate([base_S, lobe_S]) if len(lobe_S) else base_S
    np.divide(per, S[None, :], out=per)
    mx = per[:, :n_base].max(1) if len(ids) else np.zeros(0)
    rel = np.divide(per, np.where(mx > 0, mx, 1.0)[:, None], out=per)
    np.clip(rel, 0.0, 1.0, out=rel)
    vis = rel > invisible
    if not reach.all():
        vis &= reach[:, None]
    visf = vis.astype(np.float64)  # multiplying by a float 0/1 mask is cheaper than by a bool one
    cr *= visf[None]  # the masked component rows
    out = channel_rows(col, cr) if rows and cr.shape[0] > 1 else None
    Wd = _power(rel, diffuse_exponent)
    Wd *= visf
    Ws = np.subtract(1.0, rel, out=rel)
    Ws *= visf
    return out, (Wd, Ws), reach, (cr, col, vis.any(0) if len(ids) else np.zeros(cr.shape[2], bool))


class StrokeRows:
    """One stroke's data in one view (see the module docstring); immutable once built.

    ``ids (m,)``, ``w (m,)``, ``cols`` (column keys), ``crm (k, m, n_l)`` float64 masked component
    rows, ``col (k, m, 3)`` float32 colour factors, ``reach (m,)`` bool, ``lights (n_l,)`` bool (the
    lights some of its rows see), ``clights (3, n_l)`` bool (per RGB channel: the lights some of
    its rows see through a colour factor that is not 0 in that channel, :func:`channel_lights`),
    ``msum (3, n_l)``, ``Wd, Ws (n_l,)``, ``sum_w``, ``reach_w`` (brush weight of the reachable
    vertices), ``n_reach``, ``eye`` (the camera position of its view, ``(3,)``).
    """

    __slots__ = ("eye", "ids", "w", "cols", "crm", "col", "reach", "lights", "clights", "msum", "Wd", "Ws", "sum_w",
                 "reach_w", "n_reach")

    @property
    def m(self) -> int:
        return len(self.ids)

    @property
    def nbytes(self) -> int:
        return int(self.crm.nbytes + self.col.nbytes + 8 * 5 * len(self.Wd))

    def channel_rows(self, sel=None) -> np.ndarray:
        """``(3, m', n_l)`` float64 rows per RGB channel (all vertices, or positions ``sel``)."""
        crm, col = (self.crm, self.col) if sel is None else (self.crm[:, sel], self.col[:, sel])
        return channel_rows(col, crm)

    def weighted_sum(self, values) -> np.ndarray:
        """``sum_v w_v values_vc r_vc`` ``(3, n_l)`` for per-vertex ``values (m, 3)`` (a radiance the
        fit takes off the target, e.g. the fixed sharp lights'), as :attr:`msum` is for ones."""
        return _msum(self.w[:, None] * np.asarray(values, np.float64), self.crm, self.col)

    def radiance(self, X) -> np.ndarray:
        """The fitted model's radiance ``(m, 3)`` for coefficients ``X (3, n_l)``."""
        out = np.zeros((self.m, 3))
        for k in range(self.crm.shape[0]):
            out += self.col[k] * (self.crm[k] @ X.T)
        return out


def _msum(w, crm, col) -> np.ndarray:
    """``m_c = sum_v w_vc r_vc`` ``(3, n_l)`` from the component rows ``crm (k, m, n_l)`` and their
    colours ``col (k, m, 3)`` (one pass over each component's rows); ``w (m,)`` or ``(m, 3)`` (per channel)."""
    w = w[:, None] if w.ndim == 1 else w
    out = (w * col[0].astype(np.float64)).T @ crm[0]
    for j in range(1, crm.shape[0]):
        out += (w * col[j].astype(np.float64)).T @ crm[j]
    return out


def build_rows(terms, ids, w, cols, eye=None) -> StrokeRows:
    """A :class:`StrokeRows` from :func:`vertex_terms` of all its vertices."""
    _, Wv, reach, (crm, col, lights) = terms
    r = StrokeRows()
    r.eye = eye
    r.ids, r.w, r.cols = np.asarray(ids, np.int64), np.asarray(w, np.float64), cols
    r.crm, r.col, r.reach, r.lights = crm, col, reach, lights
    r.clights = channel_lights(crm, col, lights)
    r.msum = _msum(r.w, crm, col) if len(ids) else np.zeros((3, len(cols)))
    r.Wd, r.Ws = r.w @ Wv[0], r.w @ Wv[1]
    r.sum_w = float(r.w.sum())
    r.reach_w = float(r.w[reach].sum())
    r.n_reach = int(reach.sum())
    return r


def update_rows(old: StrokeRows, ids, w, terms_of) -> tuple[StrokeRows, np.ndarray, np.ndarray]:
    """The stroke's new rows for vertices ``ids`` / weights ``w``, reusing ``old`` (same columns):
    only the vertices whose weight changed are recomputed (``terms_of(vids)`` gives their
    :func:`vertex_terms`). Returns ``(new, changed vertex ids, their weight change)``."""
    ids = np.asarray(ids, np.int64)
    w = np.asarray(w, np.float64)
    union = np.union1d(old.ids, ids)
    dw = np.zeros(len(union))
    dw[np.searchsorted(union, ids)] += w
    dw[np.searchsorted(union, old.ids)] -= old.w
    ch = np.nonzero(dw != 0)[0]
    vids, dws = union[ch], dw[ch]
    if len(ch) >= len(ids):  # cheaper to rebuild from the new vertices
        return build_rows(terms_of(ids), ids, w, old.cols, old.eye), vids, dws
    _, Wv, reach_v, (crm_v, col_v, _) = terms_of(vids)
    r = StrokeRows()
    r.eye = old.eye
    r.ids, r.w, r.cols = ids, w, old.cols
    r.msum = old.msum + _msum(dws, crm_v, col_v)
    r.Wd, r.Ws = old.Wd + dws @ Wv[0], old.Ws + dws @ Wv[1]
    r.sum_w = old.sum_w + float(dws.sum())
    # per-vertex arrays of the new vertex list: changed vertices from the fresh terms, the others
    # from the old rows
    pos_new = np.searchsorted(vids, ids)
    fresh = (pos_new < len(vids)) & (vids[np.minimum(pos_new, len(vids) - 1)] == ids)
    pos_old = np.searchsorted(old.ids, ids)
    k, nl = old.crm.shape[0], old.crm.shape[2]
    r.crm = np.empty((k, len(ids), nl))
    r.col = np.empty((k, len(ids), 3), old.col.dtype)
    r.reach = np.empty(len(ids), bool)
    keep = ~fresh
    r.crm[:, keep] = old.crm[:, pos_old[keep]]
    r.col[:, keep] = old.col[:, pos_old[keep]]
    r.reach[keep] = old.reach[pos_old[keep]]
    r.crm[:, fresh] = crm_v[:, pos_new[fresh]]
    r.col[:, fresh] = col_v[:, pos_new[fresh]]
    r.reach[fresh] = reach_v[pos_new[fresh]]
    r.lights = _lights(r.crm)
    r.clights = channel_lights(r.crm, r.col, r.lights)
    r.reach_w = float(w[r.reach].sum())
    r.n_reach = int(r.reach.sum())
    return r, vids, dws


def channel_lights(crm, col, lights) -> np.ndarray:
    """``(3, n_l)`` bool: per RGB channel, the lights some of the component rows ``crm (k, m, n_l)``
    see (nonzero) through a colour factor ``col (k, m, 3)`` that is not 0 in that channel; ``lights``:
    :func:`_lights` of ``crm``. These are the lights with a data term in the channel's normal
    equations: decided from the rows themselves (exact), never from the accumulated sums, whose
    rounding after a subtraction is not 0 (the live lights of :meth:`ibrush.solver.paper.Solver._nnls`)."""
    out = np.zeros((3, crm.shape[2]), bool)
    for c in range(3):
        nz = col[:, :, c] != 0  # (k, m)
        if nz.all():
            out[c] = lights
        elif nz.any():
            out[c] = np.any((crm != 0) & nz[:, :, None], axis=(0, 1))
    return out


def _lights(crm) -> np.ndarray:
    """``(n_l,)`` bool: the lights some of the component rows ``crm (k, m, n_l)`` see (nonzero)."""
    return np.any(crm != 0, axis=(0, 1)) if crm.shape[1] else np.zeros(crm.shape[2], bool)


# --------------------------------------------------------------------------- Gram products
# The (n, n) float64 matrices of this module are kept *lower-valid* while they are accumulated: only
# their lower triangle (row >= column) is meaningful; :func:`symmetrize` copies it to the upper one.
_UPPER = {}  # strictly-upper-triangle masks of the diagonal blocks, by size


def symmetrize(M) -> np.ndarray:
    """Copy the lower triangle of a square ``M`` onto its upper triangle, in place (strips of 64
    rows: each strip's part right of its diagonal block is one transposed copy, the block itself a
    masked copy; six times faster than per-element indexing at 642)."""
    n = M.shape[0]
    b = 64
    for i in range(0, n, b):
        e = min(n, i + b)
        M[i:e, e:] = M[e:, i:e].T
        D = M[i:e, i:e]
        mask = _UPPER.get(e - i)
        if mask is None:
            mask = _UPPER[e - i] = np.triu(np.ones((e - i, e - i), bool), 1)
        np.copyto(D, D.T, where=mask)
    return M


def syrk_lower(M, A, w, alpha: float = 1.0) -> None:
    """Lower triangle of ``M (n, n)`` (C-contiguous float64) ``+= alpha A^T diag(w) A`` for rows
    ``A (m, n)`` and weights ``w (m,)`` of either sign, in place (BLAS ``syrk`` on ``sqrt|w| A``,
    positive and negative weights apart)."""
    for sign in (1.0, -1.0):
        sel = (w > 0) if sign > 0 else (w < 0)
        if sel.any():
            _syrk(M, (A if sel.all() else A[sel]) * np.sqrt(np.abs(w[sel]))[:, None], sign * alpha)


def _syrk(M, B, alpha: float) -> None:
    """Lower triangle of ``M (n, n)`` (C-contiguous float64) ``+= alpha B^T B`` for C-contiguous
    rows ``B (m, n)``, in place (BLAS ``dsyrk``: ``M.T`` is Fortran-ordered, its upper triangle is
    ``M``'s lower one; :func:`_threads` threads for a large product)."""
    from scipy.linalg.blas import dsyrk

    with _threads(B.shape[0] * B.shape[1] ** 2):
        out = dsyrk(alpha, B.T, beta=1.0, c=M.T, lower=0, overwrite_c=1)
    if not np.shares_memory(out, M):  # f2py made a copy (never for a C-contiguous M)
        M[...] = out.T


#: BLAS threads for the large Gram products (``set_gram_threads``; ``None``: the caller's setting)
GRAM_THREADS: int | None = None
#: multiply-adds from which a Gram product uses GRAM_THREADS
GRAM_THREADS_FROM = 1e8


class gram_threads:
    """``with gram_threads(n):`` BLAS threads for the products of more than
    :data:`GRAM_THREADS_FROM` multiply-adds in the block (the solver runs its small algebra on one
    thread; a 2,000-row product at 642 lobes is worth both cores). ``None``: leave it alone.
    Process-wide, as BLAS thread limits are."""

    def __init__(self, n: int | None):
        self.n = None if n is None else max(1, int(n))

    def __enter__(self):
        global GRAM_THREADS
        self._prev, GRAM_THREADS = GRAM_THREADS, self.n
        return self

    def __exit__(self, *exc):
        global GRAM_THREADS
        GRAM_THREADS = self._prev
        return False


def _threads(macs: float):
    if GRAM_THREADS is None or macs < GRAM_THREADS_FROM:
        return contextlib.nullcontext()

    return blas_controller().limit(limits=GRAM_THREADS, user_api="blas")


def add_grams(H, comp, w, alpha: float = 1.0, lights=None) -> None:
    """``H[c] += alpha R_c^T diag(w) R_c`` (lower triangles) for the three channels, ``R_c = sum_k
    col[k, :, c] crm[k]`` the channel rows of ``comp = (crm (k, m, n), col (k, m, 3))``, weights
    ``w (m,)`` of either sign (positive and negative apart); ``lights (n,)`` bool: the lights some
    of these rows see (default: computed). See :func:`_add_parts`."""
    crm, col = comp
    if len(w) == 0:
        return
    lights = _lights(crm) if lights is None else lights
    for sign in (1.0, -1.0):
        sel = (w > 0) if sign > 0 else (w < 0)
        if sel.any():
            part = (crm, col, w) if sel.all() else (crm[:, sel], col[:, sel], w[sel])
            _add_parts(H, [part[:2] + (np.abs(part[2]), lights)], sign * alpha)


def _add_parts(H, parts, alpha: float, chunk: int = CHUNK_ROWS) -> None:
    """``H[c] += alpha sum_parts R_c^T diag(w) R_c`` (lower triangles) for ``parts = [(crm (k, m, n),
    col (k, m, 3), w (m,) >= 0, lights (n,) bool)]``: the rows are stacked up to ``chunk`` at a
    time (a longer part in slices) and written straight into one product buffer, scaled by
    ``sqrt(w)`` and the colours (no channel rows kept); each chunk's product runs over the lights
    its rows see; with one colour component and one colour (or grey colours) for all rows, one
    product serves the three channels."""
    parts = [p for p in parts if p[0].shape[1]]
    if not parts:
        return
    n = H.shape[-1]
    k = parts[0][0].shape[0]
    c0 = parts[0][1][:, :1, :]
    one = k == 1 and all(bool(np.all(p[1] == c0)) for p in parts)
    grey = k == 1 and not one and all(bool(np.all(p[1] == p[1][:, :, :1])) for p in parts)
    # pieces of at most `chunk` rows, grouped into chunks
    groups, cur, size = [], [], 0
    for crm, col, w, lights in parts:
        for i in range(0, crm.shape[1], chunk):
            piece = (crm[:, i:i + chunk], col[:, i:i + chunk], w[i:i + chunk], lights)
            if cur and size + piece[0].shape[1] > chunk:
                groups.append((cur, size))
                cur, size = [], 0
            cur.append(piece)
            size += piece[0].shape[1]
    groups.append((cur, size))
    for group, m in groups:
        checkpoint()  # a chunk: at most CHUNK_ROWS rows' products (ibrush.core.cancel)
        lights = group[0][3]
        for p in group[1:]:
            lights = lights | p[3]
        nz = np.flatnonzero(lights)
        if len(nz) == 0:
            continue
        full = len(nz) > 0.75 * n  # nearly all lights: dense products beat fancy-indexed updates
        width = n if full else len(nz)
        ix = None if full else np.ix_(nz, nz)
        B = np.empty((m, width))
        rb = max(8, (1 << 16) // width)  # rows per block of the temporaries (~0.5 MB: in cache)
        t1, t2 = (np.empty((rb, width)), np.empty((rb, width))) if k > 1 else (None, None)
        # per piece: the factor of each component's rows in each channel, sqrt(w) x colour
        facs = []
        for crm, col, w, _ in group:
            sw = np.sqrt(w)[:, None]
            facs.append(np.repeat(sw[None], k, 0) if one else sw[None] * col.astype(np.float64))  # (k, q, 1 or 3)

        def fill(c):
            """B = sqrt(w) x the channel-c rows of the group (grey / one colour: the component's)."""
            ch = 0 if c is None else c
            o = 0
            for (crm, _, _, _), f in zip(group, facs):
                q = crm.shape[1]
                for i in range(0, q, rb):
                    e = min(q, i + rb)
                    r = e - i
                    dst = B[o + i:o + e]
                    src = (lambda j: crm[j, i:e]) if full else (lambda j: crm[j, i:e][:, nz])
                    fc = f[:, i:e, min(ch, f.shape[2] - 1), None]  # (k, r, 1)
                    if k == 1:
                        np.multiply(src(0), fc[0], out=dst)
                        continue
                    np.multiply(src(0), fc[0], out=t1[:r])
                    for j in range(1, k):
                        np.multiply(src(j), fc[j], out=t2[:r])
                        np.add(t1[:r], t2[:r], out=dst if j == k - 1 else t1[:r])
                o += q

        if one or grey:
            # one colour: the channels' matrices are multiples of one; grey: they are equal
            fill(None)
            G = np.zeros((width, width))
            _syrk(G, B, 1.0)
            for c in range(3):
                f = alpha if grey else alpha * float(c0[0, 0, c]) ** 2
                if full:
                    _axpy(H[c], G, f)
                else:
                    H[c][ix] += f * G
            continue
        for c in range(3):
            fill(c)
            if full:
                _syrk(H[c], B, alpha)
            else:
                G = np.zeros((width, width))
                _syrk(G, B, alpha)
                H[c][ix] += G


def _axpy(Y, X, a: float) -> None:
    """``Y += a X`` in place for C-contiguous float64 arrays (BLAS ``daxpy``, no temporary)."""
    from scipy.linalg.blas import daxpy

    y = Y.reshape(-1)
    out = daxpy(X.reshape(-1), y, a=a)
    if not np.shares_memory(out, Y):
        Y += a * X


def gram(rec: StrokeRows, sel=None, w=None) -> np.ndarray:
    """``(3, n_l, n_l)`` ``sum_v w_v r_vc r_vc^T`` of a stroke's rows (positions ``sel``, weights
    ``w``; defaults: all vertices, the brush weights), lower-valid."""
    n = len(rec.cols)
    G = np.zeros((3, n, n))
    _add_rec(G, rec, sel, rec.w if w is None else w, 1.0)
    return G


def _add_rec(H, rec, sel, w, alpha) -> None:
    if sel is None:
        add_grams(H, (rec.crm, rec.col), w, alpha, rec.lights)
    else:
        add_grams(H, (rec.crm[:, sel], rec.col[:, sel]), w, alpha)


def _diff_parts(old: StrokeRows, new: StrokeRows):
    """Vertices whose weight differs between two versions of a stroke (same columns):
    ``[(rows record, positions, weight change)]``."""
    union = np.union1d(old.ids, new.ids)
    dw = np.zeros(len(union))
    in_new = np.zeros(len(union), bool)
    dw[np.searchsorted(union, new.ids)] += new.w
    in_new[np.searchsorted(union, new.ids)] = True
    dw[np.searchsorted(union, old.ids)] -= old.w
    ch = dw != 0
    parts = []
    a = union[ch & in_new]
    if len(a):
        parts.append((new, np.searchsorted(new.ids, a), dw[ch & in_new]))
    b = union[ch & ~in_new]
    if len(b):
        parts.append((old, np.searchsorted(old.ids, b), dw[ch & ~in_new]))
    return parts, int(ch.sum())


class NormalSystem:
    """``sum_s a_s R_s^T diag(w_s) R_s`` per channel over the strokes' rows (module docstring).

    :meth:`update` brings it to a new set of strokes ``{key: (StrokeRows, a)}`` and columns;
    :meth:`matrix` returns the ``(3, n_l, n_l)`` sum times a scale (a new array).
    """

    def __init__(self):
        self.cols: tuple = ()
        self.rest = np.zeros((3, 0, 0))
        self.members: dict = {}  # key -> (StrokeRows, a)
        self.hot = None  # key of the hot stroke (its matrix in hot_G, unscaled)
        self.hot_G = None
        self.subtractions = 0
        self.version = 0  # changes whenever the sum does
        self.stats = {"rebuilds": 0, "remaps": 0, "hot_switches": 0}

    @property
    def n(self) -> int:
        return len(self.cols)

    @property
    def nbytes(self) -> int:
        return int(self.rest.nbytes + (self.hot_G.nbytes if self.hot_G is not None else 0))

    def clear(self) -> None:
        v = self.version
        self.__init__()
        self.version = v + 1

    # ------------------------------------------------------------------ updates
    def _require(self, n: int, extra: int = 0) -> None:
        budget.require(8 * 3 * n * n * (3 + extra), f"the solver's normal equations ({n} L-SRBFs)", held=0)

    def _rebuild(self) -> None:
        n = self.n
        self.rest = np.zeros((3, n, n))
        batch = []
        for key, (rec, a) in self.members.items():
            if key == self.hot:
                continue
            batch.append((rec, a))
        self._add_batch(self.rest, batch, 1.0)
        if self.hot is not None:
            self.hot_G = gram(self.members[self.hot][0])
        self.subtractions = 0
        self.stats["rebuilds"] += 1

    def _add_batch(self, H, batch, sign) -> None:
        """``H += sign sum a_s G_s`` over ``batch = [(rec, a)]`` (``a > 0``): all strokes' rows
        stacked into few products (:func:`_add_parts`)."""
        _add_parts(H, [(r.crm, r.col, a * r.w, r.lights) for r, a in batch if r.m], sign)

    def _remap(self, cols, remap) -> None:
        old = {k: i for i, k in enumerate(self.cols)}
        n = len(cols)
        keep_new = [j for j, k in enumerate(cols) if k in old]
        keep_old = [old[cols[j]] for j in keep_new]
        new = [j for j, k in enumerate(cols) if k not in old]
        self._require(n, 1 if self.hot is not None else 0)
        ix_n, ix_o = np.ix_(keep_new, keep_new), np.ix_(keep_old, keep_old)

        def carry(M):
            out = np.zeros((3, n, n))
            for c in range(3):
                out[c][ix_n] = M[c][ix_o]
            return out

        for c in range(3):
            symmetrize(self.rest[c])
            if self.hot is not None:
                symmetrize(self.hot_G[c])
        rest = carry(self.rest)
        hot_G = carry(self.hot_G) if self.hot is not None else None
        members = {key: (remap(key, rec), a) for key, (rec, a) in self.members.items()}
        if new:
            for key, (rec, a) in members.items():
                if rec.m == 0:
                    continue
                M, f = (hot_G, 1.0) if key == self.hot else (rest, a)
                rows = rec.channel_rows()
                for c in range(3):
                    rw = rows[c] * rec.w[:, None]
                    B = rw.T @ rows[c][:, new]  # (n, len(new)): the new columns
                    M[c][:, new] += f * B
                    M[c][np.ix_(new, keep_new)] += f * B[keep_new].T
        self.rest, self.hot_G, self.members, self.cols = rest, hot_G, members, tuple(cols)
        self.stats["remaps"] += 1

    def update(self, wanted: dict, cols, remap) -> None:
        """Make the system ``sum a G`` over ``wanted = {key: (StrokeRows, a)}`` in columns ``cols``.
        ``remap(key, rec)`` returns ``rec``'s vertices and weights in the new columns (called for
        the current members when the columns change)."""
        cols = tuple(cols)
        before = (self.cols, {k: (id(r), a) for k, (r, a) in self.members.items()})
        try:
            self._update(wanted, cols, remap)
        except Cancelled:  # stopped in the middle of a sum: start again from nothing next time
            self.clear()
            raise
        if before != (self.cols, {k: (id(r), a) for k, (r, a) in self.members.items()}):
            self.version += 1

    def _update(self, wanted: dict, cols, remap) -> None:
        if cols != self.cols:
            if not self.members:
                self._require(len(cols))
                self.cols, self.rest = cols, np.zeros((3, len(cols), len(cols)))
                self.hot, self.hot_G = None, None
            else:
                self._remap(cols, remap)
        n = self.n
        # removed strokes
        gone = [k for k in self.members if k not in wanted]
        remaining = sum(r.m for k, (r, _) in self.members.items() if k in wanted)
        rebuild = False
        for key in gone:
            rec, a = self.members.pop(key)
            if key == self.hot:
                self.hot, self.hot_G = None, None
            elif rec.m > remaining:
                rebuild = True
            elif not rebuild:
                _add_rec(self.rest, rec, None, rec.w, -a)
                self.subtractions += 1
        new = []
        for key, (rec, a) in wanted.items():
            cur = self.members.get(key)
            if cur is None:
                new.append((rec, a))
                self.members[key] = (rec, a)
                continue
            orec, oa = cur
            if orec is rec and oa == a:
                continue
            self.members[key] = (rec, a)
            if rebuild:
                continue
            parts, n_changed = _diff_parts(orec, rec)
            if key == self.hot:
                if n_changed >= rec.m:
                    self.hot_G = gram(rec)
                else:
                    for r, sel, dw in parts:
                        _add_rec(self.hot_G, r, sel, dw, 1.0)
            elif oa == a:
                for r, sel, dw in parts:
                    _add_rec(self.rest, r, sel, dw, a)
                    self.subtractions += int(np.any(dw < 0))
            else:
                # the factor changed too: keep this stroke's matrix apart from now on
                if self.hot is not None:
                    hrec, ha = self.members[self.hot]
                    self.rest += ha * self.hot_G
                self._require(n, 1)
                G_old = gram(orec)
                self.rest -= oa * G_old
                self.subtractions += 1
                if n_changed >= rec.m:
                    G_old = gram(rec)
                else:
                    for r, sel, dw in parts:
                        _add_rec(G_old, r, sel, dw, 1.0)
                self.hot, self.hot_G = key, G_old
                self.stats["hot_switches"] += 1
        if rebuild or self.subtractions > MAX_SUBTRACTIONS:
            self._rebuild()
        elif new:
            self._add_batch(self.rest, new, 1.0)

    def matrix(self, scale: float) -> np.ndarray:
        """``scale x sum_s a_s G_s`` as a new symmetric ``(3, n_l, n_l)`` array."""
        self._require(self.n, 1 if self.hot is not None else 0)
        H = self.rest * scale
        if self.hot is not None:
            H += (scale * self.members[self.hot][1]) * self.hot_G
        for c in range(3):
            symmetrize(H[c])
        return H
