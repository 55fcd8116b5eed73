"""Tabulated isotropic BRDFs, shared by :mod:`ibrush.materials.bsdf` (analytic Mitsuba BSDFs) and
:mod:`ibrush.materials.merl` (measured MERL files): the Rusinkiewicz half/difference coordinates, the
table and its lookups, Mitsuba's ``bsdf.eval`` on local-frame direction pairs.

The isotropic BRDF ``R(w_i, w_o)`` (cosine EXCLUDED) is tabulated on the half/difference
parameterisation MERL measured BRDFs use:

* ``theta_h`` in [0, pi/2], 90 samples, non-uniform: ``theta_h = (x / 90)^2 * pi / 2``,
* ``theta_d`` in [0, pi/2], 90 uniform samples,
* ``phi_d``  in [0, pi),   180 uniform samples (reciprocity folds [pi, 2 pi) onto it),

cell-centred (``x = i + 0.5``) for tabulated analytic BSDFs, grid-aligned (``x = i``) for MERL
files; lookups are trilinear. A table is ``(90, 90, 180, 3)`` float32, linear RGB, units 1/sr.
Local frame: z is the shading normal, directions point away from the surface.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.backend import drjit, mitsuba

TABLE_SHAPE = (90, 90, 180)


# --------------------------------------------------------------------------- coordinates
def half_diff_from_local(wi, wo):
    """Rusinkiewicz ``(theta_h, theta_d, phi_d)`` of local-frame unit vectors ``(..., 3)`` (z = normal).

    ``phi_d`` is folded into [0, pi) by reciprocity. Angles in radians.
    """
    wi = np.asarray(wi)
    wo = np.asarray(wo)
    h = wi + wo
    h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-12)
    hx, hy, hz = h[..., 0], h[..., 1], h[..., 2]
    st = np.sqrt(hx * hx + hy * hy)
    safe = st > 1e-9
    cp = np.where(safe, hx / np.where(safe, st, 1), 1.0)
    sp = np.where(safe, hy / np.where(safe, st, 1), 0.0)
    x, y, z = wi[..., 0], wi[..., 1], wi[..., 2]
    x1 = x * cp + y * sp
    y1 = -x * sp + y * cp
    ct = hz
    dx = x1 * ct - z * st
    dz = x1 * st + z * ct
    theta_h = np.arccos(np.clip(hz, -1, 1))
    theta_d = np.arccos(np.clip(dz, -1, 1))
    phi_d = np.mod(np.arctan2(y1, dx), np.pi)
    return theta_h, theta_d, phi_d


def local_from_half_diff(theta_h, theta_d, phi_d):
    """Inverse of :func:`half_diff_from_local` with ``phi_h = 0``: ``(wi, wo)`` each ``(..., 3)``."""
    sd = np.sin(theta_d)
    d = np.stack([sd * np.cos(phi_d), sd * np.sin(phi_d), np.cos(theta_d)], -1)
    ch, sh = np.cos(theta_h), np.sin(theta_h)
    wi = np.stack([d[..., 0] * ch + d[..., 2] * sh, d[..., 1], -d[..., 0] * sh + d[..., 2] * ch], -1)
    h = np.stack([sh, np.zeros_like(sh), ch], -1)
    wo = 2 * np.sum(wi * h, -1, keepdims=True) * h - wi
    return wi, wo


def table_coords_dr(light, view, shape, cell_centred: bool):
    """Dr.Jit version of :meth:`BRDFTable.coords` for local-frame ``mi.Vector3f`` pairs: the
    ``Texture3f`` position ``(u_phi_d, u_theta_d, u_theta_h)`` in [0, 1]^3 of the table texel
    grid (``shape = (n_h, n_d, n_phi)``), light playing ``wi``. ``theta_h`` by ``atan2`` (exact near
    the mirror direction, where ``acos`` of a float32 loses ~0.02 degrees). Used by the PRT
    engine's per-view kernel and by the MERL Mitsuba plugin, so both index the table alike."""
    dr, mi = drjit(), mitsuba()
    h = dr.normalize(light + view)
    st = dr.sqrt(dr.maximum(h.x * h.x + h.y * h.y, 0.0))
    safe = st > 1e-9
    inv = dr.select(safe, dr.rcp(dr.select(safe, st, 1.0)), 0.0)
    cp = dr.select(safe, h.x * inv, 1.0)
    sp = dr.select(safe, h.y * inv, 0.0)
    x1 = light.x * cp + light.y * sp
    y1 = -light.x * sp + light.y * cp
    dx = x1 * h.z - light.z * st
    dz = x1 * st + light.z * h.z
    theta_h = dr.atan2(st, h.z)
    theta_d = dr.acos(dr.clip(dz, -1.0, 1.0))
    phi = dr.atan2(y1, dx)
    phi = dr.select(phi < 0, phi + dr.pi, phi)
    phi = dr.select(phi >= dr.pi, phi - dr.pi, phi)
    nh, nd, npd = shape
    uh = dr.sqrt(dr.clip(theta_h * (2.0 / dr.pi), 0.0, 1.0))
    ud = dr.clip(theta_d * (2.0 / dr.pi), 0.0, 1.0)
    up = dr.clip(phi / dr.pi, 0.0, 1.0)
    if not cell_centred:  # grid-aligned samples (MERL): sample i sits at u = i / n
        uh, ud, up = uh + 0.5 / nh, ud + 0.5 / nd, up + 0.5 / npd
    return mi.Point3f(up, ud, uh)


# --------------------------------------------------------------------------- table
@dataclass
class BRDFTable:
    """A tabulated isotropic BRDF (see module docstring). ``data``: (90, 90, 180, 3) float32, 1/sr."""

    data: np.ndarray
    cell_centred: bool = True
    lambertian: bool = False  # exactly view independent (constant table)
    #: :meth:`color_components` at its default ``rtol``, when known already (read with the table from the store)
    components: tuple | None = field(default=None, repr=False, compare=False)

    def coords(self, theta_h, theta_d, phi_d):
        nh, nd, npd = self.data.shape[:3]
        off = 0.5 if self.cell_centred else 0.0
        xh = np.sqrt(np.clip(theta_h, 0, np.pi / 2) / (np.pi / 2)) * nh - off
        xd = np.clip(theta_d, 0, np.pi / 2) / (np.pi / 2) * nd - off
        xp = np.clip(phi_d, 0, np.pi) / np.pi * npd - off
        return xh, xd, xp

    def lookup(self, theta_h, theta_d, phi_d) -> np.ndarray:
        """Trilinear lookup, returns ``(..., C)`` float32 values (C = channels of ``data``, cosine excluded)."""
        shape = self.data.shape
        xs = self.coords(theta_h, theta_d, phi_d)
        i0, fr = [], []
        for x, n in zip(xs, shape[:3]):
            x = np.clip(x, 0, n - 1)
            lo = np.minimum(np.floor(x).astype(np.int32), n - 2)
            i0.append(lo)
            fr.append((x - lo).astype(np.float32))
        out = 0
        flat = self.data.reshape(-1, shape[3])
        s1, s2 = shape[1] * shape[2], shape[2]
        for a in (0, 1):
            wa = fr[0] if a else 1 - fr[0]
            for b in (0, 1):
                wb = fr[1] if b else 1 - fr[1]
                for c in (0, 1):
                    wc = fr[2] if c else 1 - fr[2]
                    idx = (i0[0] + a) * s1 + (i0[1] + b) * s2 + (i0[2] + c)
                    out = out + (wa * wb * wc)[..., None] * flat[idx]
        return out

    def eval_local(self, wi, wo) -> np.ndarray:
        """BRDF x cos(theta_o) for local-frame pairs ``(..., 3)`` (compare with ``bsdf.eval``)."""
        th, td, pd = half_diff_from_local(wi, wo)
        ok = (np.asarray(wi)[..., 2] > 0) & (np.asarray(wo)[..., 2] > 0)
        return np.where(ok[..., None], self.lookup(th, td, pd) * np.asarray(wo)[..., 2:3], 0.0)

    def color_components(self, rtol: float = 1e-5):
        """Split the RGB table into ``k <= 3`` scalar tables times RGB colors (SVD over channels).

        Returns ``(tables (k, 90, 90, 180) float32, colors (k, 3) float64)`` with
        ``data ~= sum_k tables[k][..., None] * colors[k]`` (exact when all 3 are kept).
        """
        if self.components is not None and rtol == 1e-5:
            return self.components
        flat = self.data.reshape(-1, 3).astype(np.float64)
        u, s, vt = np.linalg.svd(flat, full_matrices=False)
        k = max(1, int((s > rtol * s[0]).sum())) if s[0] > 0 else 1
        tables = (u[:, :k] * s[:k]).T.reshape((k,) + self.data.shape[:3]).astype(np.float32)
        return tables, vt[:k]


def eval_mitsuba(bsdf_obj, wi, wo, component: int | None = None) -> np.ndarray:
    """``bsdf.eval`` (includes cos(theta_o)) on local-frame pairs ``(n, 3)`` -> ``(n, 3)``; with
    ``component`` only that lobe of the BSDF (``BSDFContext.component``: roughplastic's 0 is the
    specular lobe, 1 the diffuse one)."""
    mi = mitsuba()
    dr = drjit()
    n = len(wi)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(np.ascontiguousarray(wi, np.float32).T)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.n = mi.Normal3f(0, 0, 1)
    si.uv = mi.Point2f(0.5, 0.5)
    ctx = mi.BSDFContext()
    if component is not None:
        ctx.component = int(component)
    f = bsdf_obj.eval(ctx, si, mi.Vector3f(np.ascontiguousarray(wo, np.float32).T))
    return np.array(f, np.float64).T


def random_hemisphere_pairs(n: int, seed: int = 0, min_cos: float = 0.0):
    """``(wi, wo)``: ``n`` pairs of local-frame unit vectors ``(n, 3)``, each uniform in
    ``cos(theta)`` over ``[min_cos, 1]`` and in azimuth (for table-versus-reference checks)."""
    rng = np.random.default_rng(seed)

    def hemi(k):
        z = rng.uniform(min_cos, 1.0, k)
        ph = rng.uniform(0, 2 * np.pi, k)
        r = np.sqrt(1 - z * z)
        return np.stack([r * np.cos(ph), r * np.sin(ph), z], 1)

    return hemi(n), hemi(n)
