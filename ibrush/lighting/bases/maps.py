"""A lat-long map as the bases see it: its pixels as a quadrature, resampled power-preservingly.

Every basis is fitted to the same map (Mitsuba's lat-long convention, :mod:`ibrush.geometry.sphere`; ``(H, 2H, 3)``
linear RGB radiance). Resampling here *splats*: each source pixel is cut into ``split x split`` cells of equal
solid angle and each cell's power (radiance x steradian) goes to the target pixel or cube texel holding its
direction, so the total power (a sun's included) is kept exactly and a target's radiance is the mean over its
area. The other way, :func:`latlong_of` turns any radiance function into a lat-long image by averaging it over
sub-cells of each pixel (a box filter: an approximation's sharp detail keeps its power in the map Mitsuba gets).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...geometry import sphere
from ..sharp import _cell_subsamples, latlong_pixel_of


@dataclass(frozen=True)
class MapSamples:
    """A map as a quadrature: ``directions (n, 3)``, ``solid_angles (n,)`` (sr, summing to 4 pi), ``radiance (n, 3)``."""

    directions: np.ndarray
    solid_angles: np.ndarray
    radiance: np.ndarray

    @classmethod
    def of(cls, img, height: int | None = None) -> "MapSamples":
        """The pixels of ``img`` (area-downsampled to ``height`` rows first when it has more)."""
        img = np.asarray(img, np.float64)
        if height is not None and img.shape[0] > height:
            img = downsample(img, height)
        H, W = img.shape[:2]
        return cls(sphere.latlong_pixel_directions(H, W).reshape(-1, 3),
                   sphere.latlong_pixel_solid_angles(H, W).reshape(-1), img.reshape(-1, 3))

    def power(self) -> np.ndarray:
        """``int L dw`` per channel, ``(3,)``."""
        return self.solid_angles @ self.radiance


def splat(img, index_of, n_targets: int, split: int = 2) -> np.ndarray:
    """Power ``(n_targets, 3)`` (radiance x sr) of ``img`` falling into each target: ``index_of(dirs (k, 3)) ->
    (k,)`` names the target of a direction; each source pixel is cut into ``split x split`` equal-solid-angle
    cells (module docstring)."""
    img = np.asarray(img, np.float64)
    H, W = img.shape[:2]
    flat = img.reshape(-1, 3)
    omega = sphere.latlong_pixel_solid_angles(H, W).reshape(-1) / (split * split)
    out = np.zeros((n_targets, 3))
    step = max(1, (1 << 20) // (split * split))
    for s in range(0, H * W, step):
        px = np.arange(s, min(H * W, s + step))
        sub = _cell_subsamples(px, H, W, split).reshape(-1, 3)
        idx = np.asarray(index_of(sub), np.int64)
        w = np.repeat(omega[px], split * split)
        rad = np.repeat(flat[px], split * split, axis=0)
        for c in range(3):
            out[:, c] += np.bincount(idx, weights=rad[:, c] * w, minlength=n_targets)
    return out


def cube_texels(img, res: int, split: int = 2) -> np.ndarray:
    """Mean radiance of ``img`` over each texel of a ``res`` cube map, ``(6 res^2, 3)`` float64, in the
    texel order of :func:`ibrush.geometry.sphere.cubemap_directions` (power-preserving, module docstring)."""
    _, omega = sphere.cubemap_directions(res)
    power = splat(img, lambda d: sphere.cubemap_texel_of(d, res), 6 * res * res, split)
    return power / omega[:, None]


def downsample(img, height: int, split: int = 2) -> np.ndarray:
    """``img`` area-averaged to ``height x 2 height`` (power-preserving, module docstring), float64."""
    W = 2 * int(height)
    power = splat(img, lambda d: latlong_pixel_of(d, int(height), W), int(height) * W, split)
    omega = sphere.latlong_pixel_solid_angles(int(height), W).reshape(-1)
    return (power / omega[:, None]).reshape(int(height), W, 3)


def latlong_of(evaluate, height: int = 256, supersample: int = 1) -> np.ndarray:
    """A lat-long image ``(height, 2 height, 3)`` float32 of the radiance function ``evaluate(dirs (k, 3)) -> (k, 3)``:
    each pixel the mean over ``supersample x supersample`` equal-solid-angle cells of it (1: the pixel centre)."""
    H, W = int(height), 2 * int(height)
    if supersample <= 1:
        return np.asarray(evaluate(sphere.latlong_pixel_directions(H, W).reshape(-1, 3)), np.float32).reshape(H, W, 3)
    s = int(supersample)
    out = np.empty((H * W, 3))
    step = max(1, (1 << 19) // (s * s))
    for a in range(0, H * W, step):
        px = np.arange(a, min(H * W, a + step))
        out[px] = np.asarray(evaluate(_cell_subsamples(px, H, W, s).reshape(-1, 3))).reshape(len(px), s * s, 3).mean(1)
    return out.astype(np.float32).reshape(H, W, 3)
