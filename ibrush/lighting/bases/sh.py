"""Real spherical harmonics: the lighting projected onto ``n^2`` of them (Sloan, Kautz & Snyder 2002).

Order ``n`` means the bands ``l = 0 .. n - 1``: ``n^2`` functions, index ``j = l^2 + l + m``. The real,
orthonormal harmonics on the unit sphere (``int Y_j Y_k dw = delta_jk``), without the Condon-Shortley phase:

    ``Y_l0 = K_l0 P_l(cos t)``,  ``Y_lm = sqrt 2 K_lm cos(m p) P_l^m(cos t)``,  ``Y_l,-m = sqrt 2 K_lm sin(m p) P_l^m(cos t)``

``K_lm = sqrt((2l + 1) / (4 pi) (l - m)! / (l + m)!)``, in ibrush's world frame: the pole ``t = 0`` is +Y (up)
and ``p = atan2(x, -z)`` the lat-long map's azimuth (:mod:`ibrush.geometry.sphere`).

The lighting's coefficients are the projection ``l_j = int L Y_j dw`` (a quadrature over the map's pixels,
:class:`~ibrush.lighting.bases.maps.MapSamples` at the map's own resolution), the transfer's the same
projection by the engine's quadrature (:meth:`~ibrush.lighting.bases.protocol.LinearApproximation.project`).
The truncated map rings: it goes negative around bright lights (Mitsuba then gets its positive and
negative parts, ``validation/bases.py``).

Analytic check (Ramamoorthi & Hanrahan 2001): the clamped cosine ``max(0, n . w)`` has the coefficients
``A_l Y_lm(n)`` with :func:`clamped_cosine_band` ``A_0 = pi``, ``A_1 = 2 pi / 3``, ``A_2 = pi / 4``, ``A_l = 0`` for
odd ``l > 1``.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import factorial

import numpy as np

from .maps import MapSamples
from .protocol import LinearApproximation

#: orders the study sweeps may use (bands 0 .. order - 1)
MAX_ORDER = 16


def _norms(order: int) -> np.ndarray:
    K = np.zeros((order, order))
    for l in range(order):
        for m in range(l + 1):
            K[l, m] = np.sqrt((2 * l + 1) / (4 * np.pi) * factorial(l - m) / factorial(l + m))
    return K


def real_sh(directions, order: int) -> np.ndarray:
    """``Y_j`` at ``directions (k, 3)`` (unit), ``(k, order^2)`` float64 (module docstring)."""
    if not 1 <= order <= MAX_ORDER:
        raise ValueError(f"SH order must be in 1..{MAX_ORDER}, got {order}")
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    x = np.clip(d[:, 1], -1.0, 1.0)                 # cos(theta), pole +Y
    phi = np.arctan2(d[:, 0], -d[:, 2])
    s = np.sqrt(np.maximum(0.0, 1.0 - x * x))
    K = _norms(order)
    out = np.empty((len(d), order * order))
    pmm = np.ones_like(x)
    for m in range(order):
        if m > 0:
            pmm = pmm * (2 * m - 1) * s             # P_m^m without the (-1)^m phase
        p_prev, p = np.zeros_like(x), pmm
        cm, sm = (np.cos(m * phi), np.sin(m * phi)) if m else (None, None)
        for l in range(m, order):
            if l == m + 1:
                p_prev, p = p, x * (2 * m + 1) * pmm
            elif l > m + 1:
                p_prev, p = p, ((2 * l - 1) * x * p - (l + m - 1) * p_prev) / (l - m)
            if m == 0:
                out[:, l * l + l] = K[l, 0] * p
            else:
                out[:, l * l + l + m] = np.sqrt(2.0) * K[l, m] * cm * p
                out[:, l * l + l - m] = np.sqrt(2.0) * K[l, m] * sm * p
    return out


def clamped_cosine_band(l: int) -> float:
    """``A_l`` of ``max(0, n . w) = sum_lm A_l Y_lm(n) Y_lm(w)`` (Ramamoorthi & Hanrahan 2001, eq. 8)."""
    if l == 0:
        return float(np.pi)
    if l == 1:
        return float(2.0 * np.pi / 3.0)
    if l % 2:
        return 0.0
    return float(2.0 * np.pi * (-1) ** (l // 2 - 1) / ((l + 2) * (l - 1))
                 * factorial(l) / (2 ** l * factorial(l // 2) ** 2))


@dataclass
class SHApproximation(LinearApproximation):
    """``order^2`` SH coefficients ``coeffs (order^2, 3)`` of a map (module docstring)."""

    order: int
    coeffs: np.ndarray
    basis = "sh"

    @property
    def setting(self) -> str:
        return f"order {self.order}"

    def functions(self, directions) -> np.ndarray:
        return real_sh(directions, self.order)

    def state(self) -> dict:
        return {"kind": "sh", "order": self.order, "coeffs": np.asarray(self.coeffs, np.float64)}

    @classmethod
    def from_state(cls, st) -> "SHApproximation":
        return cls(int(st["order"]), np.asarray(st["coeffs"], np.float64))


def project(samples: MapSamples, order: int) -> np.ndarray:
    """``int L Y_j dw`` by the quadrature ``samples``: ``(order^2, 3)``."""
    out = np.zeros((order * order, 3))
    w = samples.radiance * samples.solid_angles[:, None]
    for s in range(0, len(w), 65536):
        out += real_sh(samples.directions[s:s + 65536], order).T @ w[s:s + 65536]
    return out


@dataclass(frozen=True)
class SHBasis:
    """Spherical harmonics of ``order`` (bands ``0 .. order - 1``): the lighting projected at the map's resolution."""

    order: int
    name = "sh"

    def fit(self, img) -> SHApproximation:
        return SHApproximation(int(self.order), project(MapSamples.of(img), int(self.order)))
