"""The engine path of sharp lights: per-vertex direct quadrature with exact ray-cast visibility.

For a vertex ``x`` (normal ``n``) seen from ``w_o``, a sharp light ``s``
(:class:`ibrush.lighting.sharp.SharpLight`) adds

    ``I_s(x) = sum_q P_q  V(x, w_q) max(0, n . w_q)  f(x, w_q, w_o)``

over a quadrature of its support: directions ``w_q (Q, 3)`` (world, unit) with powers
``P_q (Q, 3)`` (radiance x steradian, summing to the light's power). A disc is covered by ``Q``
equal-solid-angle directions (:func:`ibrush.lighting.sharp.cap_directions`); a region by clustering
its pixels on a grid of the azimuthal-equidistant plane around its centre into about ``Q``
cells (cell direction: solid-angle-weighted mean of its pixels; power: the sum of its pixels'),
so a softbox keeps its shape. ``V`` is cast exactly with Mitsuba's ``ray_test`` from
``x + eps n`` (the visibility precomputation's ``eps``), not read from the cube-map bitmask;
``f`` is the part's tabulated BRDF (the same ``k`` colour-component tables and Dr.Jit lookup as
the PRT kernel, :class:`ibrush.engine.transfer._JitLookup`), exact constants for Lambertian parts.

What is cached (per :class:`~ibrush.engine.transfer.TransferEngine`, LRU): the view-independent
``W = V max(0, n . w_q)`` ``(n_vertices, Q)`` float32 per light *geometry* (kind, direction,
radius or pixels + rotation, ``Q``) -- changing a light's power or colour reuses it; the
region clustering per pixel set. Rows are cast lazily: a view casts only the vertices that face
its camera and have not been cast yet (the others render black), so adding a light costs about
half the vertices and orbiting the camera later fills in the rest. Per view, glossy parts need one BRDF lookup per
``(vertex, q)``; Lambertian parts need none.

A region whose ``quadrature`` is ``"grid"`` (wide regions: the fine lobes of the multi-scale
solver, :mod:`ibrush.solver.registry`) is integrated on a fixed grid instead: its pixels' powers are
binned onto the nearest of the :data:`GRID_COUNT` icosphere directions (about 4 degrees apart), and
the visibility of each (vertex, grid direction) pair is cast once per engine, as packed bits, and
shared by every grid light (:class:`GridVisibility`), so a re-solve that moves the fine lobes casts
only the directions and vertices not seen before; ``W = V max(0, n . w_q)`` is formed per call from
the bits and the normals.

Quality: ``"full"`` (default) and ``"coarse"`` (fewer directions, for interactive drags: the
preview redraws from the coarse quadrature while a light moves and from the full one on
release). Back-facing vertices get 0, buried vertices their neighbours' mean (as in
:meth:`ibrush.engine.transfer.TransferEngine.view`).
"""
from __future__ import annotations

import hashlib
import itertools
import threading
import time

import numpy as np

from ..core.backend import drjit, mitsuba
from ..core.cache import bounded_cache, memoize
from ..geometry import sphere
from ..geometry.ray_origins import ray_points
from ..geometry.raycast import hemisphere_ray_test, scene_for
from ..lighting.sharp import SharpLight, cap_directions
from .transfer import _JitLookup, brdf_components

#: quadrature sizes ``Q`` per (kind, quality); a disc wider than DISC_WIDE radians gets the larger sizes
DISC_Q = {"full": 16, "coarse": 4}
DISC_WIDE_Q = {"full": 64, "coarse": 12}
DISC_WIDE = np.deg2rad(1.0)
REGION_Q = {"full": 128, "coarse": 12}
QUALITIES = ("full", "coarse")
#: directions of the fixed quadrature of "grid" regions (an icosphere level: ~4 degrees apart, the
#: angular deviation of the finest multi-scale lobe; 10,242 (~2 degrees) agreed with Mitsuba to 1.07 %
#: instead of 1.18 % on the painted-point task, for 4x the rays and 3-7x the display time)
GRID_COUNT = 2562
#: vertices per block when a grid light's weights are formed (bounds the temporary ``(rows, Q)`` arrays)
GRID_ROWS = 4096


@memoize(1)
def _grid():
    """``(directions (G, 3), their cKDTree)`` of the grid quadrature (made once)."""
    from scipy.spatial import cKDTree

    d = sphere.icosphere_directions(GRID_COUNT)
    return d, cKDTree(d)


def grid_directions() -> np.ndarray:
    """The :data:`GRID_COUNT` icosphere directions ``(G, 3)`` of the grid quadrature (world)."""
    return _grid()[0]


def uses_grid(light: SharpLight, quality: str = "full") -> bool:
    """Whether ``light`` is integrated on the fixed grid (a "grid" region at full quality)."""
    return light.kind == "region" and light.quadrature == "grid" and quality == "full"


def grid_quadrature(light: SharpLight) -> tuple[np.ndarray, np.ndarray]:
    """A region's pixels binned onto the grid: ``(idx (Q,) grid indices, power (Q, 3))`` (the powers
    sum to ``light.power()``)."""
    idx = _grid()[1].query(light.pixel_directions())[1]
    uniq, inv = np.unique(idx, return_inverse=True)
    p = np.zeros((len(uniq), 3))
    np.add.at(p, inv, light.radiance * light.pixel_solid_angles()[:, None])
    return uniq.astype(np.int64), p


def quadrature_size(light: SharpLight, quality: str = "full") -> int:
    """The number of directions ``Q`` used for ``light`` at ``quality``."""
    if quality not in QUALITIES:
        raise ValueError(f"quality must be one of {QUALITIES}, got {quality!r}")
    if uses_grid(light, quality):
        return len(grid_quadrature(light)[0])
    if light.kind == "disc":
        return (DISC_WIDE_Q if light.radius > DISC_WIDE else DISC_Q)[quality]
    return REGION_Q[quality]


def _region_key(light: SharpLight) -> str:
    h = hashlib.sha1(np.ascontiguousarray(light.pixels).tobytes())
    h.update(f"{light.height}x{light.width}".encode())
    return h.hexdigest()


_clusters = bounded_cache(32)
_tokens = itertools.count(1)


def region_clusters(light: SharpLight, q: int):
    """Cluster a region's pixels into about ``q`` cells (map frame): ``(dirs (c, 3) unit map-frame
    directions, label (k,) cell of each pixel)``, ``c <= max(q, 1)``; cached per pixel set."""
    return _clusters.get_or_make((_region_key(light), int(q)), lambda: _cluster(light, int(q)))


def _cluster(light: SharpLight, q: int):
    d = light._map_directions()
    om = light._solid_angles()
    k = len(d)
    if k <= q:
        out = (d.copy(), np.arange(k))
    else:
        c = (d * om[:, None]).sum(0)
        c /= np.linalg.norm(c)
        t, b = (np.asarray(x).reshape(3) for x in sphere.tangent_frame(c))
        ang = np.arccos(np.clip(d @ c, -1, 1))
        x, y = d @ t, d @ b
        r = np.hypot(x, y)
        s = np.where(r > 1e-12, ang / np.maximum(r, 1e-12), 1.0)
        xy = np.stack([x * s, y * s], 1)                                  # azimuthal equidistant plane
        lo = xy.min(0)

        def cells(h):
            ij = np.floor((xy - lo) / h).astype(np.int64)
            return np.unique(ij[:, 0] * (1 << 31) + ij[:, 1], return_inverse=True)

        span = float((xy.max(0) - lo).max()) + 1e-9
        hi_h, lo_h = span, span / (4 * np.sqrt(k))                        # few cells .. about one pixel each
        for _ in range(30):                                               # largest cell size with >= q cells
            mid = 0.5 * (hi_h + lo_h)
            if len(cells(mid)[0]) >= q:
                lo_h = mid
            else:
                hi_h = mid
        h = hi_h if len(cells(hi_h)[0]) <= q else lo_h
        uniq, label = cells(h)
        while len(uniq) > q:                                              # never more than q
            h *= 1.05
            uniq, label = cells(h)
        acc = np.zeros((len(uniq), 3))
        np.add.at(acc, label, d * om[:, None])
        out = (acc / np.linalg.norm(acc, axis=1, keepdims=True), label)
    return out


def quadrature(light: SharpLight, quality: str = "full"):
    """``(dirs (Q, 3) world unit, power (Q, 3))`` covering ``light`` (powers sum to ``light.power()``)."""
    if uses_grid(light, quality):
        idx, p = grid_quadrature(light)
        return grid_directions()[idx], p
    q = quadrature_size(light, quality)
    if light.kind == "disc":
        return cap_directions(light.direction, light.radius, q), np.tile(light.power() / q, (q, 1))
    dirs, label = region_clusters(light, q)
    p = np.zeros((len(dirs), 3))
    np.add.at(p, label, light.radiance * light._solid_angles()[:, None])
    return dirs @ light.rotation.T, p


def _geometry_key(light: SharpLight, quality: str) -> tuple:
    q = quadrature_size(light, quality)
    if light.kind == "disc":
        return ("disc", light.direction.tobytes(), float(light.radius), q)
    return ("region", _region_key(light), light.rotation.tobytes(), q)


class GridVisibility:
    """Visibility of (vertex, grid direction) pairs, cast lazily and kept as packed bits.

    Grid directions get a *slot* the first time they are asked for; per slot two bits per vertex
    (cast yet, visible) live in blocks of 256 slots, ``(n_vertices, 32)`` uint8 each, so memory
    grows with the directions in use (16 KB per direction per 65k vertices), not with the grid."""

    BLOCK = 256
    #: a vertex that needs any ray is cast toward all GRID_COUNT directions at once (16 KB per direction
    #: for 65k vertices, 41 MB for the whole grid): the fine lobes of the next solve then need no ray
    #: for the vertices already seen (a new stroke on the 65k bunny: display 0.97 -> 0.20 s; the first
    #: display pays +2.4 s once; docs/accuracy.md)
    precast = True

    def __init__(self, scene, eps: float):
        self.scene = scene
        self.eps = float(eps)
        self.slot = np.full(GRID_COUNT, -1, np.int64)
        self.vis: list = []
        self.done: list = []
        self._mi_scene = None
        self.rays = 0
        # the engine (and so this) is shared by every session on a mesh; the web tabs solve in threads
        self._lock = threading.Lock()

    def _slots(self, idx) -> np.ndarray:
        new = idx[self.slot[idx] < 0]
        if len(new):
            start = int(self.slot.max()) + 1
            self.slot[new] = start + np.arange(len(new))
            n = self.scene.n_vertices
            while len(self.vis) * self.BLOCK < start + len(new):
                self.vis.append(np.zeros((n, self.BLOCK // 8), np.uint8))
                self.done.append(np.zeros((n, self.BLOCK // 8), np.uint8))
        return self.slot[idx]

    def _bits(self, store, rows, slots) -> np.ndarray:
        out = np.empty((len(rows), len(slots)), bool)
        blk, within = np.divmod(slots, self.BLOCK)
        for b in np.unique(blk):
            c = np.nonzero(blk == b)[0]
            out[:, c] = np.unpackbits(store[b][rows], axis=1)[:, within[c]]   # bit w of a row = slot w
        return out

    def _set(self, store, rows, slots, values) -> None:
        blk, within = np.divmod(slots, self.BLOCK)
        for b in np.unique(blk):
            c = np.nonzero(blk == b)[0]
            byte = within[c] >> 3
            for y in np.unique(byte):
                cc = c[byte == y]
                val = np.zeros(len(rows), np.uint8)
                for j in cc:
                    val |= (values[:, j].astype(np.uint8) << np.uint8(7 - (within[j] & 7)))
                store[b][rows, y] |= val

    def visible(self, rows, idx) -> np.ndarray:
        """``(len(rows), len(idx))`` bool: vertex ``rows[i]`` sees grid direction ``idx[j]``
        (unoccluded and above its tangent plane); pairs not cast yet are cast now."""
        with self._lock:
            return self._visible(np.asarray(rows, np.int64), np.asarray(idx, np.int64))

    def _visible(self, rows, idx) -> np.ndarray:
        slots = self._slots(idx)
        if len(rows) == 0 or len(idx) == 0:
            return np.zeros((len(rows), len(idx)), bool)
        need = ~self._bits(self.done, rows, slots)
        vr = np.nonzero(need.any(1))[0]
        if len(vr):
            if self._mi_scene is None:
                self._mi_scene = scene_for(self.scene)
            if self.precast:   # a vertex cast at all is cast toward every grid direction (see precast)
                cidx = np.arange(GRID_COUNT)
                cslots = self._slots(cidx)
                vq = np.nonzero((~self._bits(self.done, rows[vr], cslots)).any(0))[0]
            else:
                cidx, cslots = idx, slots
                vq = np.nonzero(need.any(0))[0]
            w = cast_weights(self.scene, grid_directions()[cidx[vq]], self.eps, rows=rows[vr],
                             mi_scene=self._mi_scene, compact=True) > 0
            self.rays += w.size
            self._set(self.vis, rows[vr], cslots[vq], w)
            self._set(self.done, rows[vr], cslots[vq], np.ones_like(w))
        return self._bits(self.vis, rows, slots)

    def weights(self, rows, idx) -> np.ndarray:
        """``W = V max(0, n . w_q)`` ``(len(rows), len(idx))`` float32 for grid directions ``idx``."""
        V = self.visible(rows, idx)
        cos = self.scene.normals[np.asarray(rows, np.int64)].astype(np.float32) @ grid_directions()[idx].T.astype(np.float32)
        return np.where(V, np.maximum(cos, 0.0), 0.0).astype(np.float32)


class SharpEngine:
    """Sharp-light radiance for one :class:`~ibrush.engine.transfer.TransferEngine` (its scene, BRDF
    tables, colour components, visibility ``eps`` and buried-vertex fill)."""

    def __init__(self, engine, max_cache: int = 16):
        self.engine = engine
        self.scene = engine.scene
        self.eps = float(engine.visibility.eps)
        self.max_cache = int(max_cache)
        #: per light geometry, the least recently used dropped first: ``[dirs, W, rows cast, version]``
        #: (shadowed weights) and ``(dirs, C, version)`` (cosines)
        self._W = bounded_cache(self.max_cache)
        self._C = bounded_cache(self.max_cache)
        self._lookups = bounded_cache(64)   # Dr.Jit BRDF lookups per (part, Q), each [lookup, weights it holds]
        # the engine (and so this) is shared by every session on a mesh and the web tabs run in threads: a
        # lookup holds the weights of its last call, so loading them and evaluating is one step
        self._lookup_lock = threading.Lock()
        self._cast_lock = threading.Lock()   # rows of a W are cast once, and its version counts each cast
        self._mi_scene = None
        self.last_seconds: dict = {}
        self.grid = GridVisibility(self.scene, self.eps)

    # ------------------------------------------------------------------ view independent
    def weights(self, light: SharpLight, quality: str = "full", rows=None) -> tuple[np.ndarray, np.ndarray]:
        """``(dirs (Q, 3), W (n_vertices, Q) float32)`` with ``W = V(x, w_q) max(0, n . w_q)``,
        cached per light geometry (see module docstring). Rows are filled lazily: those of
        ``rows`` (default: all vertices) not cast yet are cast now; other rows may still be 0."""
        dirs, W, _ = self._weights(light, quality, rows)
        return dirs, W

    def _weights(self, light, quality, rows):
        """:meth:`weights` and the version of ``W`` (it changes whenever rows are cast)."""
        n = self.scene.n_vertices

        def new():
            dirs, _ = quadrature(light, quality)
            return [dirs, np.zeros((n, len(dirs)), np.float32), np.zeros(n, bool), next(_tokens)]

        ent = self._W.get_or_make(_geometry_key(light, quality), new)
        dirs, W, done, _ = ent
        with self._cast_lock:
            need = np.arange(n) if rows is None else np.asarray(rows, np.int64)
            need = need[~done[need]]
            if len(need):
                if self._mi_scene is None:
                    self._mi_scene = scene_for(self.scene)
                W[need] = cast_weights(self.scene, dirs, self.eps, rows=need, mi_scene=self._mi_scene, compact=True)
                done[need] = True
                ent[3] = next(_tokens)  # a new version (unique in the process): the Dr.Jit copy of W is stale
            return dirs, W, ent[3]

    def is_cached(self, light: SharpLight, quality: str = "full") -> bool:
        return _geometry_key(light, quality) in self._W

    def cosines(self, light: SharpLight, quality: str = "full") -> tuple[np.ndarray, np.ndarray]:
        """``(dirs (Q, 3), C (n_vertices, Q) float32)`` with ``C = max(0, n . w_q)``: the
        *unshadowed* weights (no ray), cached per light geometry like :meth:`weights`."""
        return self._cosines(light, quality)[:2]

    def _cosines(self, light, quality):
        def new():
            dirs, _ = quadrature(light, quality)
            C = np.maximum(self.scene.normals.astype(np.float32) @ dirs.T.astype(np.float32), 0.0)
            return dirs, np.ascontiguousarray(C, np.float32), -next(_tokens)  # a unique version

        return self._C.get_or_make(_geometry_key(light, quality), new)

    # ------------------------------------------------------------------ per view
    def radiance(self, eye, lights, quality: str = "full", vertices=None) -> np.ndarray:
        """Vertex radiance ``(n_vertices, 3)`` float32 toward ``eye`` from the sharp ``lights``
        (a list of :class:`SharpLight`, or a :class:`~ibrush.lighting.model.Lighting`: its ``sharp``).
        With ``vertices`` (ids ``(m,)``) only those: ``(m, 3)``, casting only their rays (what the
        per-stroke residuals use); buried vertices are then not filled (they are unreachable)."""
        lights = getattr(lights, "sharp", lights)
        t0 = time.perf_counter()
        per, t_rays = self._per_light(eye, lights, quality, shadowed=True, vertices=vertices)
        m = self.scene.n_vertices if vertices is None else len(np.asarray(vertices).reshape(-1))
        out = np.sum(per, axis=0) if per else np.zeros((m, 3), np.float32)
        self.last_seconds = {"total": time.perf_counter() - t0, "rays": t_rays}
        return out.astype(np.float32)

    def unshadowed(self, eye, lights, quality: str = "full") -> list[np.ndarray]:
        """Per light, the vertex radiance ``(n_vertices, 3)`` float32 toward ``eye`` *without* the
        visibility ``V`` (``V = 1``; no ray is cast): the smooth factor that the PRT image
        multiplies by its per-pixel visibility (:mod:`ibrush.engine.pixel_shadows`)."""
        lights = getattr(lights, "sharp", lights)
        per, _ = self._per_light(eye, lights, quality, shadowed=False)
        return [p.astype(np.float32) for p in per]

    def _per_light(self, eye, lights, quality, shadowed: bool, vertices=None):
        sc, eng = self.scene, self.engine
        if not lights:
            return [], 0.0
        ids = np.arange(sc.n_vertices) if vertices is None else np.asarray(vertices, np.int64).reshape(-1)
        n = len(ids)
        P = sc.vertices[ids].astype(np.float64)
        N = sc.normals[ids].astype(np.float64)
        wo = np.asarray(eye, float)[None, :] - P
        wo /= np.linalg.norm(wo, axis=1, keepdims=True)
        front = np.einsum("ij,ij->i", wo, N) > 1e-6
        parts = sc.vertex_part[ids]
        t_rays = 0.0
        per = []
        for light in lights:
            out = np.zeros((n, 3), np.float64)
            tr = time.perf_counter()
            if uses_grid(light, quality):
                self._grid_radiance(light, ids, front, parts, N, wo, out, shadowed)
                t_rays += time.perf_counter() - tr
            else:
                if shadowed:
                    dirs, W, version = self._weights(light, quality, ids[front])
                else:
                    dirs, W, version = self._cosines(light, quality)
                t_rays += time.perf_counter() - tr
                _, power = quadrature(light, quality)
                for pi, (table, (tabs, cols)) in enumerate(zip(eng.tables, eng.components_per_part)):
                    sel = np.nonzero(front & (parts == pi))[0]
                    if len(sel) == 0:
                        continue
                    cols = np.asarray(cols, np.float64)                       # (k_p, 3)
                    if table.lambertian:
                        out[sel] += float(tabs[0].flat[0]) * (W[ids[sel]].astype(np.float64) @ power) * cols[0]
                        continue
                    for s in range(0, len(sel), 16384):
                        ss = sel[s:s + 16384]
                        fw = self._brdf_times_weights(pi, tabs, table, W, ids[ss], N[ss], wo[ss], dirs, version)
                        for c in range(len(cols)):
                            out[ss] += (fw[c].astype(np.float64) @ power) * cols[c]
            fill = eng._fill
            if vertices is None and eng.fill_buried and fill is not None and len(fill[0]):
                out[fill[0]] = fill[1] @ out
            out[~front] = 0.0
            per.append(out)
        return per, t_rays

    def _grid_radiance(self, light, ids, front, parts, N, wo, out, shadowed: bool = True) -> None:
        """Add a grid light's radiance at the front-facing ``ids`` to ``out`` (local rows); without
        ``shadowed`` the visibility is 1 (no ray: :meth:`unshadowed`)."""
        eng = self.engine
        idx, power = grid_quadrature(light)
        dirs = grid_directions()[idx]
        for pi, (table, (tabs, cols)) in enumerate(zip(eng.tables, eng.components_per_part)):
            sel = np.nonzero(front & (parts == pi))[0]
            cols = np.asarray(cols, np.float64)
            if table.lambertian:   # sum_q P_q V cos = n . sum_q V P_q w_q: one product with the bits
                M = (power[:, :, None] * dirs[:, None, :]).reshape(len(idx), 9).astype(np.float32)
            for s in range(0, len(sel), GRID_ROWS):
                ss = sel[s:s + GRID_ROWS]
                if table.lambertian:
                    if shadowed:
                        V = self.grid.visible(ids[ss], idx).astype(np.float32)   # (m, Q): 0 below the horizon
                        irr = np.einsum("mcx,mx->mc", (V @ M).reshape(len(ss), 3, 3).astype(np.float64), N[ss])
                    else:
                        W = np.maximum(N[ss].astype(np.float32) @ dirs.T.astype(np.float32), 0.0)
                        irr = W.astype(np.float64) @ power
                    out[ss] += float(tabs[0].flat[0]) * irr * cols[0]
                    continue
                if shadowed:
                    W = self.grid.weights(ids[ss], idx)                    # (m, Q)
                else:
                    W = np.maximum(N[ss].astype(np.float32) @ dirs.T.astype(np.float32), 0.0)
                fw = self._grid_brdf(pi, tabs, table, W, N[ss], wo[ss], dirs)
                for c in range(len(cols)):
                    out[ss] += (fw[c].astype(np.float64) @ power) * cols[c]

    def _lookup(self, key, tabs, table) -> list:
        return self._lookups.get_or_make(key, lambda: [_JitLookup(tabs, table.cell_centred), None])

    def _grid_brdf(self, pi, tabs, table, W, normals, wo, dirs):
        if self.engine.use_jit:
            lk = self._lookup(("grid", pi), tabs, table)
            with self._lookup_lock:
                lk[0].set_weights(W)
                return lk[0](np.arange(len(W)), normals, wo, dirs)

        return brdf_components(tabs, table, normals, wo, dirs) * W[None]

    def _brdf_times_weights(self, pi, tabs, table, W, rows, normals, wo, dirs, version=0):
        if self.engine.use_jit:
            lk = self._lookup((pi, W.shape[1]), tabs, table)
            with self._lookup_lock:
                if lk[1] != (id(W), version):
                    lk[0].set_weights(W)
                    lk[1] = (id(W), version)
                return lk[0](rows, normals, wo, dirs)

        return brdf_components(tabs, table, normals, wo, dirs) * W[rows][None]


def cast_weights(scene, dirs, eps: float, rows=None, mi_scene=None, compact: bool = False) -> np.ndarray:
    """``V(x, d) max(0, n . d)`` for every vertex (or only ``rows``; the others are 0) and direction:
    ``(n_vertices, len(dirs))`` float32, or ``(len(rows), len(dirs))`` with ``compact``. Rays from
    ``q + eps n`` (``q`` the vertex's ray point, :func:`ibrush.geometry.ray_origins.ray_points`) are cast with Mitsuba ``ray_test`` (only those above the tangent plane) by
    :func:`ibrush.geometry.raycast.hemisphere_ray_test`, reduced inside Dr.Jit (MITSUBA.md section 1)."""
    mi, dr = mitsuba(), drjit()
    ms = mi_scene if mi_scene is not None else scene_for(scene)
    nd = len(dirs)
    n = scene.n_vertices
    rows = np.arange(n) if rows is None else np.asarray(rows, np.int64)
    out = np.zeros((len(rows) if compact else n, nd), np.float32)
    if len(rows) == 0 or nd == 0:
        return out
    for s, e, idx, cos, hit in hemisphere_ray_test(ms, ray_points(scene, eps)[rows], scene.normals[rows], dirs, eps):
        if idx is None:   # no direction above any of these vertices' tangent planes: all 0
            continue
        w = dr.zeros(mi.Float, (e - s) * nd)
        dr.scatter(w, dr.select(hit, 0.0, cos), idx)
        if compact:
            out[s:e] = np.array(w, np.float32).reshape(e - s, nd)
        else:
            out[rows[s:e]] = np.array(w, np.float32).reshape(e - s, nd)
    return out


def for_engine(engine) -> SharpEngine:
    """The :class:`SharpEngine` of a transfer engine (one per engine, kept on it)."""
    se = engine.__dict__.get("_sharp_engine")
    if se is None:
        se = SharpEngine(engine)
        engine.__dict__["_sharp_engine"] = se
    return se


def sharp_radiance(engine, eye, lighting, quality: str = "full", vertices=None) -> np.ndarray:
    """``(n_vertices, 3)`` float32 radiance toward ``eye`` of ``lighting``'s sharp lights (zeros if none);
    with ``vertices`` (ids ``(m,)``) only those, ``(m, 3)``."""
    lights = getattr(lighting, "sharp", lighting) or []
    if not lights:
        return np.zeros((engine.scene.n_vertices if vertices is None else len(vertices), 3), np.float32)
    return for_engine(engine).radiance(eye, lights, quality, vertices)
