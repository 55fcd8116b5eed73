"""A sharp light as a few compact parts, each of which one shadow map can stand for (the page's
per-pixel shadows of lamp regions and wide discs, ``web.state.Display.shadow_suns``).

A shadow map is drawn along one direction and filtered over a disc of the light's angular radius
(PCSS); that is a good shadow for a light that is compact around that direction, not for a lamp region
spread over the sky. So a region is split by a spherical k-means on its pixels' directions (weighted by
luminous power, deterministic: the first centre is the power-weighted mean, each next one the pixel
of the most power times distance from the centres so far, then Lloyd steps) into the fewest parts, at most ``max_parts``, whose
equivalent radius is at most ``max_radius``; a disc is one part. Each part is a
:class:`~ibrush.lighting.sharp.SharpLight` of its own (a region of the same map, its pixels, rotation
and quadrature), so the parts' radiance sums to the light's.

The **equivalent radius** of a part is the angular radius of the disc with the same second moment of
the angle from its mean direction: a disc of radius ``r`` has ``E[theta^2] = r^2 / 2``, so
``r_eq = sqrt(2 E[theta^2])`` with ``E`` weighted by luminous power and a pixel cell of solid angle
``dw`` adding ``dw / 6`` (a square cell's own spread). Radians throughout; directions are world
unit vectors toward the light.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.tonemap import luminance
from .sharp import SharpLight

#: Lloyd steps of the spherical k-means
LLOYD_STEPS = 8
#: when no split into at most ``max_parts`` has every part compact, :func:`split` takes the fewest parts
#: whose compact ones carry at least 1 - this of the most power any of those splits' compact parts carry
COVER_TOLERANCE = 0.02


@dataclass
class ShadowPart:
    """One part: ``light`` (a disc, or a region of the original's map), ``direction (3,)`` its
    power-weighted mean direction, ``radius`` its equivalent radius (radians), ``share`` its
    fraction of the original light's luminous power."""

    light: SharpLight
    direction: np.ndarray
    radius: float
    share: float


def _moments(d, w, dw):
    """Power-weighted mean direction and equivalent radius of directions ``d (m, 3)`` with weights
    ``w (m,)`` and cell solid angles ``dw (m,)``."""
    c = (d * w[:, None]).sum(0)
    n = np.linalg.norm(c)
    c = c / n if n > 1e-12 else d[np.argmax(w)]
    th = np.arccos(np.clip(d @ c, -1.0, 1.0))
    e2 = float(((th**2 + dw / 6.0) * w).sum() / max(w.sum(), 1e-300))
    return c, float(np.sqrt(2.0 * e2))


def _kmeans(d, w, k):
    """Labels ``(m,)`` of a deterministic weighted spherical k-means of ``d (m, 3)`` into ``k``."""
    c0, _ = _moments(d, w, np.zeros(len(d)))
    centres = [c0]
    while len(centres) < k:  # the pixel of most power x distance from the centres so far (not a dim outlier)
        far = np.argmax(w * (1.0 - np.max(d @ np.array(centres).T, axis=1)))
        centres.append(d[far])
    C = np.array(centres)
    lab = np.argmax(d @ C.T, axis=1)
    for _ in range(LLOYD_STEPS):
        for j in range(k):
            sel = lab == j
            if sel.any():
                s = (d[sel] * w[sel, None]).sum(0)
                if np.linalg.norm(s) > 1e-12:
                    C[j] = s / np.linalg.norm(s)
        new = np.argmax(d @ C.T, axis=1)
        if (new == lab).all():
            break
        lab = new
    return lab


def split(light: SharpLight, max_parts: int, max_radius: float) -> list[ShadowPart]:
    """``light`` as at most ``max_parts`` :class:`ShadowPart`, brightest first: the fewest parts
    whose equivalent radii are all at most ``max_radius`` (module docstring); when ``max_parts``
    are not enough (a dim wide tail around a bright core), the split into the fewest parts whose
    compact ones carry nearly the most power (:data:`COVER_TOLERANCE`), parts wider than
    ``max_radius`` left out (the caller keeps those per vertex). A disc is one part of its own radius (left out when wider)."""
    if max_parts < 1:
        return []
    if light.kind == "disc":
        return [ShadowPart(light, light.direction.copy(), light.radius, 1.0)] if light.radius <= max_radius else []
    d = light.pixel_directions()
    dw = light.pixel_solid_angles()
    w = np.maximum(luminance(light.radiance), 0.0) * dw
    total = max(float(w.sum()), 1e-300)
    tried = []
    for k in range(1, min(max_parts, len(d)) + 1):
        lab = _kmeans(d, w, k)
        parts = []
        for j in range(lab.max() + 1):
            sel = np.flatnonzero(lab == j)
            if len(sel) == 0 or w[sel].sum() <= 0:
                continue
            c, r = _moments(d[sel], w[sel], dw[sel])
            parts.append((sel, c, r))
        if all(r <= max_radius for _, _, r in parts):
            break
        tried.append((sum(float(w[sel].sum()) for sel, _, r in parts if r <= max_radius), parts))
    else:  # no split has every part compact: the fewest parts whose compact ones carry (nearly) the most power
        best = max(t for t, _ in tried) if tried else 0.0
        parts = next(p for t, p in tried if t >= (1.0 - COVER_TOLERANCE) * best) if tried else []
    out = []
    for sel, c, r in parts:
        if r > max_radius:
            continue
        sub = SharpLight("region", radiance=light.radiance[sel], name=light.name, height=light.height,
                         width=light.width, pixels=light.pixels[sel], rotation=light.rotation,
                         quadrature=light.quadrature)
        out.append(ShadowPart(sub, c, r, float(w[sel].sum() / total)))
    out.sort(key=lambda p: -p.share)
    return out


def cosine_vectors(light: SharpLight) -> np.ndarray:
    """``(3, 3)``: row ``c`` is ``int L_c(w) w dw`` over ``light`` (radiance x sr): the Lambertian
    unshadowed irradiance of channel ``c`` at a normal ``n`` that sees all of it is ``n . row_c``, exact for
    a spread part whatever its colour varies with (``power x max(0, n . direction)`` is not: on the
    multi-scale statue's ground, under a region whose bluer pixels lie higher, that was 6 % short in blue).
    A disc: ``power x direction x (1 + cos r) / 2`` (the mean of ``w`` over a uniform cap)."""
    if light.kind == "disc":
        return np.outer(light.power(), light.direction) * (1.0 + np.cos(light.radius)) / 2.0
    return (light.radiance * light.pixel_solid_angles()[:, None]).T @ light.pixel_directions()
