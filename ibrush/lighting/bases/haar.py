"""Haar wavelets on a ``6 x N x N`` cube map, the lighting kept non-linearly (Ng, Ramamoorthi & Hanrahan 2003).

The map is resampled to the texels of a cube map of resolution ``N`` (a power of two; the texel order of
:func:`ibrush.geometry.sphere.cubemap_directions`, faces ``(6, N, N)`` row-major), power-preservingly
(:func:`~ibrush.lighting.bases.maps.cube_texels`). Each face gets the orthonormal 2-D Haar transform in its
non-standard form (:func:`forward`: at each level the ``s x s`` block of scaling coefficients becomes
``s/2 x s/2`` scaling coefficients ``(a + b + c + d) / 2`` and three details ``(a - b + c - d) / 2``,
``(a + b - c - d) / 2``, ``(a - b - c + d) / 2`` of each 2 x 2 block ``[[a, b], [c, d]]``, stored in the
top-right, bottom-left and bottom-right quarters; one scaling coefficient per face remains at ``[0, 0]``).

Non-linear approximation: of the ``6 N^2`` coefficients the ``k`` with the largest *area-weighted* magnitude
``|c_i|_RGB x area_i`` (``area_i`` = the texels under the wavelet's support; Ng et al.'s choice, which favours
coarse terms) are kept, the same ``k`` for the three channels. The transfer is kept at full resolution: its
transform on the same texels (the engine's transfer samples at cube-map resolution ``N``), of which relighting
reads the ``k`` kept entries. Since the transform is orthonormal, ``sum_i t_i l_i = sum_texels T dOmega L~``
with ``L~`` the map rebuilt from the kept terms: with all ``6 N^2`` terms it is exactly the texel quadrature of
the resampled map (tested).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...geometry import sphere
from .maps import cube_texels, latlong_of

#: sub-cells per lat-long pixel side when the approximation is given to Mitsuba (the texels' edges stay sharp)
ENV_SUPERSAMPLE = 4


def _check(n: int) -> int:
    n = int(n)
    if n < 1 or n & (n - 1):
        raise ValueError(f"the Haar cube-map resolution must be a power of two, got {n}")
    return n


def forward(x) -> np.ndarray:
    """Orthonormal non-standard 2-D Haar transform of the last two axes ``(..., N, N)`` (module docstring)."""
    a = np.array(x, dtype=np.float64, copy=True)
    s = _check(a.shape[-1])
    while s > 1:
        blk = a[..., :s, :s]
        p, q = blk[..., 0::2, 0::2], blk[..., 0::2, 1::2]
        r, t = blk[..., 1::2, 0::2], blk[..., 1::2, 1::2]
        h = s // 2
        out = np.empty_like(blk)
        out[..., :h, :h] = (p + q + r + t) * 0.5
        out[..., :h, h:] = (p - q + r - t) * 0.5
        out[..., h:, :h] = (p + q - r - t) * 0.5
        out[..., h:, h:] = (p - q - r + t) * 0.5
        a[..., :s, :s] = out
        s = h
    return a


def inverse(c) -> np.ndarray:
    """The inverse of :func:`forward`."""
    a = np.array(c, dtype=np.float64, copy=True)
    n = _check(a.shape[-1])
    s = 2
    while s <= n:
        h = s // 2
        A, B = a[..., :h, :h], a[..., :h, h:s]
        C, D = a[..., h:s, :h], a[..., h:s, h:s]
        out = np.empty(a.shape[:-2] + (s, s))
        out[..., 0::2, 0::2] = (A + B + C + D) * 0.5
        out[..., 0::2, 1::2] = (A - B + C - D) * 0.5
        out[..., 1::2, 0::2] = (A + B - C - D) * 0.5
        out[..., 1::2, 1::2] = (A - B - C + D) * 0.5
        a[..., :s, :s] = out
        s *= 2
    return a


def support_area(n: int) -> np.ndarray:
    """Texels under the support of each coefficient of an ``N x N`` face, ``(N, N)`` float64 (the layout of :func:`forward`)."""
    n = _check(n)
    area = np.empty((n, n))
    s = n
    while s > 1:
        h = s // 2
        a = float((n // h) ** 2)
        area[:h, h:s] = a
        area[h:s, :h] = a
        area[h:s, h:s] = a
        s = h
    area[0, 0] = float(n * n)
    return area


def transform_texels(values, n: int) -> np.ndarray:
    """Per-face transform of cube-map texel values ``(..., 6 N^2)`` -> coefficients ``(..., 6 N^2)`` (same layout)."""
    v = np.asarray(values)
    lead = v.shape[:-1]
    return forward(v.reshape(lead + (6, n, n))).reshape(lead + (6 * n * n,))


@dataclass
class HaarApproximation:
    """The ``k`` kept coefficients ``coeffs (k, 3)`` at flat indices ``kept (k,)`` (into ``(6, N, N)``) of an ``N``
    cube map (module docstring); ``texels (6 N^2, 3)`` is the map they rebuild."""

    n: int
    kept: np.ndarray
    coeffs: np.ndarray
    basis = "haar"
    lighting = None

    def __post_init__(self):
        self.n = _check(self.n)
        self.kept = np.asarray(self.kept, np.int64)
        self.coeffs = np.asarray(self.coeffs, np.float64).reshape(-1, 3)
        full = np.zeros((3, 6 * self.n * self.n))
        full[:, self.kept] = self.coeffs.T
        self.texels = inverse(full.reshape(3, 6, self.n, self.n)).reshape(3, -1).T

    @property
    def terms(self) -> int:
        return int(len(self.kept))

    @property
    def setting(self) -> str:
        total = 6 * self.n * self.n
        return f"6x{self.n}x{self.n}, {self.terms} of {total} ({100.0 * self.terms / total:.3g} %)"

    @property
    def transfer_resolution(self) -> int:
        return self.n

    @property
    def transfer_floats(self) -> int:
        return 6 * self.n * self.n

    def evaluate(self, directions) -> np.ndarray:
        return self.texels[sphere.cubemap_texel_of(directions, self.n)]

    def environment(self, height: int = 256):
        return latlong_of(self.evaluate, height, ENV_SUPERSAMPLE)

    def project(self, samples, directions, solid_angles) -> np.ndarray:
        s = np.asarray(samples)
        if s.shape[-1] != 6 * self.n * self.n:
            raise ValueError(f"Haar on 6 x {self.n}^2 needs the transfer on the same cube map, got {s.shape[-1]} "
                             "directions")
        out = np.empty((len(s), self.terms), np.float32)
        for a in range(0, len(s), 256):
            out[a:a + 256] = transform_texels(s[a:a + 256], self.n)[:, self.kept]
        return out

    def state(self) -> dict:
        return {"kind": "haar", "n": self.n, "kept": self.kept, "coeffs": self.coeffs}

    @classmethod
    def from_state(cls, st) -> "HaarApproximation":
        return cls(int(st["n"]), np.asarray(st["kept"]), np.asarray(st["coeffs"]))


def keep_largest(coeffs, n: int, k: int) -> np.ndarray:
    """Indices ``(k,)`` of the ``k`` largest area-weighted coefficients of ``coeffs (6 N^2, 3)`` (module docstring),
    in decreasing order (ties: the lower index first)."""
    w = np.linalg.norm(np.asarray(coeffs, np.float64), axis=1) * np.tile(support_area(n).ravel(), 6)
    order = np.argsort(-w, kind="stable")
    return order[: int(k)]


@dataclass(frozen=True)
class HaarBasis:
    """Haar wavelets on a ``6 x n x n`` cube map keeping ``k`` terms (or the ``fraction`` of ``6 n^2``)."""

    n: int
    k: int | None = None
    fraction: float | None = None
    name = "haar"

    def count(self) -> int:
        total = 6 * self.n * self.n
        if self.k is not None:
            return max(1, min(total, int(self.k)))
        return max(1, min(total, int(round(float(self.fraction) * total))))

    def fit(self, img) -> HaarApproximation:
        n = _check(self.n)
        c = transform_texels(cube_texels(img, n).T, n).T        # (6 n^2, 3)
        kept = keep_largest(c, n, self.count())
        return HaarApproximation(n, kept, c[kept])
