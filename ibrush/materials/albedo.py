"""Directional albedos and diffuse-part factors of Mitsuba BSDFs, by deterministic quadrature of
Mitsuba's own ``bsdf.eval`` (no Monte Carlo): what another renderer's material needs to reproduce
Mitsuba's models (the Blender export, :mod:`ibrush.io.blender_materials`).

Local frame: z is the shading normal; ``mu = cos(theta)``. Albedos include the cosine of the
outgoing direction: ``a(mu_i) = int f(w_i, w_o) cos(theta_o) dw_o`` (per RGB channel).

* The *diffuse part* of ``roughplastic`` is its component 1 (``BSDFContext.component``):
  ``R / (1 - F_int) / eta^2 * t(mu_i) t(mu_o) cos / pi`` with Mitsuba's *single-scatter* rough
  dielectric tables ``t`` and ``F_int``, so under a GGX coating of alpha 0.3 a white base keeps only
  0.66 of the light at normal incidence (0.49 at mu 0.1): Mitsuba's layer is not energy conserving.
* The diffuse part of ``principled`` (metallic 0, no spec_tint) is ``A(base) - A(0)``: its specular
  lobe does not depend on ``base_color``; Disney's diffuse (Schlick darkening and retro-reflection)
  is *added* to the specular lobe, not reduced by it.
* ``conductor_eta_k``: the RGB ``(eta, k)`` that Mitsuba's rgb variant uses for a conductor.
"""
from __future__ import annotations

import copy

import numpy as np

from ..core.backend import mitsuba
from ..core.cache import memoize
from .brdftable import eval_mitsuba
from .bsdf import bsdf_key

#: Mitsuba BSDF type -> the parameter that holds its diffuse base colour
BASE_KEY = {"roughplastic": "diffuse_reflectance", "principled": "base_color"}


def _hemisphere(n_mu: int, n_phi: int):
    """Midpoint rule in ``(mu, phi)``: directions ``(n_mu n_phi, 3)`` and their solid angles."""
    mu = (np.arange(n_mu) + 0.5) / n_mu
    ph = (np.arange(n_phi) + 0.5) / n_phi * 2 * np.pi
    M, P = np.meshgrid(mu, ph, indexing="ij")
    s = np.sqrt(1 - M ** 2)
    d = np.stack([s * np.cos(P), s * np.sin(P), M], -1).reshape(-1, 3)
    return d, np.full(len(d), (1.0 / n_mu) * (2 * np.pi / n_phi))


def _incoming(mus) -> np.ndarray:
    mus = np.clip(np.asarray(mus, float), 1e-4, 1.0)
    return np.stack([np.sqrt(1 - mus ** 2), np.zeros_like(mus), mus], 1)


def directional_albedo(bsdf: dict, mus, component: int | None = None, n_mu: int = 256,
                       n_phi: int = 64) -> np.ndarray:
    """``(len(mus), 3)``: ``int f(w_i, w_o) cos(theta_o) dw_o`` for ``w_i`` at each ``mu`` of ``mus``
    (clamped to [1e-4, 1]); ``component`` as :func:`~.brdftable.eval_mitsuba`."""
    b = mitsuba().load_dict(copy.deepcopy(bsdf))
    d, w = _hemisphere(n_mu, n_phi)
    wi = _incoming(mus)
    f = eval_mitsuba(b, np.repeat(wi, len(d), 0), np.tile(d, (len(wi), 1)), component)
    return (f.reshape(len(wi), len(d), 3) * w[None, :, None]).sum(1)


def _with_base(bsdf: dict, value) -> dict:
    out = copy.deepcopy(bsdf)
    out[BASE_KEY[bsdf["type"]]] = {"type": "rgb", "value": [float(v) for v in value]}
    return out


def _diffuse_albedo(bsdf: dict, mus) -> np.ndarray:
    """The diffuse part's albedo at ``mus`` (see the module docstring), ``(len(mus), 3)``."""
    if bsdf["type"] == "roughplastic":
        return directional_albedo(bsdf, mus, component=1)
    return directional_albedo(bsdf, mus) - directional_albedo(_with_base(bsdf, (0, 0, 0)), mus)


@memoize(32, key=lambda bsdf, n=32: (bsdf_key(bsdf), n))
def diffuse_albedo_lut(bsdf: dict, n: int = 32) -> np.ndarray:
    """``(n, 3)``: the diffuse part's albedo *per unit base colour* at ``mu_k = k / (n - 1)`` (the
    first at ``mu = 1 / 512``, the grazing limit) of a ``roughplastic`` or ``principled`` BSDF (metallic
    0; the caller scales by its own base colour and ``1 - metallic``). A ``nonlinear`` roughplastic
    is not linear in its base, so its factor is its albedo over its own base colour. Read-only."""
    t = bsdf["type"]
    if t not in BASE_KEY:
        raise ValueError(f"no diffuse part in a {t!r} BSDF")
    mus = np.linspace(0.0, 1.0, n)
    mus[0] = 0.5 / 256
    if t == "roughplastic" and bsdf.get("nonlinear", False):
        base = _base_colour(bsdf)
        out = _diffuse_albedo(bsdf, mus) / np.maximum(base, 1e-6)
    else:
        out = _diffuse_albedo(_with_base(bsdf, (1, 1, 1)), mus)
    out.setflags(write=False)
    return out


def _base_colour(bsdf: dict) -> np.ndarray:
    v = bsdf.get(BASE_KEY[bsdf["type"]], 0.5)
    if isinstance(v, dict):
        v = v.get("value", 0.5)
    return np.broadcast_to(np.asarray(v, float), (3,)).copy()


def _kernel(bsdf: dict, n_grid: int, ph) -> tuple[np.ndarray, np.ndarray]:
    """``(mu (n,), K (n, n, len(ph)))``: the diffuse part per unit base colour (channel mean), cosine
    excluded, at ``mu_v = mu_i``, ``mu_l = mu_j`` and light azimuth ``ph[k]`` from the view's (radians)."""
    mi = mitsuba()
    t = bsdf["type"]
    mu = (np.arange(n_grid) + 0.5) / n_grid
    MV, ML, PH = np.meshgrid(mu, mu, ph, indexing="ij")
    sl, sv = np.sqrt(1 - ML ** 2), np.sqrt(1 - MV ** 2)
    wo = np.stack([sl * np.cos(PH), sl * np.sin(PH), ML], -1).reshape(-1, 3)
    wi = np.stack([sv, np.zeros_like(sv), MV], -1).reshape(-1, 3)
    one = mi.load_dict(_with_base(bsdf, (1, 1, 1)))
    if t == "roughplastic":
        f = eval_mitsuba(one, wi, wo, 1)
    else:
        f = eval_mitsuba(one, wi, wo) - eval_mitsuba(mi.load_dict(_with_base(bsdf, (0, 0, 0))), wi, wo)
    return mu, f.mean(1).reshape(n_grid, n_grid, len(ph)) / mu[None, :, None]


@memoize(32, key=lambda bsdf, n_grid=96, n_phi=64: (bsdf_key(bsdf), n_grid, n_phi))
def diffuse_kernel(bsdf: dict, n_grid: int = 96, n_phi: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """The azimuth-averaged diffuse part, cosine excluded, per unit base colour (channel mean):
    ``(mu (n,), K (n, n))`` with ``K[i, j] = mean_phi f(mu_v = mu_i, mu_l = mu_j, phi)`` on the midpoint
    grid ``mu = (k + 1/2) / n``. For roughplastic ``K`` is ``t(mu_v) t(mu_l)`` times a constant; for
    principled nearly so (rank one to 1e-5), the azimuthal part (retro-reflection) averaged out
    (:func:`diffuse_kernel_azimuth` keeps it)."""
    mu, K = _kernel(bsdf, n_grid, (np.arange(n_phi) + 0.5) / n_phi * 2 * np.pi)
    K = K.mean(2)
    K.setflags(write=False)
    mu.setflags(write=False)
    return mu, K


@memoize(8, key=lambda bsdf, n_grid=32, n_phi=48: (bsdf_key(bsdf), n_grid, n_phi))
def diffuse_kernel_azimuth(bsdf: dict, n_grid: int = 32, n_phi: int = 48):
    """:func:`diffuse_kernel` with the azimuth kept: ``(mu (n,), phi (n_phi,), K (n, n, n_phi))``,
    ``K[i, j, k] = f(mu_v = mu_i, mu_l = mu_j, phi_k)`` on midpoint grids, ``phi`` in ``(0, pi)`` (the
    light's azimuth from the view's; the models are symmetric in it). Read-only."""
    ph = (np.arange(n_phi) + 0.5) / n_phi * np.pi
    mu, K = _kernel(bsdf, n_grid, ph)
    for a in (mu, ph, K):
        a.setflags(write=False)
    return mu, ph, K


def conductor_eta_k(bsdf: dict) -> tuple[np.ndarray, np.ndarray]:
    """RGB ``(eta (3,), k (3,))`` of a Mitsuba (rough)conductor's ``material`` / ``eta`` / ``k`` as
    Mitsuba's rgb variant holds them (material ``none``: ``eta`` 0, ``k`` 1, a 100 % reflector)."""
    mi = mitsuba()
    d = {"type": "conductor", **{k: bsdf[k] for k in ("material", "eta", "k") if k in bsdf}}
    p = mi.traverse(mi.load_dict(copy.deepcopy(d)))

    def get(name):
        for key in p.keys():
            if key.startswith(name) and key.endswith("value"):
                v = np.array(p[key], np.float64).ravel()
                return np.broadcast_to(v, (3,)).copy() if v.size in (1, 3) else v[:3]
        raise KeyError(name)

    return get("eta"), get("k")


__all__ = ["BASE_KEY", "directional_albedo", "diffuse_albedo_lut", "diffuse_kernel", "diffuse_kernel_azimuth",
           "conductor_eta_k"]
