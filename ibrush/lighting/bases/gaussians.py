"""Spherical Gaussians with free centres, widths and RGB amplitudes fitted to the map (``n`` lobes).

A lobe is ibrush's SRBF ``G(w; xi, lam) = exp(lam (w . xi - 1))`` (:mod:`ibrush.lighting.srbf`) with its own
centre and bandwidth; the map ``L~(w) = sum_j a_j G_j(w)``, ``a_j >= 0``.

Fit (:class:`GaussianBasis`, deterministic): the map area-averaged to :data:`FIT_HEIGHT` rows (power-preserving,
:func:`~ibrush.lighting.bases.maps.downsample`); lobes placed one at a time at the centre and bandwidth that
remove the most residual energy (a matched filter: ``<R, G>^2 / <G, G>`` over the centres of
:data:`CANDIDATES` icosphere directions and the residual's brightest pixel, and every bandwidth of
:data:`INIT_BANDWIDTHS`; placing a lobe at the brightest pixel alone put every lobe on the sun), all
amplitudes re-solved by NNLS after each; then every centre, bandwidth and amplitude refined together by
``scipy.optimize.least_squares`` (trust-region reflective, analytic Jacobian) on the solid-angle-weighted L2
error over the pixels (the map norm), and the amplitudes solved once more. The L2 error is taken between the
map and the lobe sum both *blurred* by a normalised Gaussian of bandwidth ``lam_b = max_bandwidth / BLUR``
(as :func:`ibrush.lighting.model.fit_latlong` band-limits its fit): unblurred, a 0.5 degree sun is one pixel
that no lobe matches, its residual keeps the most energy and every lobe goes to it. A blurred lobe is again a
Gaussian, ``G(lam) * K(lam_b) = (mu / lam) G(mu)``, ``mu = lam lam_b / (lam + lam_b)`` (small-angle rule), so
the fit runs on ``mu <= MAX_BLURRED lam_b`` and converts back; a sun becomes one narrow lobe, its power kept.
Measured on the generated sun and sky (64 rows): the blurred map's relative L2 error is 5.0 % with 5 lobes and
6.0 % with 13 (:data:`MAX_EVALUATIONS` stops the 91-parameter refinement early).

Transfer: ``t_xj = sum_d T_x(d) dOmega_d G_j(d) s_j`` with ``s_j = int G_j / sum_d G_j(d) dOmega_d``: each lobe's
column is scaled so the quadrature integrates the lobe to its closed-form power (a lobe narrower than the
transfer texels would otherwise gain or lose power between their centres; ``s_j`` is 1 to 1e-3 for lobes a
few texels wide). The lobes move with the map, so a lighting change projects the transfer again (the study
reports that time). The map Mitsuba gets is rasterised with the same per-lobe power normalisation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...core.tonemap import luminance
from ...geometry import sphere
from .. import srbf
from .maps import downsample
from .protocol import LinearApproximation

#: rows of the map the lobes are fitted to (its pixels are the fit's quadrature)
FIT_HEIGHT = 64
#: bandwidths tried when a lobe is placed
INIT_BANDWIDTHS = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)
MIN_BANDWIDTH = 0.25
#: the fit compares the map and the lobes blurred by a normalised Gaussian of bandwidth max_bandwidth / BLUR
BLUR = 4.0
#: bound of a blurred lobe's bandwidth, as a fraction of the blur's (a fitted lobe is then at most 1 / (1 - this)
#: times the blur's bandwidth: a blurred sun is matched by one lobe)
MAX_BLURRED = 0.95
#: icosphere directions tried as the centre of a new lobe (besides the residual's brightest pixel)
CANDIDATES = 642
#: function evaluations of the joint refinement
MAX_EVALUATIONS = 40


def max_bandwidth(height: int = FIT_HEIGHT) -> float:
    """The narrowest lobe a ``height``-row fitting grid resolves: ``1 / lam`` = a pixel's angle squared."""
    return float(((height - 1) / np.pi) ** 2)


def _scales(dirs, omega, centres, bandwidths) -> np.ndarray:
    """``s_j = int G_j / sum_d G_j(d) dOmega_d`` (module docstring), ``(n,)``."""
    q = omega @ srbf.evaluate(dirs, centres, bandwidths)
    return np.where(q > 0, srbf.single_integral(bandwidths) / np.maximum(q, 1e-300), 1.0)


@dataclass
class GaussianApproximation(LinearApproximation):
    """``n`` lobes: ``centres (n, 3)``, ``bandwidths (n,)``, amplitudes ``coeffs (n, 3)`` (module docstring)."""

    centres: np.ndarray
    bandwidths: np.ndarray
    coeffs: np.ndarray
    basis = "sg"

    @property
    def setting(self) -> str:
        return f"{self.terms} lobes"

    def functions(self, directions) -> np.ndarray:
        return srbf.evaluate(directions, self.centres, self.bandwidths)

    def project(self, samples, directions, solid_angles) -> np.ndarray:
        K = self.functions(directions) * _scales(directions, solid_angles, self.centres, self.bandwidths)[None, :]
        return np.asarray(samples, np.float32) @ K.astype(np.float32)

    def environment(self, height: int = 256):
        H, W = int(height), 2 * int(height)
        d = sphere.latlong_pixel_directions(H, W).reshape(-1, 3)
        w = sphere.latlong_pixel_solid_angles(H, W).reshape(-1)
        a = self.coeffs * _scales(d, w, self.centres, self.bandwidths)[:, None]
        out = np.empty((len(d), 3))
        for s in range(0, len(d), 16384):
            out[s:s + 16384] = srbf.evaluate(d[s:s + 16384], self.centres, self.bandwidths) @ a
        return out.astype(np.float32).reshape(H, W, 3)

    def state(self) -> dict:
        return {"kind": "sg", "centres": self.centres, "bandwidths": self.bandwidths, "coeffs": self.coeffs}

    @classmethod
    def from_state(cls, st) -> "GaussianApproximation":
        return cls(np.asarray(st["centres"], np.float64), np.asarray(st["bandwidths"], np.float64),
                   np.asarray(st["coeffs"], np.float64))


def _amplitudes(G, sw, L) -> np.ndarray:
    """Non-negative amplitudes ``(n, 3)`` minimising ``|sw (G a - L)|`` per channel."""
    from scipy.optimize import nnls

    A = G * sw[:, None]
    return np.stack([nnls(A, L[:, c] * sw, maxiter=50 * max(G.shape[1], 1))[0] for c in range(3)], 1)


def _initial(dirs, sw, L, n, lam_max):
    omega = sw * sw
    cands = np.array([b for b in INIT_BANDWIDTHS if b <= lam_max] + [lam_max])
    C, B = np.zeros((0, 3)), np.zeros(0)
    R = L.copy()
    a = np.zeros((0, 3))
    ico = sphere.icosphere_directions(CANDIDATES)
    for _ in range(n):
        Rp = np.maximum(R, 0.0) * omega[:, None]
        centres = np.vstack([ico, dirs[int(np.argmax(luminance(np.maximum(R, 0.0))))]])
        best = (-1.0, None, None)
        for lam in cands:
            gr = srbf.evaluate(dirs, centres, lam).T @ Rp                  # (candidates, 3) <R, G>
            gain = (gr ** 2).sum(1) / srbf.single_integral(2.0 * lam)
            j = int(np.argmax(gain))
            if gain[j] > best[0]:
                best = (float(gain[j]), centres[j], lam)
        C = np.vstack([C, best[1]])
        B = np.append(B, best[2])
        Gall = srbf.evaluate(dirs, C, B)
        a = _amplitudes(Gall, sw, L)
        R = L - Gall @ a
    return C, B, a


def fit_gaussians(img, n: int, height: int = FIT_HEIGHT, max_nfev: int = MAX_EVALUATIONS) -> GaussianApproximation:
    """``n`` free spherical Gaussians fitted to ``img (H, 2H, 3)`` (module docstring)."""
    from scipy.optimize import least_squares

    small = downsample(img, height) if img.shape[0] > height else np.asarray(img, np.float64)
    h, w = small.shape[:2]
    dirs = sphere.latlong_pixel_directions(h, w).reshape(-1, 3)
    sw = np.sqrt(sphere.latlong_pixel_solid_angles(h, w).reshape(-1))
    lam_b = max_bandwidth(h) / BLUR
    L = _blurred(dirs, sw * sw, small.reshape(-1, 3), lam_b)
    lam_max = MAX_BLURRED * lam_b          # blurred lobes: mu = lam lam_b / (lam + lam_b) < lam_b
    C, B, a = _initial(dirs, sw, L, int(n), lam_max)
    P = len(dirs)

    def unpack(x):
        x = x.reshape(-1, 7)
        return x[:, :3], x[:, 3], x[:, 4:]

    def model(x):
        xi, loglam, amp = unpack(x)
        nrm = np.linalg.norm(xi, axis=1)
        c = xi / nrm[:, None]
        lam = np.exp(loglam)
        cosang = dirs @ c.T                                                 # (P, n)
        G = np.exp(lam[None, :] * (cosang - 1.0))
        return c, nrm, lam, cosang, G, amp

    def residual(x):
        _, _, _, _, G, amp = model(x)
        return ((G @ amp - L) * sw[:, None]).T.ravel()                      # channel-major (3 P,)

    def jacobian(x):
        c, nrm, lam, cosang, G, amp = model(x)
        m = len(lam)
        J = np.zeros((3, P, m, 7))
        swG = sw[:, None] * G                                               # (P, n)
        dlog = swG * lam[None, :] * (cosang - 1.0)                          # d/dloglam of sw G
        # d/dxi of sw G: sw G lam (d - (d.c) c) / |xi|
        perp = dirs[:, None, :] - cosang[:, :, None] * c[None, :, :]        # (P, n, 3)
        dxi = (swG * lam[None, :] / nrm[None, :])[:, :, None] * perp        # (P, n, 3)
        for ch in range(3):
            J[ch, :, :, :3] = amp[None, :, ch, None] * dxi
            J[ch, :, :, 3] = amp[None, :, ch] * dlog
            J[ch, :, :, 4 + ch] = swG
        return J.reshape(3 * P, m * 7)

    x0 = np.concatenate([C, np.log(B)[:, None], a], 1).ravel()
    lo = np.tile([-np.inf] * 3 + [np.log(MIN_BANDWIDTH)] + [0.0] * 3, len(B))
    hi = np.tile([np.inf] * 3 + [np.log(lam_max)] + [np.inf] * 3, len(B))
    x0 = np.clip(x0, lo, hi)
    res = least_squares(residual, x0, jac=jacobian, bounds=(lo, hi), method="trf", x_scale="jac",
                        max_nfev=int(max_nfev), xtol=1e-8, ftol=1e-8)
    c, _, mu, _, G, _ = model(res.x)
    b = _amplitudes(G, sw, L)
    lam = mu * lam_b / (lam_b - mu)        # the lobes before the blur (small-angle rule, module docstring)
    return GaussianApproximation(c, lam, b * (lam / mu)[:, None])


def _blurred(dirs, omega, L, lam_b) -> np.ndarray:
    """``L (P, 3)`` on the pixels ``dirs`` convolved with the normalised Gaussian ``K(w) = G(w; ., lam_b) / int G``."""
    out = np.empty_like(L)
    wl = L * omega[:, None]
    for s in range(0, len(dirs), 2048):
        out[s:s + 2048] = np.exp(lam_b * (dirs[s:s + 2048] @ dirs.T - 1.0)) @ wl
    return out / srbf.single_integral(lam_b)


@dataclass(frozen=True)
class GaussianBasis:
    """``n`` free spherical Gaussians fitted to the map (module docstring)."""

    n: int
    name = "sg"

    def fit(self, img) -> GaussianApproximation:
        return fit_gaussians(img, int(self.n))
