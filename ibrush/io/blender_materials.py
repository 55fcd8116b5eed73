"""Mitsuba BSDF -> Cycles material: the *material job* that :mod:`ibrush.io.blender_build` turns into
a node tree inside Blender (``build_material``), made so that Cycles renders Mitsuba's models.

Why not one Principled BSDF (measured causes, docs/exports.md "Materials"): Mitsuba's ``roughplastic``
diffuse loses light under its single-scatter coating (a white base keeps 0.66 at GGX alpha 0.3)
while Principled conserves energy (+33 to +44 %); Mitsuba's ``principled`` adds its diffuse on top of
the specular lobe while Cycles weights it by one minus the specular albedo (-5 to -7 %), and its
retro-reflection depends on ``l . v`` (+3.1 % under a grazing side sun with a separable recipe); gold's
complex Fresnel in blue rises earlier than Principled's Schlick / F82 from F0 (-1.5 to -6 %). So a
job is built from parts that each match one of Mitsuba's terms, with Mitsuba's own numbers
(:mod:`ibrush.materials.albedo`) baked in:

``{"kind": "principled", <Principled BSDF socket values>, "distribution"}``
    one Principled BSDF (:func:`principled_inputs`; BSDFs the layered recipe does not model).
``{"kind": "layered", "diffuse": D or None, "specular": [lobe, ...]}``
    the sum of a diffuse term and lobes:

    * ``D = {"color": [r, g, b], "lut": [[a_r, a_g, a_b] x n] (optional), "light": {"lambert": c,
      "toon": [[size, smooth, scale], ...]} (optional)}``: colour x LUT(N . I) (a linear Color Ramp
      of Mitsuba's diffuse-part albedo per unit base at ``mu_view = k / (n - 1)``) x (``c`` Lambert +
      Diffuse Toon lobes that rebuild Mitsuba's light-side factor, :func:`light_profile`); principled's also
      ``"oren_nayar": {"roughness": sigma, "lut": [[b_r, b_g, b_b] x n]}``: colour x LUT_on(N . I) x an
      Oren-Nayar Diffuse BSDF, which carries the azimuthal part of Disney's retro-reflection
      (:func:`retro_split`).
    * lobes: ``{"fresnel": "PRINCIPLED_DIELECTRIC", "ior", "roughness", "weight"}`` (a black-base
      Principled BSDF: GGX with the exact dielectric Fresnel; a Metallic BSDF with extinction 0 is *not*
      a dielectric in Cycles 4.5, +33 %), ``"GLASS"`` (a Beckmann Glass BSDF: its refraction reaches
      only the inside of a closed mesh, so only for direct light), ``"PHYSICAL_CONDUCTOR"`` (a Metallic
      BSDF with Mitsuba's RGB ``ior`` = eta and ``extinction`` = k), ``"F82"`` (``color``, ``edge_tint``:
      Schlick on the base colour, Mitsuba principled's metallic lobe), ``"NONE"`` (a Glossy BSDF,
      Fresnel 1: Mitsuba's conductor ``none``); each with ``distribution`` and an optional
      ``weight`` <= 1.

Blender roughness ``r`` has ``alpha = r^2`` (Mitsuba's alpha; principled's ``roughness`` is Blender's).
"""
from __future__ import annotations

import math

import numpy as np

from ..core.backend import drjit, mitsuba
from ..materials.albedo import conductor_eta_k, diffuse_albedo_lut, diffuse_kernel, diffuse_kernel_azimuth

#: stops of the view-side Color Ramp (Blender's maximum)
LUT_SIZE = 32
#: Diffuse Toon lobes of the light-side profile, and how their knots crowd toward the horizon
#: (``theta_k = 90 deg (k / N_TOON)^KNOT_POWER``): with 8 and 0.6 the profile is met within 0.5 % up to
#: 75 deg, 1.3 % at 80 deg (6 uniform lobes left up to +9 % near the terminator under a grazing sun)
N_TOON = 8
KNOT_POWER = 0.6
#: Oren-Nayar roughnesses tried for principled's retro-reflection (:func:`retro_split`)
RETRO_SIGMAS = (0.1, 0.2, 0.3, 0.5, 0.7, 1.0)
#: principled parameters the layered recipe does not model (the BSDF then goes to one Principled BSDF)
PRINCIPLED_EXTRAS = ("clearcoat", "sheen", "spec_trans", "anisotropic", "flatness", "spec_tint")


# --------------------------------------------------------------------------- Mitsuba parameters
def _rgb(value, default):
    """A Mitsuba colour spec (number, [r, g, b], {type: rgb, value}) -> (3,) list, or None if textured."""
    if value is None:
        return [float(default)] * 3
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [float(value)] * 3
    if isinstance(value, (list, tuple)) and len(value) == 3:
        return [float(x) for x in value]
    if isinstance(value, dict) and value.get("type") == "rgb":
        v = value.get("value")
        return [float(v)] * 3 if isinstance(v, (int, float)) else [float(x) for x in v]
    return None


def _colour(bsdf, key, default, notes) -> list[float]:
    """``bsdf[key]`` as ``(3,)``; a textured one is its ``default``, with a note appended to ``notes``."""
    c = _rgb(bsdf.get(key), default)
    if c is None:
        notes.append(f"{bsdf.get('type')}: '{key}' is textured; exported as its default {default}")
        c = [float(default)] * 3
    return c


def _ior(value, default):
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else default


def _alpha(bsdf, default=0.1):
    if "alpha" in bsdf:
        return float(bsdf["alpha"])
    if "alpha_u" in bsdf or "alpha_v" in bsdf:
        return 0.5 * (float(bsdf.get("alpha_u", default)) + float(bsdf.get("alpha_v", default)))
    return default


def _principled_eta(bsdf) -> float:
    spec = float(bsdf.get("specular", 0.5))
    return _ior(bsdf.get("eta"), (2.0 / (1.0 - math.sqrt(min(0.08 * spec, 0.99)))) - 1.0)


def _inner(bsdf: dict) -> dict:
    """A ``twosided`` BSDF's inner BSDF (Blender's surfaces are two-sided), else ``bsdf``."""
    while bsdf.get("type") == "twosided":
        bsdf = next((v for v in bsdf.values() if isinstance(v, dict) and "type" in v), {"type": "diffuse"})
    return bsdf


def conductor_f0(bsdf: dict) -> list[float]:
    """Normal-incidence reflectance ``(3,)`` of a Mitsuba (rough)conductor's ``material`` / ``eta``,
    ``k``, ``specular_reflectance``: the weight of a smooth conductor's mirror sample, from Mitsuba."""
    mi, dr = mitsuba(), drjit()
    d = {"type": "conductor"}
    for k in ("material", "eta", "k", "specular_reflectance"):
        if k in bsdf:
            d[k] = bsdf[k]
    b = mi.load_dict(d)
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(0, 0, 1)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.n = mi.Normal3f(0, 0, 1)
    _, w = b.sample(mi.BSDFContext(), si, 0.5, mi.Point2f(0.5, 0.5))
    return [float(x) for x in np.array(w).ravel()[:3]]


# --------------------------------------------------------------------------- one Principled BSDF
def principled_inputs(bsdf: dict) -> tuple[dict, list[str]]:
    """Principled BSDF socket values (plus ``distribution``) for a Mitsuba BSDF dict, and notes on
    what could not be matched exactly: the mapping of BSDFs the layered recipe does not model."""
    notes = []
    bsdf = _inner(bsdf)
    t = bsdf.get("type")
    base = {"Metallic": 0.0, "Roughness": 0.5, "IOR": 1.5, "Specular IOR Level": 0.5, "Coat Weight": 0.0,
            "Sheen Weight": 0.0, "Transmission Weight": 0.0, "distribution": "GGX"}

    def colour(key, default):
        return _colour(bsdf, key, default, notes)

    if t == "diffuse":
        base.update({"Base Color": colour("reflectance", 0.5), "Specular IOR Level": 0.0, "Roughness": 1.0})
    elif t == "roughplastic":
        if bsdf.get("distribution", "beckmann") != "ggx":
            notes.append("roughplastic: Beckmann distribution exported as GGX")
        base.update({"Base Color": colour("diffuse_reflectance", 0.5),
                     "IOR": _ior(bsdf.get("int_ior"), 1.49) / _ior(bsdf.get("ext_ior"), 1.000277),
                     "Roughness": math.sqrt(_alpha(bsdf))})
    elif t == "roughconductor":
        if bsdf.get("distribution", "beckmann") != "ggx":
            notes.append("roughconductor: Beckmann distribution exported as GGX")
        base.update({"Metallic": 1.0, "Base Color": conductor_f0(bsdf), "Roughness": math.sqrt(_alpha(bsdf))})
    elif t == "principled":
        base.update({"Base Color": colour("base_color", 0.5), "Roughness": float(bsdf.get("roughness", 0.5)),
                     "Metallic": float(bsdf.get("metallic", 0.0)), "IOR": _principled_eta(bsdf),
                     "Coat Weight": float(bsdf.get("clearcoat", 0.0)),
                     "Sheen Weight": float(bsdf.get("sheen", 0.0)),
                     "Transmission Weight": float(bsdf.get("spec_trans", 0.0))})
    else:
        notes.append(f"{t}: no Principled equivalent; exported as grey diffuse")
        base.update({"Base Color": [0.5, 0.5, 0.5], "Specular IOR Level": 0.0, "Roughness": 1.0})
    return base, notes


# --------------------------------------------------------------------------- the layered recipe
def _toon_eval(size, smooth, scale, theta):
    """Cycles' Diffuse Toon closure, ``f cos`` at light angle ``theta``: ``I(theta) / (2 pi (1 - cos
    theta_s))``, ``I`` 1 up to ``size pi/2`` and linear to 0 over ``smooth pi/2`` (``theta_s`` their sum)."""
    ma, sm = size * np.pi / 2, smooth * np.pi / 2
    ramp = np.where(theta < ma + sm, 1 - (theta - ma) / max(sm, 1e-12), 0.0)
    return scale * np.where(theta < ma, 1.0, ramp) * 0.5 / (np.pi * (1 - np.cos(min(ma + sm, np.pi / 2))))


def light_profile(bsdf: dict, n_toon: int = N_TOON, knot_power: float = KNOT_POWER) -> dict:
    """The light-side factor of a BSDF's diffuse part as Cycles closures: ``{"lambert": c, "toon":
    [[size, smooth, scale], ...]}`` such that ``c cos/pi + sum_j toon_j(theta) ~ p(cos theta) cos theta
    / pi`` with unit albedo, where ``p(mu_l)`` is the rank-one light-side factor of
    :func:`~ibrush.materials.albedo.diffuse_kernel` (Mitsuba's roughplastic: ``t(mu_l) / H``). ``c`` is
    ``p`` at the horizon; lobe ``j`` has its plateau up to knot ``j - 1`` and its ramp to knot ``j``, so
    the sum is piecewise linear in ``theta`` through the knots (weights >= 0 because ``p mu`` grows
    with ``mu``). Also ``"rank1"``: the kernel's share in its first singular value (1 - 1e-5 for
    both models; what is lost is principled's azimuthal retro-reflection)."""
    mu, K = diffuse_kernel(bsdf)
    n = len(mu)
    w = np.sqrt(2 * mu / n)                              # the cosine-weighted measure on both sides
    _, S, Vt = np.linalg.svd(w[:, None] * K * w[None, :])
    v = np.abs(Vt[0]) / w
    return {**toon_profile(mu, v, n_toon, knot_power), "rank1": float(S[0] ** 2 / (S ** 2).sum())}


def toon_profile(mu, p, n_toon: int = N_TOON, knot_power: float = KNOT_POWER) -> dict:
    """A light-side factor ``p(mu_l)`` given at ``mu`` (any positive scale; renormalised to ``2 int p mu
    dmu = 1``) as Cycles closures ``{"lambert": c, "toon": [[size, smooth, scale], ...]}`` of unit albedo
    (:func:`light_profile`)."""
    mu = np.asarray(mu, float)
    p = np.asarray(p, float) / (2 * np.sum(np.asarray(p, float) * mu) / len(mu))

    def p_of(m):
        return np.interp(m, mu, p, left=p[0], right=p[-1])

    knots = (np.pi / 2) * np.linspace(0, 1, n_toon + 1) ** knot_power
    c = float(p_of(0.0))
    h = np.maximum(p_of(np.cos(knots)) * np.cos(knots) / np.pi - c * np.cos(knots) / np.pi, 0.0)
    h[-1] = 0.0
    dw = np.maximum(h[:-1] - h[1:], 0.0)                 # each lobe's plateau height
    toon = []
    for j in range(1, n_toon + 1):
        size, smooth = knots[j - 1], knots[j] - knots[j - 1]
        pdf = 0.5 / (np.pi * (1 - np.cos(min(size + smooth, np.pi / 2))))
        toon.append([max(float(size) / (np.pi / 2), 1e-5), float(smooth) / (np.pi / 2), float(dw[j - 1] / pdf)])
    th = (np.arange(4096) + 0.5) / 4096 * (np.pi / 2)    # the closures' exact albedo -> renormalised to 1
    fc = c * np.cos(th) / np.pi + sum(_toon_eval(*t, th) for t in toon)
    albedo = float(np.sum(fc * np.sin(th)) * 2 * np.pi * (np.pi / 2) / 4096)
    return {"lambert": c / albedo, "toon": [[a, b, s / albedo] for a, b, s in toon]}


# --------------------------------------------------------------------------- principled's retro-reflection
def oren_nayar(sigma: float, mu_v, mu_l, s):
    """Cycles' Diffuse BSDF at roughness ``sigma`` (Fujii's improved Oren-Nayar, ``bsdf_oren_nayar.h``),
    single scattering, per unit colour, cosine excluded: ``A + B t`` with ``A = 1 / (pi + sigma (pi/2 -
    2/3))``, ``B = sigma A``, ``t = s / max(mu_v, mu_l)`` where ``s = l.v - mu_v mu_l > 0``, else ``s``
    (arrays broadcast). Its multiple-scattering term (separable, of order ``colour^3 (1 - E)^2``) is left
    out: under 0.1 % of it for the colours and roughnesses used here."""
    A = 1.0 / (np.pi + sigma * (np.pi / 2 - 2.0 / 3.0))
    t = np.where(s > 0, s / np.maximum(np.maximum(mu_v, mu_l), 1e-12), s)
    return A + sigma * A * t


def _oren_nayar_albedo(sigma: float, mu_v, n: int = 128, n_phi: int = 64) -> np.ndarray:
    """``int oren_nayar(sigma) mu_l dw_l`` at each ``mu_v`` (midpoint quadrature), ``(len(mu_v),)``."""
    mu_v = np.asarray(mu_v, float)[:, None, None]
    ml = ((np.arange(n) + 0.5) / n)[None, :, None]
    ph = ((np.arange(n_phi) + 0.5) / n_phi * np.pi)[None, None, :]
    s = np.sqrt(1 - mu_v ** 2) * np.sqrt(1 - ml ** 2) * np.cos(ph)
    return (oren_nayar(sigma, mu_v, ml, s) * ml).mean((1, 2)) * 2 * np.pi


def retro_split(bsdf: dict, sigmas=RETRO_SIGMAS, iterations: int = 60) -> dict:
    """Mitsuba's diffuse part of a ``principled`` BSDF (Disney's retro-reflection depends on ``l.v``, which
    no view LUT x light profile can carry: +3.1 % under a grazing side sun) as ``a(mu_v) P(mu_l) + b(mu_v)
    ON_sigma(l, v)``, :func:`oren_nayar` being the one Cycles closure that depends on ``l.v``: for each
    ``sigma`` of ``sigmas`` a non-negative alternating least-squares fit to
    :func:`~ibrush.materials.albedo.diffuse_kernel_azimuth` weighted by ``mu_v mu_l``; the ``sigma`` with
    the least relative error is kept. Returns ``{"sigma", "mu" (n,), "a", "P", "b" (n,), "error",
    "error_separable"}`` (the error of the plain separable fit, ``b = 0``, for comparison)."""
    mu, ph, K = diffuse_kernel_azimuth(bsdf)
    MV, ML, PH = np.meshgrid(mu, mu, ph, indexing="ij")
    S = np.sqrt(1 - MV ** 2) * np.sqrt(1 - ML ** 2) * np.cos(PH)
    W = MV * ML

    def fit(sigma):
        O = oren_nayar(sigma, MV, ML, S) if sigma > 0 else np.zeros_like(K)
        a, P, b = K.mean((1, 2)), np.ones(len(mu)), np.full(len(mu), 0.5 if sigma > 0 else 0.0)
        for _ in range(iterations):
            R = K - b[:, None, None] * O
            a = np.maximum((W * R * P[None, :, None]).sum((1, 2)) / (W * P[None, :, None] ** 2).sum((1, 2)), 0)
            P = np.maximum((W * R * a[:, None, None]).sum((0, 2)) / (W * a[:, None, None] ** 2).sum((0, 2)), 0)
            if sigma > 0:
                R = K - a[:, None, None] * P[None, :, None]
                b = np.maximum((W * R * O).sum((1, 2)) / (W * O * O).sum((1, 2)), 0)
        M = a[:, None, None] * P[None, :, None] + b[:, None, None] * O
        return float(np.sqrt((W * (M - K) ** 2).sum() / (W * K ** 2).sum())), a, P, b

    sep = fit(0.0)[0]
    best = min(((fit(sg), sg) for sg in sigmas), key=lambda r: r[0][0])
    (err, a, P, b), sigma = best
    return {"sigma": float(sigma), "mu": mu, "a": a, "P": P, "b": b, "error": err, "error_separable": sep}


def _retro_term(bsdf: dict, colour) -> dict:
    """principled's diffuse term: the separable part (view LUT x light profile) and an Oren-Nayar part
    (:func:`retro_split`), both view LUTs scaled at each ``mu_v`` so that their albedo is Mitsuba's
    (:func:`~ibrush.materials.albedo.diffuse_albedo_lut`, exact by quadrature)."""
    r = retro_split(bsdf)
    mu = r["mu"]
    stops = np.linspace(0.0, 1.0, LUT_SIZE)
    stops[0] = 0.5 / 256
    exact = diffuse_albedo_lut(bsdf, LUT_SIZE)
    z = 2 * np.sum(r["P"] * mu) / len(mu)                 # P = z p with 2 int p mu dmu = 1
    sep = np.interp(stops, mu, r["a"]) * np.pi * z        # the separable part's albedo
    on = np.interp(stops, mu, r["b"])
    scale = exact / np.maximum(sep + on * _oren_nayar_albedo(r["sigma"], stops), 1e-12)[:, None]
    return {"color": [float(c) for c in colour], "lut": (sep[:, None] * scale).tolist(),
            "light": toon_profile(mu, r["P"]),
            "oren_nayar": {"roughness": r["sigma"], "lut": (on[:, None] * scale).tolist()}}


def _distribution(bsdf, t, notes) -> str:
    d = bsdf.get("distribution", "beckmann").upper()
    if d not in ("GGX", "BECKMANN"):
        notes.append(f"{t}: distribution {d} exported as GGX")
        d = "GGX"
    return d


def _diffuse_term(bsdf: dict, colour) -> dict:
    p = light_profile(bsdf)
    return {"color": [float(c) for c in colour], "lut": diffuse_albedo_lut(bsdf, LUT_SIZE).tolist(),
            "light": {"lambert": p["lambert"], "toon": p["toon"]}}


def material_job(bsdf: dict, max_bounces: int | None = 0) -> tuple[dict, list[str]]:
    """The material job (module docstring) for a Mitsuba BSDF dict, and notes on what could not be
    matched exactly. ``max_bounces`` is the export's: a Beckmann dielectric lobe is a Glass BSDF only
    for direct light (0), else a GGX Principled lobe with a note."""
    bsdf = _inner(bsdf)
    t = bsdf.get("type")
    notes: list[str] = []

    def colour(key, default):
        return _colour(bsdf, key, default, notes)

    if t == "diffuse":
        return {"kind": "layered", "diffuse": {"color": colour("reflectance", 0.5)}, "specular": []}, notes

    if t == "roughplastic":
        eta = _ior(bsdf.get("int_ior"), 1.49) / _ior(bsdf.get("ext_ior"), 1.000277)
        spec_w = 1.0
        if "specular_reflectance" in bsdf:
            s = colour("specular_reflectance", 1.0)
            if max(s) - min(s) > 1e-9:
                notes.append("roughplastic: coloured specular_reflectance exported as its mean")
            spec_w = min(float(np.mean(s)), 1.0)
        R = colour("diffuse_reflectance", 0.5)
        plain = dict(bsdf, diffuse_reflectance={"type": "rgb", "value": R})
        dist = _distribution(bsdf, t, notes)
        lobe = {"fresnel": "PRINCIPLED_DIELECTRIC", "ior": [eta] * 3, "roughness": math.sqrt(_alpha(bsdf)),
                "distribution": "GGX", "weight": spec_w}
        if dist == "BECKMANN":   # the Principled BSDF is GGX only; a Glass BSDF has Beckmann and the exact Fresnel
            if max_bounces == 0:
                lobe.update(fresnel="GLASS", distribution="BECKMANN")
            else:
                notes.append("roughplastic: Beckmann distribution exported as GGX (a Beckmann Glass lobe "
                             "needs --bounces 0)")
        return {"kind": "layered", "diffuse": _diffuse_term(plain, R), "specular": [lobe]}, notes

    if t == "roughconductor":
        eta, k = conductor_eta_k(bsdf)
        r = math.sqrt(_alpha(bsdf))
        dist = _distribution(bsdf, t, notes)
        sr = colour("specular_reflectance", 1.0)
        if np.all(eta == 0) and np.allclose(k, 1):   # material 'none': a 100 % reflector
            lobe = {"fresnel": "NONE", "color": sr, "roughness": r, "distribution": dist}
        else:
            lobe = {"fresnel": "PHYSICAL_CONDUCTOR", "ior": eta.tolist(), "extinction": k.tolist(),
                    "roughness": r, "distribution": dist}
            if not np.allclose(sr, 1.0):
                notes.append("roughconductor: specular_reflectance ignored")
        return {"kind": "layered", "diffuse": None, "specular": [lobe]}, notes

    if t == "principled":
        extras = [k for k in PRINCIPLED_EXTRAS
                  if isinstance(bsdf.get(k), dict) or float(bsdf.get(k, 0.0)) != 0.0]
        if extras:
            job, more = principled_inputs(bsdf)
            return {"kind": "principled", **job}, notes + more + [
                f"principled: {', '.join(extras)} not in the layered recipe; one Principled BSDF used"]
        base = colour("base_color", 0.5)
        m = float(bsdf.get("metallic", 0.0))
        rough = float(bsdf.get("roughness", 0.5))
        eta = _principled_eta(bsdf)
        white = {"type": "principled", "base_color": {"type": "rgb", "value": [1.0, 1.0, 1.0]},
                 "roughness": rough, "eta": eta}
        lobes = []
        if m < 1.0:
            lobes.append({"fresnel": "PRINCIPLED_DIELECTRIC", "ior": [eta] * 3, "roughness": rough,
                          "distribution": "GGX", "weight": 1.0 - m})
        if m > 0.0:   # Mitsuba's metallic Fresnel is Schlick on base_color: F82 with a white edge tint
            lobes.append({"fresnel": "F82", "color": base, "edge_tint": [1.0, 1.0, 1.0], "roughness": rough,
                          "distribution": "GGX", "weight": m})
        diffuse = _retro_term(white, [c * (1.0 - m) for c in base]) if m < 1.0 else None
        return {"kind": "layered", "diffuse": diffuse, "specular": lobes}, notes

    job, more = principled_inputs(bsdf)
    return {"kind": "principled", **job}, notes + more


__all__ = ["LUT_SIZE", "N_TOON", "principled_inputs", "conductor_f0", "light_profile", "toon_profile",
           "oren_nayar", "retro_split", "material_job"]
