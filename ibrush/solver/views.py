"""Rows of ``T'`` for the solver: per camera position, only for the vertices strokes cover.

A :class:`RowView` is what the solver knows of one camera position (a stroke's ``eye``): which
vertices face it and their colour factors for *every* vertex (cheap: one dot product and one
lookup per vertex), and the transfer samples and base-grid rows of ``T'`` only for the vertices
asked for (:meth:`RowView.ensure`), computed through
:meth:`ibrush.engine.transfer.TransferEngine.transfer_samples` with ``rows=``. Memory is
``painted vertices x (4 D + 8 n_l)`` bytes per colour component, never ``n_vertices x n_l``;
the full ``T'`` of a view is a display concern (:class:`DisplayViews`).

Shapes: ``k`` colour components (:attr:`ibrush.engine.transfer.TransferEngine.k`), ``D`` transfer
directions, ``nb`` base L-SRBFs; samples are float32 as the engine's, rows float64 (the product
``samples @ K`` is taken in float64, :func:`_product`), as :meth:`component_rows` returns them for
the solver's algebra.
"""
from __future__ import annotations

import time

import numpy as np

from ..core import budget
from ..core.cache import bounded_cache
from ..engine.transfer import ViewTransfer

#: added-lobe columns kept per view (least recently computed dropped)
MAX_LOBE_COLUMNS = 64


def eye_key(eye) -> bytes:
    """Cache key of a camera position ``(3,)`` (rounded to 1e-9 scene units)."""
    return np.round(np.asarray(eye, np.float64), 9).tobytes()


def by_eye(strokes) -> dict[bytes, list]:
    """``strokes`` grouped by camera position: ``{eye_key(stroke.eye): [strokes, in order]}`` (in the order
    each position is first met), so that work per view (rows of T', sharp-light radiance) is done once."""
    out: dict[bytes, list] = {}
    for s in strokes:
        out.setdefault(eye_key(s.eye), []).append(s)
    return out


def lobe_key(centre, bandwidth) -> bytes:
    """Cache key (and column key) of one L-SRBF: centre ``(3,)`` and bandwidth."""
    return np.round(np.append(np.asarray(centre, np.float64), float(bandwidth)), 12).tobytes()


class RowView:
    """``T'`` rows seen from one camera position ``eye`` (world ``(3,)``), computed on demand.

    Attributes (every vertex): ``front (n,) bool`` (the vertex faces ``eye``), ``colors (k, n, 3)``
    float32 (RGB factor of each colour component), ``tmax`` (an upper bound of any ``|T'|`` entry
    of the view times its colour factor: the scale of :meth:`ibrush.solver.paper.Solver` reachability test).
    Rows: ``ensure(ids)`` computes the samples ``(k, m, D)`` and base rows ``(k, m, nb)`` of the
    vertices not yet known; ``component_rows(ids, lobes)`` gathers them, with one extra column per
    added lobe (``samples @ kernel(lobe)``, computed once per lobe for the known rows).
    """

    def __init__(self, engine, eye, base_centres, base_bandwidths, tmax: float):
        t0 = time.perf_counter()
        self.engine = engine
        self.eye = np.asarray(eye, np.float64)
        self.front, self.colors = engine.front_and_colors(self.eye)
        self.K = engine.kernel(base_centres, base_bandwidths)  # (D, nb) float32
        self._K64 = self.K.astype(np.float64)  # the kernel of the float64 row products (_product)
        self.tmax = float(tmax)
        n = len(self.front)
        self._slot = np.full(n, -1, np.int64)  # vertex id -> row slot
        self._count = 0
        k, D, nb = engine.k, self.K.shape[0], self.K.shape[1]
        self._samples = np.zeros((k, 0, D), np.float32)
        self._base = np.zeros((k, 0, nb))  # float64 (see _product)
        self._bmax = np.zeros((k, 0))  # max_j |base row|, per slot (row_scale)
        self.extra: dict[bytes, np.ndarray] = {}  # lobe key -> (k, slots) float64
        self._lobes: dict[bytes, tuple] = {}
        self.seconds = time.perf_counter() - t0  # creation; row computation is in row_seconds
        self.row_seconds = 0.0

    @property
    def n_rows(self) -> int:
        """Vertices whose rows are known."""
        return self._count

    @property
    def nbytes(self) -> int:
        return int(self._samples.nbytes + self._base.nbytes + self._bmax.nbytes
                   + sum(c.nbytes for c in self.extra.values())
                   + self._slot.nbytes + self.colors.nbytes + self.front.nbytes)

    def _grow(self, extra_rows: int) -> None:
        need = self._count + extra_rows
        cap = self._samples.shape[1]
        if need <= cap:
            return
        cap = max(need, 2 * cap, 64)
        k, D, nb = self._samples.shape[0], self._samples.shape[2], self._base.shape[2]
        budget.require(k * cap * (4 * D + 8 * (nb + 1 + len(self.extra))),
                       "the solver's rows of T' for the painted vertices", held=self.nbytes)
        s = np.zeros((k, cap, D), np.float32)
        b = np.zeros((k, cap, nb))
        bm = np.zeros((k, cap))
        s[:, :self._count] = self._samples[:, :self._count]
        b[:, :self._count] = self._base[:, :self._count]
        bm[:, :self._count] = self._bmax[:, :self._count]
        self._samples, self._base, self._bmax = s, b, bm
        for key, col in self.extra.items():
            c = np.zeros((k, cap))
            c[:, :self._count] = col[:, :self._count]
            self.extra[key] = c

    def ensure(self, ids) -> None:
        """Compute the rows of the vertices ``ids`` that are not known yet (one engine call)."""
        ids = np.asarray(ids, np.int64)
        if len(ids) == 0:
            return
        new = ids[self._slot[ids] < 0]
        if len(new) == 0:
            return
        # in order of first appearance: a stroke's rows then sit in consecutive slots, in its own
        # order, and component_rows reads them as one slice (a row does not depend on its slot)
        missing = new[np.sort(np.unique(new, return_index=True)[1])]
        t0 = time.perf_counter()
        self._grow(len(missing))
        samples, _, front = self.engine.transfer_samples(self.eye, rows=missing)
        slots = np.arange(self._count, self._count + len(missing))
        fs = slots[front]
        self._samples[:, fs] = samples
        for k in range(samples.shape[0]):
            rows = _product(samples[k], self._K64)
            self._base[k, fs] = rows
            self._bmax[k, fs] = np.abs(rows).max(1)
        for key, col in self.extra.items():
            col[:, fs] = _product(samples, self._kvec(key))
        self._slot[missing] = slots
        self._count += len(missing)
        self.row_seconds += time.perf_counter() - t0

    def _kvec(self, key) -> np.ndarray:
        centre, bw = self._lobes[key]
        return self.engine.kernel(np.asarray(centre, np.float64)[None], np.array([float(bw)]))[:, 0]

    def slots(self, ids) -> np.ndarray:
        """Row slots of ``ids`` (computing missing rows first)."""
        ids = np.asarray(ids, np.int64)
        self.ensure(ids)
        return self._slot[ids]

    def column(self, centre, bw) -> np.ndarray:
        """The added lobe's column ``(k, slots)`` float64 for the known rows (by slot)."""
        key = lobe_key(centre, bw)
        if key not in self.extra:
            self._lobes[key] = (np.asarray(centre, np.float64).copy(), float(bw))
            kvec = self._kvec(key)
            if len(self.extra) >= MAX_LOBE_COLUMNS:
                old = next(iter(self.extra))
                self.extra.pop(old)
                self._lobes.pop(old, None)
            cap = self._samples.shape[1]
            col = np.zeros((self._samples.shape[0], cap))
            col[:, :self._count] = _product(self._samples[:, :self._count], kvec)
            self.extra[key] = col
        return self.extra[key]

    def component_rows(self, ids, lobes) -> np.ndarray:
        """``(k, len(ids), nb + len(lobes))`` float64 rows of each colour component; ``lobes`` is a
        list of ``(centre (3,), bandwidth)`` added after the base grid."""
        sl = self.slots(ids)
        m = len(sl)
        # consecutive slots (a stroke painted at once): one slice instead of a gather
        pick = slice(int(sl[0]), int(sl[0]) + m) if m and sl[-1] - sl[0] == m - 1 and bool(np.all(np.diff(sl) == 1)) \
            else sl
        nb = self._base.shape[2]
        out = np.empty((self._base.shape[0], m, nb + len(lobes)))
        out[:, :, :nb] = self._base[:, pick]
        for j, (centre, bw) in enumerate(lobes):
            out[:, :, nb + j] = self.column(centre, bw)[:, pick]
        return out

    def sample_rows(self, ids) -> np.ndarray:
        """Transfer samples ``(k, len(ids), D)`` float32 of the vertices (0 for back-facing ones)."""
        return self._samples[:, self.slots(ids)]

    def row_scale(self, ids) -> np.ndarray:
        """An upper bound ``(len(ids),)`` of each vertex's largest ``|T'|`` entry on the base grid
        times its colour factor (0 exactly for back-facing and fully occluded vertices)."""
        sl = self.slots(ids)
        cabs = np.abs(self.colors[:, ids, :]).max(2)  # (k, m)
        out = np.zeros(len(sl))
        if len(sl):
            for k in range(self._base.shape[0]):
                out += self._bmax[k, sl] * cabs[k]
        return out


#: rows converted to float64 per product of :func:`_product` (bounds its temporaries)
PRODUCT_ROWS = 2048


def _product(A, B) -> np.ndarray:
    """``A @ B`` in float64 for float32 samples ``A (..., m, D)`` and a float32 kernel ``B (D, c)``
    or ``(D,)``, :data:`PRODUCT_ROWS` rows at a time.

    Why float64: a vertex's row is computed with whichever other vertices are new in the same
    call (the solver's incremental path: a few at a time, as they are painted; a fresh solve: all
    at once), and BLAS rounds a row differently depending on the product it sits in -- its size,
    the row's position in the kernel's register blocking (OpenBLAS's Haswell/Zen ``sgemm``: blocks
    of 12 rows, a tail block rounds otherwise), matrix-vector vs matrix-matrix paths. In float32
    that is up to a few ulps (5e-7 relative, measured), which the NNLS amplifies by the passive
    block's condition number (1e4-1e5) into 1e-4 relative differences between an incremental and
    a fresh solve (issue 23: red on an AMD EPYC). Each product ``float32 x float32`` is exact in
    float64 and the sum's rounding differs only at 1e-16 relative, so the solve's result does not
    depend (to ~1e-12) on the order in which vertices were first painted, on any processor or
    thread count."""
    A = np.asarray(A)
    B64 = np.asarray(B, np.float64)
    m = A.shape[-2]
    vec = B64.ndim == 1
    out = np.empty(A.shape[:-1] + (() if vec else (B64.shape[1],)))
    for i in range(0, m, PRODUCT_ROWS):
        e = min(m, i + PRODUCT_ROWS)
        np.matmul(A[..., i:e, :].astype(np.float64), B64, out=out[..., i:e] if vec else out[..., i:e, :])
    return out


def transfer_bound(engine, K) -> float:
    """An upper bound of ``sum_k max_j |T'_k[v, j]| |colour_k|`` over every vertex ``v`` of any
    view for the kernel ``K (D, nb)``: ``max_v sum_d weights[v, d] x max |K| x max_parts sum_k
    max |table_k| max |colour_k|`` (the scale against which a row counts as zero)."""
    wsum = float(engine.weights.sum(1).max()) if engine.weights.size else 0.0
    tab = 0.0
    for tabs, cols in engine.components_per_part:
        tab = max(tab, float(sum(np.abs(t).max() * np.abs(c).max() for t, c in zip(tabs, cols))))
    return wsum * float(np.abs(K).max()) * tab


class ViewCache:
    """Least-recently-used :class:`RowView` per camera position (``max_views`` kept, on the one cache
    mechanism, :func:`ibrush.core.cache.bounded_cache`)."""

    def __init__(self, engine, base_centres, base_bandwidths, max_views: int = 4):
        self.engine = engine
        self.base_centres = base_centres
        self.base_bandwidths = base_bandwidths
        self.max_views = int(max_views)
        self._dropped: list = []
        self.views = bounded_cache(self.max_views, on_evict=lambda key, view: self._dropped.append(key))
        self._tmax = None

    def __len__(self) -> int:
        return len(self.views)

    def __contains__(self, key) -> bool:
        return key in self.views

    def get(self, eye) -> tuple[RowView, list]:
        """The view of ``eye`` (created if new) and the keys of views dropped to make room."""
        eye = np.asarray(eye, np.float64)
        key = eye_key(eye)
        self._dropped = dropped = []
        v = self.views.get(key)  # a hit becomes the most recently used
        if v is None:
            if self._tmax is None:
                self._tmax = transfer_bound(self.engine, self.engine.kernel(self.base_centres, self.base_bandwidths))
            v = RowView(self.engine, eye, self.base_centres, self.base_bandwidths, self._tmax)
            self.views[key] = v
        return v, dropped


class DisplayViews:
    """Full ``T'`` of the current view for display (every vertex, buried vertices filled), built
    through :meth:`ibrush.engine.transfer.TransferEngine.display_transfer`: the transfer samples of the
    last ``max_eyes`` camera positions are kept, the base grid's columns per basis and each added
    lobe's column, so a moved specular lobe costs one column and a rotated lighting one product."""

    def __init__(self, engine, max_eyes: int = 2, max_transfers: int = 2):
        self.engine = engine
        self.max_eyes = int(max_eyes)
        self.max_transfers = int(max_transfers)
        self._eyes: dict[bytes, dict] = {}
        self._vts: dict[tuple, object] = {}

    def clear(self) -> None:
        self._eyes.clear()
        self._vts.clear()

    def _eye(self, eye) -> dict:
        key = eye_key(eye)
        e = self._eyes.pop(key, None)
        if e is None:
            while len(self._eyes) >= self.max_eyes:
                self._eyes.pop(next(iter(self._eyes)))
            eng = self.engine
            n, D = eng.scene.n_vertices, len(eng.dirs)
            budget.require(4 * eng.k * n * D, "the display's transfer samples of a view")
            t0 = time.perf_counter()
            samples, colors, front = eng.transfer_samples(eye)
            e = {"samples": samples, "colors": colors, "front": front, "blocks": {}, "seconds": time.perf_counter() - t0}
        self._eyes[key] = e
        return e

    def _block(self, e, centres, bandwidths) -> list:
        key = (np.asarray(centres).tobytes(), np.asarray(bandwidths).tobytes())
        blocks = e["blocks"]
        if key not in blocks:
            if len(blocks) > MAX_LOBE_COLUMNS:
                blocks.pop(next(iter(blocks)))
            K = self.engine.kernel(centres, bandwidths)
            # on the caller's BLAS threads (the app runs on one): a second BLAS thread for these
            # products made the view change slower on the 2-core machine, not faster (Solver.radiance
            # from a new camera on the 32k scan at load ~1: 134-179 ms against 130-137 ms on one)
            blocks[key] = self.engine.display_columns(e["samples"], e["front"], K)
        return blocks[key]

    def transfer(self, eye, lighting, n_base: int):
        """A :class:`~ibrush.engine.transfer.ViewTransfer` for ``lighting``'s lobes from ``eye``: the
        first ``n_base`` lobes (``1 <= n_base <= lighting.n``) as one block, each further lobe as its own
        column."""
        eye = np.asarray(eye, np.float64)
        key = (eye_key(eye), lighting.centres.tobytes(), lighting.bandwidths.tobytes())
        if key in self._vts:
            self._vts[key] = self._vts.pop(key)
            return self._vts[key]
        eng = self.engine
        n = eng.scene.n_vertices
        nb = int(n_base)
        budget.require(2 * 4 * eng.k * n * lighting.n, "the display's T' of a view")
        t0 = time.perf_counter()
        fresh = eye_key(eye) not in self._eyes
        e = self._eye(eye)
        if fresh or nb == lighting.n:  # a new camera position: the whole basis in one product
            comps = list(self._block(e, lighting.centres, lighting.bandwidths))
        else:  # the same camera, another basis: the base block and one column per added lobe, kept
            parts = [self._block(e, lighting.centres[:nb], lighting.bandwidths[:nb])]
            for j in range(nb, lighting.n):
                parts.append(self._block(e, lighting.centres[j:j + 1], lighting.bandwidths[j:j + 1]))
            comps = [np.concatenate([b[k] for b in parts], 1) for k in range(eng.k)]
        vt = ViewTransfer(comps, e["colors"], e["front"], eye, e["seconds"] + time.perf_counter() - t0)
        while len(self._vts) >= self.max_transfers:
            self._vts.pop(next(iter(self._vts)))
        self._vts[key] = vt
        return vt
