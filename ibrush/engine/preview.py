"""The shaded model the page shows at once, before the scene's visibility and BRDF tables exist.

:func:`unshadowed_radiance` is each vertex's diffuse radiance under a lighting with no shadowing at all:
``albedo / pi * E(n)``, ``E(n)`` the irradiance ``int L(w) max(0, n . w) dw`` of the lobe sum on the
``6 res^2`` cube-map texel directions (default res 8, the transfer's), each sharp light added as its power
times ``max(0, n . d)``. The albedo is the part's base colour (Mitsuba's ``reflectance`` /
``diffuse_reflectance`` / ``base_color``, through ``twosided``; 0.5 where the material has none, as a
conductor). It is a stand-in, not PRT: no visibility, no gloss; radiance in the lighting's units, linear RGB.
"""
from __future__ import annotations

import numpy as np

from ..geometry.sphere import cubemap_directions
from ..materials.albedo import BASE_KEY

#: the base-colour parameter of each Mitsuba BSDF type that has one
ALBEDO_KEY = {"diffuse": "reflectance", **BASE_KEY}


def base_albedo(bsdf: dict) -> np.ndarray:
    """``(3,)`` float64 diffuse base colour of a Mitsuba BSDF dict (see module docstring)."""
    while bsdf.get("type") == "twosided" and isinstance(bsdf.get("bsdf"), dict):
        bsdf = bsdf["bsdf"]
    v = bsdf.get(ALBEDO_KEY.get(bsdf.get("type"), ""), 0.5)
    if isinstance(v, dict):
        v = v.get("value", 0.5)
    try:
        return np.broadcast_to(np.asarray(v, float), (3,)).copy()
    except (TypeError, ValueError):  # a texture or something else not a colour
        return np.full(3, 0.5)


def unshadowed_radiance(scene, lighting, resolution: int = 8, chunk: int = 2048) -> np.ndarray:
    """``(n_vertices, 3)`` float32: the unshadowed diffuse radiance of every vertex (module docstring).

    ``chunk`` rows at a time: 2048 keeps each ``(chunk, 6 res^2)`` temporary at 6 MB, which the allocator reuses;
    at 16384 (50 MB, above glibc's largest mmap threshold) every chunk was a fresh mapping whose page faults cost
    more than the arithmetic (32k scan: 0.43-0.50 s, now 0.07-0.10 s; the result is the same to the bit)."""
    dirs, dw = cubemap_directions(resolution)
    L = lighting.evaluate_smooth(dirs) * dw[:, None]  # (D, 3) radiance x steradian
    N = np.asarray(scene.normals, np.float64)
    E = np.empty((len(N), 3))
    for s in range(0, len(N), chunk):
        E[s:s + chunk] = np.maximum(N[s:s + chunk] @ dirs.T, 0.0) @ L
    for x in lighting.sharp:
        E += np.maximum(N @ np.asarray(x.direction, float), 0.0)[:, None] * x.power()[None, :]
    albedo = np.stack([base_albedo(p.bsdf) for p in scene.parts])[scene.vertex_part]
    return (albedo / np.pi * E).astype(np.float32)
