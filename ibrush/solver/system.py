"""The strokes' normal equations, assembled from rows and kept incrementally.

Per stroke and view the solver keeps a :class:`StrokeRows`: the stroke's vertices and brush
weights, its masked rows of ``T'`` per colour component ``(k, m, n_l)`` float64 (invisible lights
and unreachable vertices zeroed, see :func:`vertex_terms`), the colour factors ``(k, m, 3)``, and
the cheap sums ``m_c = sum_v w_v t_vc`` ``(3, n_l)`` and ``W`` (diffuse and specular)
``(n_l,)``. Never a per-stroke ``n_l x n_l`` matrix.

:class:`NormalSystem` holds *one* ``(3, n_l, n_l)`` system, ``sum_s a_s R_s^T diag(w_s) R_s`` per
RGB channel (``R_s`` the stroke's channel rows, ``a_s`` its factor: 1 for the paper's sums,
``1 / reach_w`` for per-stroke means), updated by differences:

* a new stroke adds its rank-``m`` update (strokes of a few vertices are batched in one product);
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

import numpy as np

from .. import budget

#: subtractions after which the system is rebuilt from the strokes' rows
MAX_SUBTRACTIONS = 100
#: strokes with fewer vertices are batched together for their rank-m update
SMALL_STROKE = 256
#: rows stacked per product when small strokes are batched
CHUNK_ROWS = 1024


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
                 reach) -> tuple:
    """Masked rows, weight rows and reachability for the vertices ``ids`` of one view.

    ``lobes``: ``[(centre (3,), bandwidth)]`` added after the ``n_base`` base lobes; ``base_S``,
    ``lobe_S``: the lobes' integrals ``int G``; ``reach (m,)`` bool. Returns ``(rows (3, m, n_l)
    float64 or None with one colour component, Wv = (diffuse, specular) weight rows ``(m, n_l)`` each, reach (m,), (crm (k, m, n_l), col
    (k, m, 3)))``: rows of light ``j`` with relative transfer ``r <= invisible`` (or of an
    unreachable vertex) are 0, ``crm`` the masked component rows (``rows = sum_k col_k crm_k``).
    """
    cr = view.component_rows(ids, lobes)  # (k, m, n_l)
    col = view.colors[:, ids, :]  # (k, m, 3)
    if cr.shape[0] == 1:  # one colour component: no channel rows needed (rows[c] = col_c crm)
        rows = None
        tsum = cr[0] * col[0].astype(np.float64).sum(1)[:, None]
    else:
        rows = channel_rows(col, cr)  # (3, m, n_l)
        tsum = rows.sum(0)  # (m, n_l)
    S = np.concatenate([base_S, lobe_S]) if len(lobe_S) else base_S
    per = tsum / S[None, :]
    mx = per[:, :n_base].max(1) if len(ids) else np.zeros(0)
    rel = np.clip(per / np.where(mx > 0, mx, 1.0)[:, None], 0.0, 1.0)
    vis = (rel > invisible) & reach[:, None]
    if rows is not None:
        rows *= vis[None]
    Wd = _power(rel, diffuse_exponent)
    Wd *= vis
    Ws = np.subtract(1.0, rel, out=rel)
    Ws *= vis
    return rows, (Wd, Ws), reach, (cr * vis[None], col)


class StrokeRows:
    """One stroke's data in one view (see the module docstring); immutable once built.

    ``ids (m,)``, ``w (m,)``, ``cols`` (column keys), ``crm (k, m, n_l)`` float64 masked component
    rows, ``col (k, m, 3)`` float32 colour factors, ``reach (m,)`` bool, ``msum (3, n_l)``,
    ``Wd, Ws (n_l,)``, ``sum_w``, ``reach_w`` (brush weight of the reachable vertices), ``n_reach``,
    ``eye`` (the camera position of its view, ``(3,)``); ``fresh``: the channel rows ``(3, m, n_l)``
    of a record just built, until the system has used them (then ``None``).
    """

    __slots__ = ("fresh", "eye", "ids", "w", "cols", "crm", "col", "reach", "msum", "Wd", "Ws", "sum_w", "reach_w", "n_reach")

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

    def radiance(self, X) -> np.ndarray:
        """The fitted model's radiance ``(m, 3)`` for coefficients ``X (3, n_l)``."""
        out = np.zeros((self.m, 3))
        for k in range(self.crm.shape[0]):
            out += self.col[k] * (self.crm[k] @ X.T)
        return out


def _msum(w, rows, crm, col) -> np.ndarray:
    """``m_c = sum_v w_v r_vc`` ``(3, n_l)`` from channel rows, or from the component rows when
    ``rows`` is None (one colour component)."""
    if rows is not None:
        return np.stack([w @ rows[c] for c in range(3)])
    return (w[:, None] * col[0].astype(np.float64)).T @ crm[0]


def build_rows(terms, ids, w, cols, eye=None) -> StrokeRows:
    """A :class:`StrokeRows` from :func:`vertex_terms` of all its vertices."""
    rows, Wv, reach, (crm, col) = terms
    r = StrokeRows()
    r.eye = eye
    r.fresh = rows
    r.ids, r.w, r.cols = np.asarray(ids, np.int64), np.asarray(w, np.float64), cols
    r.crm, r.col, r.reach = crm, col, reach
    r.msum = _msum(w, rows, crm, col) if len(ids) else np.zeros((3, len(cols)))
    r.Wd, r.Ws = w @ Wv[0], w @ Wv[1]
    r.sum_w = float(w.sum())
    r.reach_w = float(w[reach].sum())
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
    rows, Wv, reach_v, (crm_v, col_v) = terms_of(vids)
    r = StrokeRows()
    r.eye, r.fresh = old.eye, None
    r.ids, r.w, r.cols = ids, w, old.cols
    r.msum = old.msum + _msum(dws, rows, crm_v, col_v)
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
    r.reach_w = float(w[r.reach].sum())
    r.n_reach = int(r.reach.sum())
    return r, vids, dws


# --------------------------------------------------------------------------- Gram products
# The (n, n) float64 matrices of this module are kept *lower-valid* while they are accumulated: only
# their lower triangle (row >= column) is meaningful; :func:`symmetrize` copies it to the upper one.
_TRIU = {}


def symmetrize(M) -> np.ndarray:
    """Copy the lower triangle of a square ``M`` onto its upper triangle, in place (blockwise)."""
    n = M.shape[0]
    b = 256
    for i in range(0, n, b):
        for j in range(i + b, n, b):
            M[i:i + b, j:j + b] = M[j:j + b, i:i + b].T
        D = M[i:i + b, i:i + b]
        iu = _TRIU.get(D.shape[0])
        if iu is None:
            iu = _TRIU[D.shape[0]] = np.triu_indices(D.shape[0], 1)
        D[iu] = D.T[iu]
    return M


def syrk_lower(M, A, w, alpha: float = 1.0) -> None:
    """Lower triangle of ``M (n, n)`` (C-contiguous float64) ``+= alpha A^T diag(w) A`` for rows
    ``A (m, n)`` and weights ``w (m,)`` of either sign, in place (BLAS ``syrk`` on ``sqrt|w| A``,
    positive and negative weights apart; ``M.T`` is Fortran-ordered, its upper triangle is ``M``'s
    lower one)."""
    from scipy.linalg.blas import dsyrk

    for sign in (1.0, -1.0):
        sel = (w > 0) if sign > 0 else (w < 0)
        if not sel.any():
            continue
        B = (A if sel.all() else A[sel]) * np.sqrt(np.abs(w[sel]))[:, None]  # (m', n) C order
        with _threads(B.shape[0] * B.shape[1] ** 2):
            out = dsyrk(sign * alpha, B.T, beta=1.0, c=M.T, lower=0, overwrite_c=1)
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
    import contextlib

    if GRAM_THREADS is None or macs < GRAM_THREADS_FROM:
        return contextlib.nullcontext()
    from .nnls import blas_controller

    return blas_controller().limit(limits=GRAM_THREADS, user_api="blas")


def add_grams(H, rows, comp, w, alpha: float = 1.0) -> None:
    """``H[c] += alpha rows[c]^T diag(w) rows[c]`` (lower triangles) for the three channels
    (``rows (3, m, n)``, or ``None`` to compute them from ``comp = (crm (k, m, n), col (k, m, 3))``;
    ``w (m,)`` of either sign), only over the lights some of these rows see, and through the
    component rows when one colour component covers all rows with one colour or with grey colours
    (1 product instead of 3)."""
    if len(w) == 0:
        return
    crm, col = comp
    one = crm.shape[0] == 1 and bool(np.all(col == col[:, :1, :]))
    grey = crm.shape[0] == 1 and not one and bool(np.all(col == col[:, :, :1]))
    nz = np.flatnonzero(np.any(crm != 0, axis=(0, 1)))
    if len(nz) == 0:
        return
    n = H.shape[-1]
    full = len(nz) > 0.75 * n  # nearly all lights: dense products beat fancy-indexed updates
    pick = (lambda a: a) if full else (lambda a: a[:, nz])
    ix = None if full else np.ix_(nz, nz)
    if one or grey:
        G = np.zeros((n, n) if full else (len(nz), len(nz)))
        # one colour: the channels' matrices are multiples of one; grey: they are equal
        syrk_lower(G, pick(crm[0]), w * col[0, :, 0].astype(np.float64) ** 2 if grey else w)
        for c in range(3):
            f = alpha if grey else alpha * float(col[0, 0, c]) ** 2
            if full:
                _axpy(H[c], G, f)
            else:
                H[c][ix] += f * G
        return
    if rows is None:
        rows = channel_rows(col, crm)
    for c in range(3):
        if full:
            syrk_lower(H[c], rows[c], w, alpha)
        else:
            G = np.zeros((len(nz), len(nz)))
            syrk_lower(G, rows[c][:, nz], w, alpha)
            H[c][ix] += G


def _add_stacked(H, batch, sign, chunk: int = CHUNK_ROWS) -> None:
    """``H += sign sum a_s G_s`` for many small strokes, their rows stacked ``chunk`` at a time
    (one product per chunk; with one colour component and grey or one colour, one matrix for all
    three channels, added at the end)."""
    col_all = np.concatenate([r.col for r, _ in batch], 1)
    k = batch[0][0].crm.shape[0]
    one = k == 1 and bool(np.all(col_all == col_all[:, :1, :]))
    grey = k == 1 and not one and bool(np.all(col_all == col_all[:, :, :1]))
    n = H.shape[-1]
    G = np.zeros((n, n)) if (one or grey) else None
    i = 0
    while i < len(batch):
        j, m = i, 0
        while j < len(batch) and (m == 0 or m + batch[j][0].m <= chunk):
            m += batch[j][0].m
            j += 1
        part = batch[i:j]
        crm = np.concatenate([r.crm for r, _ in part], 1)
        col = np.concatenate([r.col for r, _ in part], 1)
        w = np.concatenate([a * r.w for r, a in part])
        if G is not None:
            syrk_lower(G, crm[0], w * col[0, :, 0].astype(np.float64) ** 2 if grey else w)
        else:
            rows = np.concatenate([r.fresh for r, _ in part], 1) if all(r.fresh is not None for r, _ in part) \
                else None
            add_grams(H, rows, (crm, col), w, sign)
        i = j
    if G is not None:
        for c in range(3):
            _axpy(H[c], G, sign if grey else sign * float(col_all[0, 0, c]) ** 2)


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
    crm, col = (rec.crm, rec.col) if sel is None else (rec.crm[:, sel], rec.col[:, sel])
    rows = rec.fresh if sel is None and rec.fresh is not None else None
    add_grams(H, rows, (crm, col), w, alpha)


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
        """``H += sign sum a_s G_s`` over ``batch = [(rec, a)]``: big strokes one by one (each over
        the lights it sees), small ones stacked into one product."""
        small = [(r, a) for r, a in batch if r.m < SMALL_STROKE]
        for r, a in batch:
            if r.m >= SMALL_STROKE:
                _add_rec(H, r, None, r.w, sign * a)
        if len(small) == 1:
            _add_rec(H, small[0][0], None, small[0][0].w, sign * small[0][1])
        elif small:
            _add_stacked(H, small, sign)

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
        self._update(wanted, cols, remap)
        for rec, _ in wanted.values():
            rec.fresh = None  # the system has used them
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
