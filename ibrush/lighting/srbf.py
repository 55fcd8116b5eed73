"""Gaussian spherical radial basis functions (SRBFs).

``G(w; xi, lam) = exp(lam (w . xi - 1))``: peak 1 at ``w = xi``, bandwidth ``lam > 0``
(1/steradian-like units: larger is narrower). Centres ``xi`` are unit vectors ``(n, 3)``
in world space (+Y up); bandwidths are ``(n,)`` float64.

Closed forms used throughout (tested in tests/test_srbf.py):

* single integral   ``int G dw = 2 pi (1 - exp(-2 lam)) / lam``
* product integral  ``int G1 G2 dw = 2 pi (exp(r - l1 - l2) - exp(-r - l1 - l2)) / r``,
  ``r = |l1 xi1 + l2 xi2|`` (the paper's eq. 7, "spherical singular integral").
* variance          ``sigma^2 = 1 - (coth(2 lam) - 1 / (2 lam))`` (Narcowich & Ward).

Bandwidth rule for L-SRBFs (:func:`lighting_bandwidth`): the variance scales with the
solid angle each centre covers, ``sigma^2 = (2 pi / 40) * 162 / n``: 162 lobes get
``sigma^2 = 2 pi / 40`` (lam ~ 3.37), 642 get lam ~ 12.8, 2562 get lam ~ 50.8. With this
rule a constant coefficient on every lobe gives a sum that is flat to within ~0.1 %
(tested), so neighbouring lobes overlap enough for a smooth environment.
"""
from __future__ import annotations

import numpy as np

from ..core.cache import memoize
from ..core.store import cached_arrays, content_key

#: Variance of the transfer SRBFs (paper §4.1): pi / 40.
T_SRBF_VARIANCE = np.pi / 40.0
#: Variance of the default 162 L-SRBFs.
L_SRBF_VARIANCE_162 = 2.0 * np.pi / 40.0


def _lobes(centres, bandwidths) -> tuple[np.ndarray, np.ndarray]:
    """``(centres (m, 3), bandwidths (m,))`` as float64, a scalar bandwidth broadcast to every centre."""
    c = np.asarray(centres, dtype=np.float64)
    return c, np.broadcast_to(np.asarray(bandwidths, dtype=np.float64), (c.shape[0],))


def evaluate(directions, centres, bandwidths) -> np.ndarray:
    """SRBF values ``G(directions[k]; centres[j], bandwidths[j])``.

    Parameters
    ----------
    directions : (n, 3) unit vectors.
    centres : (m, 3) unit vectors.
    bandwidths : (m,) or scalar.

    Returns
    -------
    (n, m) float64.
    """
    d = np.asarray(directions, dtype=np.float64)
    c, lam = _lobes(centres, bandwidths)
    return np.exp(lam[None, :] * (d @ c.T - 1.0))


def single_integral(bandwidths) -> np.ndarray:
    """``int_S2 G(w; xi, lam) dw = 2 pi (1 - exp(-2 lam)) / lam`` (steradians)."""
    lam = np.asarray(bandwidths, dtype=np.float64)
    return 2.0 * np.pi * (-np.expm1(-2.0 * lam)) / lam


def product_integral(centres1, bandwidths1, centres2, bandwidths2) -> np.ndarray:
    """Matrix ``A[m, n] = int G(w; xi1_m, l1_m) G(w; xi2_n, l2_n) dw`` (paper eq. 7).

    Written as ``2 pi exp(r - l1 - l2) (1 - exp(-2 r)) / r`` so that it neither overflows
    for large bandwidths nor loses precision at ``r -> 0`` (limit ``4 pi exp(-l1 - l2)``).

    Returns
    -------
    (m, n) float64.
    """
    c1, l1 = _lobes(centres1, bandwidths1)
    c2, l2 = _lobes(centres2, bandwidths2)
    cosang = np.clip(c1 @ c2.T, -1.0, 1.0)
    r2 = l1[:, None] ** 2 + l2[None, :] ** 2 + 2.0 * l1[:, None] * l2[None, :] * cosang
    r = np.sqrt(np.maximum(r2, 0.0))
    small = r < 1e-8
    rs = np.where(small, 1.0, r)
    ratio = np.where(small, 2.0, -np.expm1(-2.0 * rs) / rs)
    return 2.0 * np.pi * np.exp(r - l1[:, None] - l2[None, :]) * ratio


def variance_from_bandwidth(bandwidth) -> np.ndarray:
    """``sigma^2 = 1 - (coth(2 lam) - 1 / (2 lam))``."""
    lam = np.asarray(bandwidth, dtype=np.float64)
    return 1.0 - (1.0 / np.tanh(2.0 * lam) - 1.0 / (2.0 * lam))


@memoize(256)
def bandwidth_from_variance(variance: float) -> float:
    """Invert :func:`variance_from_bandwidth` (monotone decreasing in lam) for ``0 < variance < 1``.

    >>> round(bandwidth_from_variance(np.pi / 40), 3)
    6.366
    """
    v = float(variance)
    if not 0.0 < v < 1.0:
        raise ValueError(f"SRBF variance must lie in (0, 1), got {v}")
    # brentq's root, kept in the content store by the variance: a process that only needs the bandwidths (every
    # engine's start) does not import scipy.optimize (~0.2 s quiet, seconds on a busy machine); the stored
    # value is brentq's own, bit for bit, so keys made of bandwidths (the reference cache) do not change
    def make():
        from scipy.optimize import brentq  # deferred (tests/test_layering.DEFERRED)

        return {"lam": np.array(brentq(lambda lam: variance_from_bandwidth(lam) - v, 1e-6, 1e7, xtol=1e-12, rtol=1e-14))}

    return float(cached_arrays("srbf-bandwidth", content_key({"bandwidth_from_variance": v}), make)[0]["lam"])


def lighting_bandwidth(count: int) -> float:
    """Bandwidth of ``count`` uniformly spread L-SRBFs (the rule in the module docstring)."""
    return bandwidth_from_variance(L_SRBF_VARIANCE_162 * 162.0 / float(count))


def transfer_bandwidth() -> float:
    """Bandwidth of the T-SRBFs: variance pi / 40, lam ~ 6.366 (paper §4.1)."""
    return bandwidth_from_variance(T_SRBF_VARIANCE)
