"""Per-view light transfer: ``T`` on the T-SRBFs, ``A``, and ``T' = T A`` (paper §4.1).

For a vertex ``x`` seen from ``w_o``, the transfer function (paper eq. 3) is
``T_x(w_i) = R(x, w_i, w_o) V(x, w_i) max(0, w_i . n)``, sampled here on the ``6 r^2``
directions of a cube map at the *transfer resolution* ``r`` (default 8, i.e. 384 directions),
with fractional visibility averaged from the 6 x 32 x 32 visibility bits (a box filter, the
paper's 128 -> 32 downsampling carried one level further) and exact texel solid angles.

Projection onto the ``n_t`` T-SRBFs (``b_i = int T_x G_i dw`` by that quadrature):

* ``"independent"`` (the paper's fast estimate): each coefficient on its own,
  ``t_i = b_i / sum_k A_TT[i, k]`` -- the normalisation that reproduces a constant exactly;
* ``"least_squares"`` (default): ``t = A_TT^+ b``, the L2-orthogonal projection onto the
  span of the T-SRBFs (``A_TT`` = their Gram matrix, pseudo-inverse with ``rcond`` 1e-9).

* ``"direct"``: no T-SRBFs at all, ``T'_xj = sum_d T_x(d) G_Lj(d) dOmega_d`` by the same
  quadrature (exact up to the quadrature; offered because narrow L-SRBFs, e.g. from specular
  strokes, are narrower than the T-SRBFs and lose energy in either projection).

Then ``T'_x = t_x^T A`` with ``A[i, j] = int G_Ti G_Lj dw`` (closed form, :mod:`ibrush.lighting.srbf`).
All three steps are linear, so ``T' = T_samples @ K`` with ``K = G_T(dirs) P A`` of shape
``(D, n_l)``; :meth:`TransferEngine.view` uses that folded kernel, and
:meth:`TransferEngine.transfer_coefficients` returns ``T`` itself (tests check both agree).

Colour: each material's RGB BRDF table is split into ``k <= 3`` scalar tables times RGB
colours (:meth:`ibrush.materials.brdftable.BRDFTable.color_components`); ``T'`` is kept per component,
``I_c = sum_k colour[k, c] T'_k L_c``. Lambertian parts are view independent and computed once.

Shapes: ``T'`` components are ``(n_vertices, n_l)`` float32 (rows of back-facing vertices are 0),
radiance ``(n_vertices, 3)`` float32 linear RGB toward the camera.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..core.backend import drjit, mitsuba
from ..core.cache import bounded_cache, memoize
from ..core.store import cached_arrays, content_key
from ..geometry import sphere
from ..lighting import srbf
from ..materials.brdftable import BRDFTable, half_diff_from_local, table_coords_dr
from ..materials.bsdf import tabulate
from .visibility import Visibility, compute_visibility

PROJECTIONS = ("least_squares", "independent", "direct")
#: bytes of folded kernels ``K`` an engine keeps (least recently used dropped first): a 642-lobe basis
#: is 1 MB at the default 384 transfer directions, a single added lobe 1.5 KB
KERNEL_CACHE_BYTES = 64 << 20


def t_srbf_basis(count: int = 642):
    """T-SRBF centres ``(count, 3)`` and bandwidth: variance pi/40 at 642 (paper), scaled by
    642 / count for other counts (so 162 are wider and 2562 narrower)."""
    c = sphere.icosphere_directions(count)
    lam = srbf.bandwidth_from_variance(srbf.T_SRBF_VARIANCE * 642.0 / count)
    return c, lam


@memoize(6)
def projection_matrix(t_count: int, projection: str) -> np.ndarray:
    """The T-SRBF projection ``P`` ``(n_t, n_t)`` float64, read-only: ``pinv(A_TT)`` for
    ``least_squares``, ``diag(1 / rowsum A_TT)`` otherwise. Depends only on the T-SRBF basis, so it is
    computed once per machine (the entry ``projection/<key>.npz`` of :func:`ibrush.core.store.derived_store`,
    keyed by the basis' centres and bandwidth) and kept per process: the 642 x 642 pseudo-inverse is the
    slowest step of an engine set-up on a small mesh (0.2 s quiet, seconds when the cores are busy)."""
    c, lam = t_srbf_basis(t_count)

    def make():
        A_TT = srbf.product_integral(c, lam, c, lam)
        if projection in ("independent", "direct"):
            return {"P": np.diag(1.0 / A_TT.sum(1))}
        return {"P": np.linalg.pinv(A_TT, rcond=1e-9, hermitian=True)}

    kind = "least_squares" if projection == "least_squares" else "independent"
    key = content_key({"t-srbf projection": kind, "rcond": 1e-9, "bandwidth": float(lam)}, np.asarray(c, np.float64))
    P = cached_arrays("projection", key, make)[0]["P"]
    P.setflags(write=False)
    return P


#: the version of a transfer-weights entry in the content store (part of its key)
WEIGHTS_FORMAT = 1


def transfer_weights(visibility: Visibility, normals, r: int) -> np.ndarray:
    """The engine's visibility weights ``V_frac * max(0, n . d) * dOmega`` on the ``6 r^2`` transfer directions,
    ``(n_vertices, 6 r^2)`` float32 (``V_frac``: :meth:`Visibility.fractions`).

    For a full visibility read from the content store the weights are kept there too (``transfer-weights/<key>``,
    keyed by the visibility's key, which hashes the mesh, its normals and the cast's settings, and ``r``): a warm
    start reads them (about 0.15 s for the 32k scan's 49 MB, verified) instead of filtering the bits again
    (0.5-0.7 s; issue 26). Any other visibility (a fresh cast, a coarse one) computes them."""
    def make():
        frac = visibility.fractions(r)
        dirs, solid_angles = sphere.cubemap_directions(r)
        cos = np.maximum(np.asarray(normals).astype(np.float32) @ dirs.T.astype(np.float32), 0.0)
        return {"weights": frac * cos * solid_angles.astype(np.float32)[None, :]}

    if not (visibility.from_cache and visibility.factor == 1):
        return make()["weights"]
    key = content_key({"transfer-weights": WEIGHTS_FORMAT, "visibility": visibility.key, "transfer_resolution": int(r)})
    arrays, _, _ = cached_arrays("transfer-weights", key, make)
    return arrays["weights"]


@dataclass
class ViewTransfer:
    """T' of one view: ``components[k]`` is ``(n_vertices, n_l)`` float32, ``colors[k]`` its
    RGB factor ``(3,)`` per vertex part: ``colors`` is ``(k, n_vertices, 3)`` float32."""

    components: list
    colors: np.ndarray
    front: np.ndarray  # (n_vertices,) bool: vertex faces the camera
    eye: np.ndarray
    seconds: float = 0.0
    lighting_key: tuple = ()
    _compact: tuple | None = field(default=None, repr=False)

    def radiance(self, coeffs) -> np.ndarray:
        """Vertex radiance ``I = T' L``, ``(n_vertices, 3)`` float32 for ``coeffs (n_l, 3)``.

        This is the lighting-change step. It reads only the rows of front-facing vertices, kept
        (on first use) as contiguous ``(n_l, n_front)`` float32 copies so that the product is a
        streaming read of T' (``L^T @ T'^T``).
        """
        if self._compact is None:
            idx = np.nonzero(self.front)[0]
            self._compact = (idx, [np.ascontiguousarray(c[idx].T) for c in self.components],
                             [np.ascontiguousarray(col[idx]) for col in self.colors])
        idx, comps, cols = self._compact
        Lt = np.ascontiguousarray(np.asarray(coeffs, np.float32).T)
        acc = None
        for comp, col in zip(comps, cols):
            term = (Lt @ comp).T * col
            acc = term if acc is None else acc + term
        out = np.zeros((self.components[0].shape[0], 3), np.float32)
        out[idx] = acc
        return out

    @property
    def bytes_per_lighting_change(self) -> int:
        """Bytes of T' that :meth:`radiance` reads (the streaming-bandwidth numerator)."""
        return int(self.front.sum()) * self.components[0].shape[1] * 4 * len(self.components)

    def rows(self, vertex_ids, channel: int) -> np.ndarray:
        """Rows of T' for the given vertices and RGB channel: ``(len(ids), n_l)`` float64."""
        ids = np.asarray(vertex_ids)
        out = np.zeros((len(ids), self.components[0].shape[1]))
        for comp, col in zip(self.components, self.colors):
            out += col[ids, channel][:, None] * comp[ids].astype(np.float64)
        return out


@dataclass
class TransferEngine:
    """Everything per mesh that the per-view step needs (see module docstring)."""

    scene: object
    visibility: Visibility | None = None
    t_count: int = 642
    transfer_resolution: int = 8
    projection: str = "least_squares"
    precompute_seconds: float = 0.0
    use_jit: bool = True
    #: give buried vertices (no transfer direction reaches them) the mean T' of their nearest
    #: unburied mesh neighbours in :meth:`view` (see :func:`buried_fill_operator`)
    fill_buried: bool = True
    #: the engine is shared by every session on a mesh (web tabs solve in parallel threads): its caches are
    #: locked (:func:`ibrush.core.cache.bounded_cache`): folded kernels per lighting basis, Dr.Jit lookups per part
    _kernels: object = field(init=False, repr=False,
                             default_factory=lambda: bounded_cache(KERNEL_CACHE_BYTES, getsizeof=lambda K: K.nbytes))
    _lookups: object = field(init=False, repr=False, default=None)

    def __post_init__(self):
        if self.projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}, got {self.projection!r}")
        t0 = time.perf_counter()
        if self.visibility is None:
            res = int(self.scene.settings.get("visibility_resolution", 32))
            self.visibility = compute_visibility(self.scene, res)
        r = self.transfer_resolution
        self.dirs, self.solid_angles = sphere.cubemap_directions(r)
        #: V_frac * max(0, n.d) * dOmega, (n_vertices, D) float32
        self.weights = transfer_weights(self.visibility, self.scene.normals, r)
        #: (n_vertices,) bool: no light reaches the vertex from any transfer direction
        self.buried = ~(self.weights > 0).any(axis=1)
        self._fill = buried_fill_operator(self.scene.faces, self.buried) if self.buried.any() else None
        self.t_centres, self.t_bandwidth = t_srbf_basis(self.t_count)
        self.G_T = srbf.evaluate(self.dirs, self.t_centres, self.t_bandwidth)  # (D, n_t)
        self.P = projection_matrix(self.t_count, self.projection)
        self.tables = [tabulate(p.bsdf) for p in self.scene.parts]
        self.components_per_part = [t.color_components() for t in self.tables]
        self.k = max(len(c[1]) for c in self.components_per_part)
        self._lookups = bounded_cache(len(self.tables))
        self.precompute_seconds = time.perf_counter() - t0 + self.visibility.seconds

    # ------------------------------------------------------------------ kernels
    def A(self, centres, bandwidths) -> np.ndarray:
        """Product-integral matrix ``(n_t, n_l)`` between the T-SRBFs and the given L-SRBFs."""
        return srbf.product_integral(self.t_centres, self.t_bandwidth, centres, bandwidths)

    def kernel(self, centres, bandwidths) -> np.ndarray:
        """Folded ``K = G_T P A``, ``(D, n_l)`` float32, cached per lighting basis (the least recently
        used dropped first, :data:`KERNEL_CACHE_BYTES` in all; callers share it: do not write to it)."""
        centres, bandwidths = np.asarray(centres), np.asarray(bandwidths)

        def fold():
            if self.projection == "direct":
                K = srbf.evaluate(self.dirs, centres, bandwidths)
            else:
                K = self.G_T @ (self.P @ self.A(centres, bandwidths))
            return K.astype(np.float32)

        return self._kernels.get_or_make((centres.tobytes(), bandwidths.tobytes()), fold)

    # ------------------------------------------------------------------ samples
    def transfer_samples(self, eye, rows=None):
        """``T_x(w_i) dOmega`` on the transfer directions for each colour component.

        Returns ``(samples (k, n_front, D) float32, colors (k, len(rows), 3), front (len(rows),) bool)``:
        samples only for the rows that face the camera (``n . w_o > 0``), in row order.
        """
        sc = self.scene
        rows = np.arange(sc.n_vertices) if rows is None else np.asarray(rows)
        N = sc.normals[rows].astype(np.float64)
        wo, front = self._facing(eye, rows)
        colors = self.colors_of(rows)
        k = self.k
        fidx = np.nonzero(front)[0]
        out = np.empty((k, len(fidx), len(self.dirs)), np.float32)
        parts = sc.vertex_part[rows]
        fparts = parts[fidx]
        for pi, (table, (tabs, cols)) in enumerate(zip(self.tables, self.components_per_part)):
            sel = np.nonzero(fparts == pi)[0]  # positions in the front list
            if len(sel) == 0:
                continue
            out[len(tabs):, sel] = 0.0
            vid = rows[fidx[sel]]
            if table.lambertian:
                out[0, sel] = self.weights[vid] * tabs[0].flat[0]
                continue
            if self.use_jit:
                lookup = self._lookups.get_or_make(pi, lambda: self._jit_lookup(tabs, table))
                for s in range(0, len(sel), 16384):
                    ss = sel[s:s + 16384]
                    vals = lookup(vid[s:s + 16384], N[fidx[ss]], wo[fidx[ss]], self.dirs, as_list=True)
                    contiguous = len(ss) == 0 or ss[-1] - ss[0] == len(ss) - 1
                    for c, v in enumerate(vals):  # one copy out of Dr.Jit's memory per component
                        if contiguous:
                            out[c, ss[0]:ss[0] + len(ss)] = v
                        else:
                            out[c, ss] = v
                continue
            for s in range(0, len(sel), 2048):
                ss = sel[s:s + 2048]
                vals = brdf_components(tabs, table, N[fidx[ss]], wo[fidx[ss]], self.dirs)  # (k_p, m, D)
                out[: len(tabs), ss] = vals * self.weights[vid[s:s + 2048]][None]
        return out, colors, front

    def _jit_lookup(self, tabs, table) -> "_JitLookup":
        lookup = _JitLookup(tabs, table.cell_centred)
        lookup.set_weights(self.weights)
        return lookup

    def _facing(self, eye, rows):
        P = self.scene.vertices[rows].astype(np.float64)
        N = self.scene.normals[rows].astype(np.float64)
        wo = np.asarray(eye, float)[None, :] - P
        wo /= np.linalg.norm(wo, axis=1, keepdims=True)
        return wo, np.einsum("ij,ij->i", wo, N) > 1e-6

    def colors_of(self, rows=None) -> np.ndarray:
        """RGB factor of each colour component per vertex: ``(k, len(rows), 3)`` float32 (rows of
        the parts with fewer than ``k`` components are 0 in the extra components)."""
        sc = self.scene
        rows = np.arange(sc.n_vertices) if rows is None else np.asarray(rows)
        colors = np.zeros((self.k, len(rows), 3), np.float32)
        parts = sc.vertex_part[rows]
        for pi, (_, cols) in enumerate(self.components_per_part):
            colors[: len(cols), parts == pi] = cols.astype(np.float32)[:, None, :]
        return colors

    def front_and_colors(self, eye, rows=None) -> tuple[np.ndarray, np.ndarray]:
        """``(front (len(rows),) bool, colors (k, len(rows), 3) float32)`` as :meth:`transfer_samples`
        returns them, without computing any sample (cheap: one dot product per vertex)."""
        rows = np.arange(self.scene.n_vertices) if rows is None else np.asarray(rows)
        return self._facing(eye, rows)[1], self.colors_of(rows)

    def transfer_coefficients(self, eye, rows=None) -> np.ndarray:
        """``T`` on the T-SRBFs: ``(k, len(rows), n_t)`` float64 (paper eq. 4 coefficients)."""
        samples, _, front = self.transfer_samples(eye, rows)
        out = np.zeros((self.k, len(front), self.t_count))
        out[:, front] = (samples.astype(np.float64) @ self.G_T) @ self.P.T
        return out

    def view(self, eye, centres, bandwidths) -> ViewTransfer:
        """``T'`` for every vertex seen from ``eye`` (world position, ``(3,)``): the display
        transfer (:meth:`display_transfer`)."""
        return self.display_transfer(eye, centres, bandwidths)

    def display_transfer(self, eye, centres, bandwidths, samples=None) -> ViewTransfer:
        """``T'`` of every vertex from ``eye`` for display: :meth:`display_columns` of the
        transfer samples for the kernel of ``centres (n_l, 3)``, ``bandwidths (n_l,)``.
        ``samples``: the ``(samples, colors, front)`` of :meth:`transfer_samples` for this
        ``eye`` when the caller already has them (they are not recomputed)."""
        t0 = time.perf_counter()
        K = self.kernel(centres, bandwidths)
        samples, colors, front = self.transfer_samples(eye) if samples is None else samples
        comps = self.display_columns(samples, front, K)
        return ViewTransfer(comps, colors, front, np.asarray(eye, float), time.perf_counter() - t0)

    def display_columns(self, samples, front, K) -> list:
        """Columns of the display ``T'`` for a kernel ``K (D, c)``: for each colour component an
        ``(n_vertices, c)`` float32 array, ``samples[k] @ K`` on the front-facing rows, 0 on the
        others, and -- with :attr:`fill_buried` -- the buried vertices filled with the mean of
        their nearest unburied neighbours (:func:`buried_fill_operator`). ``samples`` and
        ``front`` as :meth:`transfer_samples` returns them for every vertex. The fill is linear
        and column by column, so columns computed separately concatenate to the same ``T'``."""
        comps = []
        for k in range(self.k):
            c = np.zeros((len(front), K.shape[1]), np.float32)
            c[front] = samples[k] @ K
            if self.fill_buried and self._fill is not None and len(self._fill[0]):
                c[self._fill[0]] = self._fill[1] @ c  # the operator reads unburied rows only
            comps.append(c)
        return comps


def buried_fill_operator(faces, buried, max_rings: int = 64):
    """``(rows, F)``: buried vertices that can be filled and the sparse ``(len(rows), n)`` float32
    operator giving each the mean of its nearest unburied mesh neighbours (ring by ring: first
    the buried vertices next to unburied ones, then their buried neighbours, and so on).

    A *buried* vertex receives no light from any direction -- it lies inside another part, as
    where overlapping closed parts meet (the statue's feet in the robe, the robe in the pedestal,
    the plane under the pedestal). It is never seen, but its zero radiance would be interpolated
    over the visible parts of its triangles as dark smudges along every contact line; filling it
    from its neighbours removes them (the Mitsuba comparison in ``docs/accuracy.md``). ``F`` has
    non-zeros only in unburied columns. Buried vertices with no unburied vertex in their
    connected component are left out.
    """
    import scipy.sparse as sp

    F = np.asarray(faces, np.int64)
    buried = np.asarray(buried, bool)
    n = len(buried)
    i = np.concatenate([F[:, 0], F[:, 1], F[:, 2], F[:, 1], F[:, 2], F[:, 0]])
    j = np.concatenate([F[:, 1], F[:, 2], F[:, 0], F[:, 0], F[:, 1], F[:, 2]])
    adj = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    adj.data[:] = 1.0
    known = ~buried
    M = sp.diags(known.astype(np.float64)).tocsr()  # row v: v's value as a mix of unburied vertices
    for _ in range(max_rings):
        cnt = adj @ known.astype(np.float64)
        new = np.nonzero(~known & (cnt > 0))[0]
        if len(new) == 0:
            break
        step = sp.diags(1.0 / cnt[new]) @ adj[new].multiply(known[None, :].astype(np.float64)).tocsr()
        put = sp.csr_matrix((np.ones(len(new)), (new, np.arange(len(new)))), shape=(n, len(new)))
        M = (M + put @ (step @ M)).tocsr()
        known[new] = True
    rows = np.nonzero(buried & known)[0]
    return rows, M[rows].astype(np.float32).tocsr()


def brdf_components(tabs, table, normals, wo, dirs) -> np.ndarray:
    """Scalar BRDF component tables looked up for ``m`` vertices x ``D`` light directions.

    ``normals, wo``: ``(m, 3)`` world; ``dirs``: ``(D, 3)`` world. Returns ``(k, m, D)`` float32,
    cosine excluded, 0 where the light is below the horizon.
    """
    s, t = sphere.tangent_frame(normals)
    frame = np.stack([s, t, normals], 1).astype(np.float32)  # (m, 3, 3) rows = local axes
    wi_l = frame @ dirs.T.astype(np.float32)  # (m, 3, D): light direction in local frame
    wo_l = np.einsum("mij,mj->mi", frame, wo.astype(np.float32))  # (m, 3)
    wi = np.moveaxis(wi_l, 1, 2)  # (m, D, 3)
    wov = np.broadcast_to(wo_l[:, None, :], wi.shape)

    th, td, pd = half_diff_from_local(wi, wov)
    below = wi[..., 2] <= 0
    stacked = BRDFTable(np.ascontiguousarray(np.moveaxis(tabs, 0, -1)), table.cell_centred)
    v = stacked.lookup(th, td, pd)  # (m, D, k)
    v[below] = 0
    return np.moveaxis(v, -1, 0)


class _JitLookup:
    """Dr.Jit (LLVM) version of :func:`brdf_components` times the visibility weights, fused in
    one kernel: Rusinkiewicz coordinates, trilinear ``Texture3f`` lookup of the ``k`` component
    tables, horizon mask. No Mitsuba BSDF is called; the tables are ibrush's own."""

    def __init__(self, tabs, cell_centred: bool):
        self.mi, self.dr = mitsuba(), drjit()
        mi, dr = self.mi, self.dr
        data = np.ascontiguousarray(np.moveaxis(np.asarray(tabs, np.float32), 0, -1))  # (nh, nd, np, k)
        self.k = data.shape[-1]  # the texture holds exactly k channels (no padding: each is 8 gathers)
        self.shape = data.shape[:3]
        self.cell_centred = cell_centred
        self.tex = mi.Texture3f(mi.TensorXf(data), filter_mode=dr.FilterMode.Linear,
                                wrap_mode=dr.WrapMode.Clamp, use_accel=False)

    def set_weights(self, weights) -> None:
        """Keep the ``(n_vertices, D)`` visibility weights on the Dr.Jit side (once per mesh)."""
        self.D = weights.shape[1]
        self.Wt = self.mi.Float(np.ascontiguousarray(weights, np.float32).ravel())

    def __call__(self, rows, normals, wo, dirs, as_list: bool = False):
        """``(k, m, D)`` float32 component values times the weights (``as_list``: k arrays
        ``(m, D)`` that may be views of Dr.Jit's memory, valid until the next call)."""
        mi, dr = self.mi, self.dr
        m, D = len(normals), len(dirs)
        assert D == self.D
        s, t = sphere.tangent_frame(normals)
        wl = np.stack([np.einsum("ij,ij->i", wo, s), np.einsum("ij,ij->i", wo, t), np.einsum("ij,ij->i", wo, normals)], 1)
        S = mi.Vector3f(np.ascontiguousarray(s, np.float32).T)
        T = mi.Vector3f(np.ascontiguousarray(t, np.float32).T)
        N = mi.Vector3f(np.ascontiguousarray(normals, np.float32).T)
        WO = mi.Vector3f(np.ascontiguousarray(wl, np.float32).T)
        DD = mi.Vector3f(np.ascontiguousarray(dirs, np.float32).T)
        R = mi.UInt32(np.ascontiguousarray(rows, np.uint32))
        # phase 1: keep only the (vertex, direction) pairs with a non-zero visibility weight
        # (visible and above the tangent plane: about a third of them)
        i_all = dr.arange(mi.UInt32, m * D)
        w_all = dr.gather(mi.Float, self.Wt, dr.gather(mi.UInt32, R, i_all // D) * D + i_all % D)
        i = dr.compress(w_all > 0)
        w = dr.gather(mi.Float, w_all, i)
        vi = i // D
        di = i % D
        d = dr.gather(mi.Vector3f, DD, di)
        wi = mi.Vector3f(dr.dot(d, dr.gather(mi.Vector3f, S, vi)), dr.dot(d, dr.gather(mi.Vector3f, T, vi)),
                         dr.dot(d, dr.gather(mi.Vector3f, N, vi)))
        wo_ = dr.gather(mi.Vector3f, WO, vi)
        vals = self.tex.eval(table_coords_dr(wi, wo_, self.shape, self.cell_centred))
        w = w * dr.select(wi.z > 0, 1.0, 0.0)
        res = []
        for c in range(self.k):
            full = dr.zeros(mi.Float, m * D)
            dr.scatter(full, vals[c] * w, i)
            res.append(full)
        dr.eval(*res)
        arrs = [np.asarray(r.numpy(), np.float32).reshape(m, D) for r in res]
        return arrs if as_list else np.stack(arrs)
