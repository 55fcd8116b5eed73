"""ibrush's multi-scale dictionary fitted to an environment map: the ``multiscale`` PRT basis.

The dictionary is the multi-scale solver's (:class:`ibrush.solver.multiscale.Dictionary`: icosphere levels of
L-SRBFs, default 162, 642 and 2,562 lobes, ~32, 16 and 8 degrees wide), fitted to the map's pixels instead of
to strokes, with the solver's own sparse solve (:func:`ibrush.solver.multiscale.lawson_hanson`, column
generation to the KKT point) and price per unit power per level:

    ``min_{x >= 0} |sw (G x - L)|^2 / (2 m) + mu g0 sum_j LEVEL_COST^level(j) (P_j / max P) x_j``   per channel,

``G (m, J)`` the lobes at the ``m`` pixel directions of the map area-averaged to :data:`FIT_HEIGHT` rows
(power-preserving, :func:`ibrush.lighting.bases.maps.downsample`), ``sw`` the square roots of their solid
angles, ``P_j = int G_j`` and ``g0`` the largest gradient of the data term at ``x = 0`` over the lobes and
channels (so ``mu`` is dimensionless: a fraction of the strongest lobe's pull), plus a ridge of :data:`RIDGE` of the
largest diagonal of the normal equations (overlapping lobes in float32 are otherwise rank-deficient). Finer
lobes enter only where the map's detail pays for them. An L2 fit of a light narrower than the lobes matches its
peak and so over-estimates its power (twice, for a point under one lobe: :func:`ibrush.lighting.model.fit_latlong`),
so the fit is finally scaled per channel to the map's power (lobes and fine region together). The result is
rendered as the engine renders a multi-scale solution
(:meth:`ibrush.solver.multiscale.MultiscaleSolver.engine_lighting`): the levels the PRT view resolves as lobes,
the finer ones rasterised into one grid-quadrature region light (:func:`~ibrush.solver.multiscale.fine_region`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import sphere
from ..lighting import srbf
from ..lighting.bases.lobes import LobeApproximation
from ..lighting.bases.maps import downsample
from ..lighting.model import Lighting
from .multiscale import LEVEL_COST, PRT_LEVELS, fine_region, lawson_hanson

#: rows of the map the dictionary is fitted to
FIT_HEIGHT = 64
#: dictionary levels of the map fit
MAP_LEVELS = (162, 642, 2562)
#: weight of the power price (module docstring); small: a map is a dense target, unlike a few strokes
MAP_MU = 1e-3
#: relative ridge of the normal equations (see :func:`fit_multiscale`)
RIDGE = 1e-6


def fit_multiscale(img, levels=MAP_LEVELS, mu: float = MAP_MU, height: int = FIT_HEIGHT) -> Lighting:
    """The engine lighting of the dictionary of ``levels`` fitted to ``img (H, 2H, 3)`` (module docstring)."""
    img = np.asarray(img, np.float64)
    small = downsample(img, height) if img.shape[0] > height else img
    h, w = small.shape[:2]
    dirs = sphere.latlong_pixel_directions(h, w).reshape(-1, 3)
    sw = np.sqrt(sphere.latlong_pixel_solid_angles(h, w).reshape(-1))
    Y = small.reshape(-1, 3)
    cs, bw, lv = [], [], []
    for i, count in enumerate(levels):
        c = sphere.icosphere_directions(int(count))
        cs.append(c)
        bw.append(np.full(len(c), srbf.lighting_bandwidth(int(count))))
        lv.append(np.full(len(c), i))
    C, B, LV = np.concatenate(cs), np.concatenate(bw), np.concatenate(lv)
    P = srbf.single_integral(B)
    A = (srbf.evaluate(dirs, C, B) * sw[:, None]).astype(np.float32)
    m = len(dirs)
    g0 = max(float(np.abs(A.T @ (Y * sw[:, None]).astype(np.float32)).max()) / m, 1e-300)
    lin = mu * g0 * LEVEL_COST ** LV * P / float(P.max())
    # a ridge of RIDGE x the largest diagonal of the normal equations: overlapping lobes in float32 are
    # otherwise numerically rank-deficient
    quad = np.full(len(C), RIDGE * float((A.astype(np.float64) ** 2).sum(0).max()) / m)
    X = np.zeros((len(C), 3))
    for c in range(3):
        X[:, c], _ = lawson_hanson(A, Y[:, c] * sw, lin, quad, scale=P)
    have = (P[:, None] * X).sum(0)
    want = (sw * sw) @ Y
    X *= np.where(have > 0, want / np.maximum(have, 1e-300), 0.0)[None, :]
    coarse = np.isin(LV, [i for i, n in enumerate(levels) if n in PRT_LEVELS])
    L = Lighting(C[coarse], B[coarse], X[coarse], name="multiscale map fit", n_base=int(coarse.sum()))
    fine = np.nonzero(~coarse & (X.max(1) > 0))[0]
    if len(fine):
        region = fine_region(C[fine], B[fine], X[fine])
        if region is not None:
            L.sharp.append(region)
    return L


@dataclass(frozen=True)
class MultiscaleBasis:
    """The multi-scale dictionary of ``levels`` fitted to the map (module docstring)."""

    levels: tuple = MAP_LEVELS
    mu: float = MAP_MU
    name = "multiscale"

    def fit(self, img) -> LobeApproximation:
        L = fit_multiscale(img, tuple(self.levels), float(self.mu))
        n_fine = sum(len(s.pixels) for s in L.sharp)
        setting = (f"levels {'/'.join(map(str, self.levels))}, mu {self.mu:g}: "
                   f"{int(np.count_nonzero(L.coeffs.any(1)))} lobes + {n_fine} fine-region pixels")
        return LobeApproximation(L, "multiscale", setting, dense=False)
