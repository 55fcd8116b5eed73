"""Visibility precomputation: which cube-map directions are blocked at each vertex.

``V[x, d]`` for every vertex ``x`` and the ``6 res^2`` texel directions ``d`` of
:func:`ibrush.geometry.sphere.cubemap_directions` (default res 32, the paper's 6 x 32 x 32), True =
blocked. Rays are cast with Mitsuba's ``ray_test`` (LLVM variant) by
:func:`ibrush.geometry.raycast.hemisphere_ray_test`, built inside Dr.Jit with gathers so no ``n x D``
arrays exist in numpy. Each ray starts at
``q + eps n`` (``eps`` = 1e-4 of the bounding-box diagonal by default; ``q`` the vertex's ray point,
:func:`ibrush.geometry.ray_origins.ray_points`: the vertex itself except where it touches a surface from behind). Directions below the
vertex's tangent plane (``d . n <= 0``) are not cast: the transfer's ``max(0, n . d)`` zeroes them,
so they are stored as blocked, which halves the work.

Stored bit-packed (``np.packbits`` along directions, ``(n, 6 res^2 / 8)`` uint8) as the entry
``visibility/<key>.npz`` of the library's content store (:func:`ibrush.core.store.derived_store`: the cache
folder, bounded, least recently used evicted), keyed by a hash of the mesh content and the settings. An entry
is trusted only if it verifies (the store's SHA-256 of its arrays) and holds this key and shape; otherwise
(truncated, overwritten, another format) it is rebuilt and replaced, and :attr:`Visibility.note` says what
was wrong (also logged; ``ibrush precompute`` prints it as a warning).
"""
from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from ..core.backend import drjit, mitsuba
from ..core.cache import memoize
from ..core.store import derived_store
from ..geometry.ray_origins import ray_points, rule_key
from ..geometry.raycast import hemisphere_ray_test, scene_for
from ..geometry.sphere import cubemap_directions

FORMAT_VERSION = 4  # 4: rays from geometry.ray_origins' ray points; 3: an entry of the content store (2: a file)
log = logging.getLogger(__name__)


@dataclass
class Visibility:
    bits: np.ndarray  # (n_vertices, ceil(D/8)) uint8, packed along directions, 1 = blocked
    resolution: int
    eps: float
    key: str
    seconds: float = 0.0
    from_cache: bool = False
    #: set when a cache file existed but could not be used and was rebuilt: what was wrong
    note: str | None = None
    #: texels per side that share one cast ray: 1 for the full cast, more for :func:`coarse_visibility`'s
    factor: int = 1

    @property
    def n_directions(self) -> int:
        return 6 * self.resolution**2

    def blocked(self, rows=None) -> np.ndarray:
        """Unpacked ``(n, D)`` bool (True = blocked) for all vertices or the given rows."""
        b = self.bits if rows is None else self.bits[rows]
        return np.unpackbits(b, axis=1, count=self.n_directions).astype(bool)

    def fractions(self, res: int, rows=None, chunk: int = 4096) -> np.ndarray:
        """Visible fraction of each texel of a coarser ``res`` cube map: ``(n, 6 res^2)`` float32.

        Each coarse texel averages ``(R / res)^2`` fine texels, weighted by their solid angles
        (the paper's 128 -> 32 downsampling, one level further, as a filter for the transfer).
        At the default 32 -> 8 (4 x 4 fine texels a coarse one) the 16 bits of a coarse texel index a
        table of its visible fraction per bit pattern (:func:`_fraction_table`): no bits are unpacked.
        """
        R = self.resolution
        if R % res:
            raise ValueError(f"transfer resolution {res} must divide the visibility resolution {R}")
        f = R // res
        rows = np.arange(len(self.bits)) if rows is None else np.asarray(rows)
        out = np.empty((len(rows), 6 * res * res), np.float32)
        if f == 4 and R % 8 == 0:  # whole bytes per fine row, two coarse texels a byte
            flat = _fraction_table(R, res).ravel()
            base = (np.arange(res * res, dtype=np.int32) << 16).reshape(1, 1, res, res)  # coarse texel's row
            for s in range(0, len(rows), chunk):
                B = self.bits[rows[s:s + chunk]].reshape(-1, 6, res, f, R // 8).astype(np.int32)  # face, row, fine row, byte
                # a byte holds 8 fine columns: its high nibble is coarse column 2b, its low one 2b + 1
                hi = ((B[..., 0, :] >> 4) << 12) | ((B[..., 1, :] >> 4) << 8) | ((B[..., 2, :] >> 4) << 4) | (B[..., 3, :] >> 4)
                lo = ((B[..., 0, :] & 15) << 12) | ((B[..., 1, :] & 15) << 8) | ((B[..., 2, :] & 15) << 4) | (B[..., 3, :] & 15)
                code = np.stack([hi, lo], -1).reshape(len(B), 6, res, res)
                np.take(flat, code + base, out=out[s:s + chunk].reshape(len(B), 6, res, res))
            return out
        _, w = cubemap_directions(R)
        w = w.reshape(6, res, f, res, f).astype(np.float32)
        wsum = w.sum(axis=(2, 4))
        for s in range(0, len(rows), chunk):
            vis = 1.0 - self.blocked(rows[s:s + chunk]).astype(np.float32)
            vis = vis.reshape(-1, 6, res, f, res, f)
            out[s:s + chunk] = (np.einsum("nabcde,abcde->nabd", vis, w) / wsum).reshape(len(vis), -1)
        return out


@memoize(2)
def _fraction_table(R: int, res: int) -> np.ndarray:
    """``(res^2, 65536)`` float32, read-only: the visible fraction of coarse texel ``(i, j)`` (``i res + j``, the
    same on every face) for each pattern of its 4 x 4 fine blocked bits (bit ``15 - (4 r + c)`` = fine row ``r``,
    column ``c``, as ``np.packbits`` orders them), solid-angle weighted. 16 MB, built in ~0.2 s."""
    f = R // res
    _, w = cubemap_directions(R)
    w = w.reshape(6, res, f, res, f)[0].astype(np.float64)  # the texel solid angles repeat on every face
    wk = w.transpose(0, 2, 1, 3).reshape(res * res, f * f)  # (coarse texel, fine r * f + c)
    codes = np.arange(1 << (f * f))
    bits = (codes[:, None] >> np.arange(f * f)[::-1]) & 1  # (65536, 16): fine texel k blocked
    table = ((1 - bits) @ wk.T / wk.sum(1)[None, :]).T.astype(np.float32)
    table.setflags(write=False)
    return np.ascontiguousarray(table)


def cache_key(scene, resolution: int, eps: float) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(scene.vertices, np.float32).tobytes())
    h.update(np.ascontiguousarray(scene.faces, np.int32).tobytes())
    h.update(np.ascontiguousarray(scene.normals, np.float32).tobytes())
    h.update(f"v{FORMAT_VERSION}-rp{rule_key()}-res{resolution}-eps{eps:.9g}".encode())
    return h.hexdigest()[:32]


def _check(arrays, key, n, D):
    """What is wrong with a verified entry's arrays for this key and size (``None``: nothing)."""
    if str(arrays.get("key")) != key:
        return "for other settings (key mismatch)"
    bits = arrays.get("bits")
    if bits is None or bits.shape != (n, (D + 7) // 8) or bits.dtype != np.uint8:
        return f"of the wrong shape {None if bits is None else bits.shape}"
    return None


def cast(vertices, normals, scene_mi, directions, eps, *, chunk_rays=1 << 24, progress=True, desc="visibility",
         callback=None):
    """Cast ``n x D`` visibility rays (:func:`ibrush.geometry.raycast.hemisphere_ray_test`); returns packed
    bits ``(n, ceil(D/8))`` uint8, 1 = blocked (directions below the tangent plane included).

    ``callback(done, total)``, if given, is called with vertex counts after each chunk (the web
    app's progress bar)."""
    mi, dr = mitsuba(), drjit()
    n, nd = len(vertices), len(directions)
    per = max(1, chunk_rays // nd)
    if callback is not None:  # at least ~20 progress steps
        per = max(1, min(per, -(-n // 20)))
    out = np.empty((n, (nd + 7) // 8), np.uint8)
    bar = tqdm(total=n, desc=desc, unit="vtx", disable=not progress, leave=False, mininterval=0.5)
    for s, e, idx, _, hit in hemisphere_ray_test(scene_mi, vertices, normals, directions, eps, chunk_points=per):
        blocked = dr.full(mi.Bool, True, (e - s) * nd)
        if idx is not None:
            dr.scatter(blocked, hit, idx)
        out[s:e] = np.packbits(np.array(blocked, bool).reshape(e - s, nd), axis=1)
        bar.update(e - s)
        if callback is not None:
            callback(e, n)
    bar.close()
    return out


def compute_visibility(scene, resolution: int = 32, eps: float | None = None, *, use_cache=True,
                       progress=True, callback=None, cached_only=False) -> Visibility | None:
    """Visibility of every vertex of ``scene`` (cached on disk; see module docstring).
    ``callback(done, total)``: optional progress in vertices, passed to :func:`cast`. With ``cached_only``
    nothing is cast: the stored entry, or ``None`` when there is no usable one."""
    eps = 1e-4 * scene.bbox_diagonal() if eps is None else float(eps)
    key = cache_key(scene, resolution, eps)
    D = 6 * resolution**2
    store = derived_store() if use_cache else None
    note = None
    if store is not None:
        before = store.last_damage
        hit = store.get_arrays("visibility", key)
        problem = None if hit is None else _check(hit[0], key, scene.n_vertices, D)
        if hit is not None and problem is None:
            return Visibility(hit[0]["bits"], resolution, eps, key, 0.0, True)
        if hit is None and store.last_damage is not before:
            problem = store.last_damage[1]
        if cached_only:
            return None
        if problem is not None:
            note = f"the visibility cache {store.path('visibility', key, 'npz')} was {problem}; rebuilt it"
            log.warning(note)
    t0 = time.perf_counter()
    dirs, _ = cubemap_directions(resolution)
    bits = cast(ray_points(scene, eps), scene.normals, scene_for(scene), dirs, eps, progress=progress, callback=callback)
    seconds = time.perf_counter() - t0
    if store is not None:
        store.put_arrays("visibility", key, {"bits": bits, "key": np.array(key), "resolution": np.array(resolution),
                                             "eps": np.array(eps)}, {"seconds": seconds})
    return Visibility(bits, resolution, eps, key, seconds, False, note)


def coarse_visibility(scene, resolution: int = 32, factor: int = 4, eps: float | None = None, *,
                      progress=False) -> Visibility:
    """A quick stand-in for :func:`compute_visibility`, for the page's first display: one ray per
    ``factor x factor`` block of the ``6 resolution^2`` texels (toward the centre of the block's texel in the
    ``6 (resolution / factor)^2`` cube map), its answer copied to the whole block, so ``factor^2`` fewer rays
    (16 at the default 32 / 4: the transfer's 6 x 8 x 8 directions, one ray each). Same shape, key (with ``-coarse<factor>``), ``eps`` and meaning of the
    bits as the full result; a coarse texel's visible fraction is 0 or 1 instead of a multiple of
    ``1 / factor^2``. Never stored in the content store (the full cast is, when it runs)."""
    R, f = int(resolution), int(factor)
    if R % f:
        raise ValueError(f"factor {f} must divide the visibility resolution {R}")
    eps = 1e-4 * scene.bbox_diagonal() if eps is None else float(eps)
    key = cache_key(scene, R, eps) + f"-coarse{f}"
    t0 = time.perf_counter()
    r = R // f
    few = cast(ray_points(scene, eps), scene.normals, scene_for(scene), cubemap_directions(r)[0], eps, progress=progress,
               desc="coarse visibility")
    n = scene.n_vertices
    bits = np.empty((n, (6 * R * R + 7) // 8), np.uint8)
    for s in range(0, n, 4096):  # each block's one answer to its f x f texels, then packed as the full cast is
        b = np.unpackbits(few[s:s + 4096], axis=1, count=6 * r * r).reshape(-1, 6, r, 1, r, 1)
        bits[s:s + 4096] = np.packbits(np.broadcast_to(b, (len(b), 6, r, f, r, f)).reshape(len(b), -1), axis=1)
    return Visibility(bits, R, eps, key, time.perf_counter() - t0, False, factor=f)


def cache_state(scene, resolution: int = 32, eps: float | None = None) -> str:
    """``"cached"``, ``"missing"`` or ``"corrupt"`` for the scene's visibility entry (nothing is changed)."""
    eps = 1e-4 * scene.bbox_diagonal() if eps is None else float(eps)
    key = cache_key(scene, resolution, eps)
    return derived_store().check_arrays("visibility", key,
                                        lambda a: _check(a, key, scene.n_vertices, 6 * resolution**2))
