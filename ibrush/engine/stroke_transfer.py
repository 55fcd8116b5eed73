"""Exact per-stroke transfer on a fine direction grid: for painting sharp lights and fine lobes.

The PRT view transfer (:mod:`ibrush.engine.transfer`) is band-limited (6 x 8 x 8 samples projected on 642
T-SRBFs), so a lobe narrower than ~10 degrees reaches a vertex with the wrong strength and no sharp
shadow. For the few vertices under the strokes this module computes the transfer directly:

    t_x(w_d) = f_r(x; w_d -> wo_x) max(0, n_x . w_d) V(x, w_d) dOmega_d      (3 RGB channels)

on the ``6 res^2`` texel directions ``w_d`` of :func:`ibrush.geometry.sphere.cubemap_directions` (default
res 32, 2.8 degrees), ``V`` by Mitsuba ray casting (:func:`ibrush.engine.visibility.cast`, same offset
``eps`` as the precomputed visibility), ``f_r cos`` by Mitsuba's own ``bsdf.eval`` of the vertex's part
in its shading frame (:func:`ibrush.geometry.sphere.tangent_frame`), ``wo_x`` toward the stroke's camera.
A stroke's transfer is the brush-weighted mean over its vertices (the quantity the solver's
``rendered`` reports). The radiance a lighting ``L(w)`` gives a stroke is ``sum_d t(w_d) L(w_d)``.

Units: radiance per unit environment radiance (dimensionless); arrays float32.
"""
from __future__ import annotations

import numpy as np

from ..core.cache import bounded_cache
from ..geometry.ray_origins import ray_points
from ..geometry.raycast import scene_for
from ..geometry.sphere import cubemap_directions, tangent_frame
from ..materials.brdftable import eval_mitsuba as _eval_mitsuba
from ..materials.bsdf import load_bsdf
from .visibility import cast

DEFAULT_RESOLUTION = 32


def _diffuse_albedo(bsdf: dict):
    """RGB reflectance ``(3,)`` of a plain ``diffuse`` BSDF with a constant reflectance, else None."""
    if bsdf.get("type") != "diffuse":
        return None
    r = bsdf.get("reflectance", 0.5)
    if isinstance(r, (int, float)):
        return np.full(3, float(r))
    if isinstance(r, dict) and r.get("type") == "rgb":
        v = np.asarray(r.get("value"), np.float64).reshape(-1)
        return np.broadcast_to(v, (3,)).copy()
    return None


class StrokeTransfer:
    """Per-stroke transfer rows ``(3, D)``, cached by the stroke's geometry and camera position (the
    ``max_cached`` most recently used).

    ``directions (D, 3)`` and ``solid_angles (D,)`` are the cube-map texels at ``resolution``."""

    def __init__(self, scene, resolution: int = DEFAULT_RESOLUTION, eps: float | None = None, max_cached=4096):
        self.scene = scene
        self.resolution = int(resolution)
        self.directions, self.solid_angles = cubemap_directions(self.resolution)
        self.eps = 1e-4 * scene.bbox_diagonal() if eps is None else float(eps)
        self._rows = bounded_cache(max_cached)

    @property
    def n_directions(self) -> int:
        return len(self.directions)

    def vertex_rows(self, vertex_ids, eye, directions=None, solid_angles=None) -> np.ndarray:
        """``(3, len(ids), D)`` float32 transfer of the given vertices seen from ``eye (3,)``, on the
        cube-map texels or on the given ``directions (D, 3)`` with ``solid_angles (D,)`` (sr)."""
        sc = self.scene
        dirs = self.directions if directions is None else np.asarray(directions, np.float64).reshape(-1, 3)
        omega = self.solid_angles if solid_angles is None else np.broadcast_to(
            np.asarray(solid_angles, np.float64), (len(dirs),))
        ids = np.asarray(vertex_ids, np.int64)
        D = len(dirs)
        P = sc.vertices[ids].astype(np.float64)
        N = sc.normals[ids].astype(np.float64)
        bits = cast(ray_points(sc, self.eps)[ids], N, scene_for(sc), dirs, self.eps, progress=False)
        vis = 1.0 - np.unpackbits(bits, axis=1, count=D).astype(np.float32)
        wo = np.asarray(eye, np.float64)[None] - P
        wo /= np.linalg.norm(wo, axis=1, keepdims=True)
        out = np.zeros((3, len(ids), D), np.float32)
        part = sc.vertex_part[ids]
        for part_idx in np.unique(part):
            sel = np.nonzero(part == part_idx)[0]
            bsdf_dict = sc.parts[int(part_idx)].bsdf
            albedo = _diffuse_albedo(bsdf_dict)
            if albedo is not None:          # Lambertian: f cos = rho / pi max(0, n . w)
                cos = np.maximum(N[sel] @ dirs.T, 0.0) * vis[sel]
                fw = cos * omega[None] / np.pi
                out[:, sel] = (albedo[:, None, None] * fw[None]).astype(np.float32)
                continue
            out[:, sel] = self._glossy(load_bsdf(bsdf_dict), N[sel], wo[sel], vis[sel], dirs, omega)
        return out

    def _glossy(self, bsdf, N, wo, vis, dirs, omega, chunk=1 << 21):
        """Mitsuba ``bsdf.eval`` (includes cos) times dOmega at the visible pairs: ``(3, n, D)``."""
        s, t = tangent_frame(N)
        frames = np.stack([s, t, N], 1)                      # (n, 3, 3): rows = local axes in world
        wi_l = np.einsum("nij,nj->ni", frames, wo)
        out = np.zeros((3, len(N), len(dirs)), np.float32)
        vi, di = np.nonzero((vis > 0) & (wi_l[:, 2:3] > 0))
        for a in range(0, len(vi), chunk):
            v, d = vi[a:a + chunk], di[a:a + chunk]
            wl = np.einsum("nij,nj->ni", frames[v], dirs[d])
            f = _eval_mitsuba(bsdf, wi_l[v], wl)
            out[:, v, d] = (f * omega[d, None]).T
        return out

    def directional_rows(self, strokes, directions, solid_angle: float) -> np.ndarray:
        """``(3, m, k)``: each stroke's brush-weighted ``f_r cos V`` toward each of ``directions (k, 3)``
        times ``solid_angle`` (sr): the radiance a small disc of unit radiance there gives the stroke."""
        out = np.zeros((3, len(strokes), len(directions)), np.float32)
        by_eye: dict[bytes, list] = {}
        for i, s in enumerate(strokes):
            by_eye.setdefault(np.asarray(s.eye, np.float64).tobytes(), []).append((i, s))
        for items in by_eye.values():
            ids = np.unique(np.concatenate([s.vertex_ids for _, s in items]))
            vr = self.vertex_rows(ids, items[0][1].eye, directions, solid_angle)
            for i, s in items:
                w = np.asarray(s.weights, np.float64)
                out[:, i] = np.einsum("cvd,v->cd", vr[:, np.searchsorted(ids, s.vertex_ids)], w / w.sum())
        return out

    def rows(self, strokes) -> np.ndarray:
        """``(3, n_strokes, D)`` float32: each stroke's brush-weighted mean vertex transfer."""
        out = np.zeros((3, len(strokes), self.n_directions), np.float32)
        todo = []
        for i, s in enumerate(strokes):
            key = s.geometry_key() + np.asarray(s.eye, np.float64).tobytes().hex()
            hit = self._rows.get(key)
            if hit is None:
                todo.append((i, s, key))
            else:
                out[:, i] = hit
        if todo:
            by_eye: dict[bytes, list] = {}
            for item in todo:
                by_eye.setdefault(np.asarray(item[1].eye, np.float64).tobytes(), []).append(item)
            for items in by_eye.values():
                ids = np.unique(np.concatenate([s.vertex_ids for _, s, _ in items]))
                vr = self.vertex_rows(ids, items[0][1].eye)
                for i, s, key in items:
                    pos = np.searchsorted(ids, s.vertex_ids)
                    w = np.asarray(s.weights, np.float64)
                    row = np.einsum("cvd,v->cd", vr[:, pos], w / w.sum()).astype(np.float32)
                    out[:, i] = row
                    self._rows[key] = row
        return out
