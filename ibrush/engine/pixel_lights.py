"""What the PRT image needs to shade the sharp lights at each pixel, as plain arrays, and the formula.

For a surface point ``p`` (unit shading normal ``n``, unit direction to the eye ``w_o``, part ``m``),
the sharp light ``s`` (:class:`ibrush.lighting.sharp.SharpLight`) adds ``U_s(p) v_s(p)``:

    ``U_s(p) = sum_q P_q f_m(w_q, w_o) max(0, n . w_q)``           (unshadowed, RGB)

    ``v_s(p) = sum_k y_k V(p, d_k) / sum_k y_k``,  ``y_k = Y(f_m(d_k, w_o)) max(0, n . d_k)``

* ``(w_q, P_q)``: the light's full quadrature (:func:`ibrush.engine.sharp_radiance.quadrature`, the
  per-vertex engine's own: a disc 16 equal-solid-angle directions, 64 past 1 degree; a region <= 128
  power-summed pixel clusters), world frame, ``P_q`` radiance x sr (RGB), summing to the light's power.
* ``f_m``: part ``m``'s BRDF (cosine excluded, 1/sr, RGB), the tabulated Mitsuba BRDF the per-vertex
  engine uses (:mod:`ibrush.materials.brdftable`: Rusinkiewicz coordinates in the local frame with z =
  ``n``, trilinear lookup, clamped at the table's edges), 0 where ``n . w <= 0``; a Lambertian part is its
  constant ``albedo / pi``.
* ``d_k``: shadow-ray directions drawn from the light's **equal-power table** (:attr:`PixelLight.table`,
  ``TABLE_SIZE`` directions; a uniform index is a power-weighted pick: a region's clusters repeated in
  proportion to their luminous power, a disc's cap covered by equal-solid-angle directions); ``V`` is 1
  when the ray from ``p`` (Mitsuba's ``spawn_ray`` offset) toward ``d_k`` meets nothing; ``Y`` the
  luminance. ``v_s`` is the share of the light's (BRDF x cosine weighted) power that reaches ``p``; it is 1
  wherever the light is unoccluded, so there ``U_s v_s`` is exactly the quadrature.
* How many rays and which light each goes to: ``K = min(MAX_SHADOW_RAYS, sum_s SHADOW_RAYS[kind_s])``
  rays per camera sample in all, stratified over the lights in proportion to ``Y(U_s(p))``: with the
  lights ordered regions shaded at the pixel first, ray ``k`` takes ``t_k = (k + xi_k) / K sum_s Y(U_s)``
  and goes to the light whose cumulative share holds it. Inside a region shaded at the pixel the same
  ``t_k`` picks the quadrature cluster whose cumulative contribution ``Y(P_q f_m cos)`` holds it (a second
  pass over the clusters), so the rays follow the light's contribution at ``p`` (its glossy lobe) and
  each weighs ``y_k = 1``; a disc or a per-vertex region draws uniformly from its table with the ``y_k``
  above. ``v_s`` uses the rays that went to ``s``; a light no ray went to takes the ratio over all rays,
  and 0 when no ray had a weight.

A light shaded **per vertex** (:attr:`PixelLight.per_vertex`: the multi-scale solver's "grid" regions,
whose 2,562-direction quadrature is too dear per pixel) replaces ``U_s(p)`` by the barycentric
interpolation of its per-vertex unshadowed radiance
(:meth:`ibrush.engine.sharp_radiance.SharpEngine.unshadowed`) and keeps the same ``v_s``.

:func:`unshadowed_at` is this module's reference of ``U_s`` in numpy (the tests check the Mitsuba
integrator of :mod:`ibrush.engine.pixel_shadows` against it; the web page's shader can be checked the same
way). Units: linear RGB radiance; directions world frame (+Y up), unit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.tonemap import luminance
from ..geometry import sphere
from ..lighting.sharp import SharpLight, cap_directions
from ..materials.brdftable import BRDFTable, half_diff_from_local
from .sharp_radiance import quadrature, uses_grid

#: shadow rays a light asks for per camera sample, by kind
SHADOW_RAYS = {"disc": 4, "region": 16}
#: shadow rays per camera sample in all, whatever the number of lights
MAX_SHADOW_RAYS = 64
#: entries of a light's equal-power direction table
TABLE_SIZE = 512
#: directions per camera sample of the smooth part's occlusion correction (:func:`smooth_table`; each
#: costs 4 shadow rays: from the pixel and from the hit triangle's 3 vertices)
SMOOTH_RAYS = 8
#: entries of the smooth part's equal-power direction table, and the cube-map resolution it is drawn from
SMOOTH_TABLE_SIZE = 4096
SMOOTH_TABLE_RES = 48


@dataclass(frozen=True)
class PixelLight:
    """One sharp light as the per-pixel shading takes it (module docstring)."""

    kind: str            # "disc" | "region"
    dirs: np.ndarray     # (Q, 3) float32 world unit quadrature directions (Q = 0 when per_vertex)
    power: np.ndarray    # (Q, 3) float32 their powers, radiance x sr
    table: np.ndarray    # (TABLE_SIZE, 3) float32 world unit shadow-ray directions, equal power
    per_vertex: bool     # U from the interpolated per-vertex unshadowed radiance
    rays: int            # shadow rays it asks for (SHADOW_RAYS)


def region_table(light: SharpLight, size: int = TABLE_SIZE) -> np.ndarray:
    """``(size, 3)`` world unit directions: the region's full quadrature clusters, each repeated in
    proportion to its luminous power (inverse CDF at ``(i + 0.5) / size``), so a uniform index is
    a power-weighted pick."""
    dirs, power = quadrature(light, "full")
    w = np.maximum(np.asarray(luminance(power), np.float64), 0.0)
    if w.sum() <= 0:
        w = np.ones(len(dirs))
    cdf = np.cumsum(w) / w.sum()
    idx = np.minimum(np.searchsorted(cdf, (np.arange(size) + 0.5) / size), len(dirs) - 1)
    return np.ascontiguousarray(dirs[idx], np.float32)


def shadow_table(light: SharpLight, size: int = TABLE_SIZE) -> np.ndarray:
    """The light's equal-power direction table ``(size, 3)`` float32: :func:`region_table` for a
    region, ``size`` equal-solid-angle directions over a disc's cap (its radiance is uniform)."""
    if light.kind == "disc":
        return np.ascontiguousarray(cap_directions(light.direction, light.radius, size), np.float32)
    return region_table(light, size)


def pixel_light(light: SharpLight, table_size: int = TABLE_SIZE) -> PixelLight:
    """The arrays of one light (module docstring)."""
    per_vertex = uses_grid(light, "full")
    if per_vertex:
        dirs, power = np.zeros((0, 3)), np.zeros((0, 3))
    else:
        dirs, power = quadrature(light, "full")
    return PixelLight(light.kind, np.ascontiguousarray(dirs, np.float32), np.ascontiguousarray(power, np.float32),
                      shadow_table(light, table_size), per_vertex, SHADOW_RAYS[light.kind])


@dataclass(frozen=True)
class SmoothTable:
    """The lobe sum as the smooth part's per-pixel occlusion correction draws it (:func:`smooth_table`):
    ``dirs (N, 3)`` float32 world unit directions and ``power (N, 3)`` float32 RGB radiance x sr, each
    entry of equal luminous power ``Y(sum power) / N``, so that ``sum_j power_j g(dirs_j)`` approximates
    ``int L_smooth(w) g(w) dw`` and a uniform index is a power-weighted pick."""

    dirs: np.ndarray
    power: np.ndarray

    @property
    def size(self) -> int:
        return len(self.dirs)


def smooth_table(lighting, size: int = SMOOTH_TABLE_SIZE, res: int = SMOOTH_TABLE_RES) -> SmoothTable | None:
    """The equal-power table of ``lighting``'s lobe sum (negative radiance clamped to 0), drawn by inverse
    CDF at ``(i + 0.5) / size`` over the texels of a ``res`` cube map (luminance x solid angle); each
    entry carries its texel's RGB radiance scaled to the common luminous power. ``None`` when the lobes
    hold no power (nothing to correct)."""
    d, w = sphere.cubemap_directions(res)
    L = np.maximum(lighting.evaluate_smooth(d), 0.0)
    y = np.maximum(np.asarray(luminance(L), np.float64), 0.0) * w
    total = y.sum()
    if not total > 0:
        return None
    cdf = np.cumsum(y) / total
    idx = np.minimum(np.searchsorted(cdf, (np.arange(size) + 0.5) / size), len(d) - 1)
    power = L[idx] * (total / size / np.asarray(luminance(L[idx]), np.float64))[:, None]
    return SmoothTable(np.ascontiguousarray(d[idx], np.float32), np.ascontiguousarray(power, np.float32))


def shadow_rays(lights) -> int:
    """Shadow rays per camera sample for ``lights`` (a list of :class:`PixelLight`): ``K`` of the module
    docstring."""
    return min(MAX_SHADOW_RAYS, sum(pl.rays for pl in lights)) if lights else 0


@dataclass(frozen=True)
class PartBRDF:
    """A part's BRDF for per-pixel shading: ``rgb (3,)`` float32 (1/sr) for a Lambertian part, else
    the tabulated ``table`` (:class:`ibrush.materials.brdftable.BRDFTable`: ``(90, 90, 180, 3)`` float32,
    cosine excluded, and how its samples sit: ``cell_centred``)."""

    rgb: np.ndarray | None
    table: BRDFTable | None

    @property
    def lambertian(self) -> bool:
        return self.table is None


def part_brdfs(engine) -> list[PartBRDF]:
    """One :class:`PartBRDF` per scene part, from the engine's tables (the per-vertex engine's own)."""
    out = []
    for t in engine.tables:
        if t.lambertian:
            out.append(PartBRDF(np.ascontiguousarray(t.data.reshape(-1, t.data.shape[-1])[0, :3], np.float32), None))
        else:
            out.append(PartBRDF(None, t))
    return out


def brdf_at(brdf: PartBRDF, normals, wo, wi) -> np.ndarray:
    """``f(w_i, w_o)`` ``(m, 3)`` float64 for world unit ``normals``, ``wo`` and ``wi`` ``(m, 3)``:
    the module docstring's ``f_m`` (0 where ``n . w_i <= 0`` or ``n . w_o <= 0``)."""
    normals, wo, wi = (np.asarray(x, np.float64).reshape(-1, 3) for x in (normals, wo, wi))
    ci = np.einsum("ij,ij->i", normals, wi)
    co = np.einsum("ij,ij->i", normals, wo)
    ok = (ci > 0) & (co > 0)
    if brdf.lambertian:
        f = np.broadcast_to(brdf.rgb.astype(np.float64), (len(wi), 3)).copy()
    else:
        s, t = sphere.tangent_frame(normals)
        loc = lambda w: np.stack([np.einsum("ij,ij->i", w, s), np.einsum("ij,ij->i", w, t),  # noqa: E731
                                  np.einsum("ij,ij->i", w, normals)], 1)
        f = brdf.table.lookup(*half_diff_from_local(loc(wi), loc(wo)))[..., :3].astype(np.float64)
    return np.where(ok[:, None], f, 0.0)


def unshadowed_at(points, normals, eye, parts, lights, brdfs) -> np.ndarray:
    """``U_s`` of the module docstring in numpy: ``(m, len(lights), 3)`` float64 at surface points
    ``(m, 3)`` with unit shading ``normals (m, 3)``, part indices ``parts (m,)``, seen from ``eye (3,)``,
    for :class:`PixelLight` ``lights`` (per-vertex lights give 0 here) and :func:`part_brdfs` ``brdfs``."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    N = np.asarray(normals, np.float64).reshape(-1, 3)
    wo = np.asarray(eye, np.float64)[None] - P
    wo /= np.maximum(np.linalg.norm(wo, axis=1, keepdims=True), 1e-30)
    parts = np.asarray(parts, np.int64).reshape(-1)
    out = np.zeros((len(P), len(lights), 3))
    for li, pl in enumerate(lights):
        for q in range(len(pl.dirs)):
            wi = np.broadcast_to(pl.dirs[q].astype(np.float64), P.shape)
            for pi, b in enumerate(brdfs):
                sel = parts == pi
                if sel.any():
                    f = brdf_at(b, N[sel], wo[sel], wi[sel])
                    cos = np.maximum(N[sel] @ pl.dirs[q].astype(np.float64), 0.0)
                    out[sel, li] += f * cos[:, None] * pl.power[q].astype(np.float64)
    return out
