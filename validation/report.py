"""The error report of one scene + lighting: ``compare.png``, ``report.json``, ``report.md``.

:func:`evaluate` renders the PRT image (``pipeline.render_prt``) and the Mitsuba ``direct``
reference with the same camera (two seeds, :mod:`validation.reference`), the per-vertex
reference, and computes (:mod:`validation.metrics`, :mod:`validation.checks`):

* relative RMSE over object pixels and over visible vertices (linear HDR), measured and with
  the reference's own noise taken out in quadrature;
* 50th / 95th / 99th percentile of the per-pixel relative error;
* relative RMSE inside the shadow and the highlight masks (defined from the reference);
* the shadow-ratio check where the scene has a ground part named ``plane`` / ``ground``, the
  highlight check for glossy materials;
* for sessions, the painted-target fidelity: CIEDE2000 between each stroke's painted color and
  the color Mitsuba renders there, both after the display tone map;
* optionally (``path_spp``) a full ``path`` reference: how much interreflection adds.

:func:`write_report` writes the three files atomically.
"""
from __future__ import annotations

import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from skimage.color import deltaE_ciede2000, rgb2lab

from ibrush.core.cache import atomic_write
from ibrush.core.tonemap import apply, srgb_encode
from ibrush.engine.images import auto_tonemap, to_display
from ibrush.engine.pipeline import engine_for, prt_radiance, render_prt

from . import checks, metrics
from .reference import render_reference, render_vertex_reference, vertex_radiance

GROUND_PARTS = ("plane", "ground", "floor")
#: display-space color difference (CIEDE2000) allowed between a painted stroke and Mitsuba
STROKE_DE_BOUND = 3.0


@dataclass
class Evaluation:
    """Everything a report shows: numbers in ``summary`` (JSON-ready), arrays for the figure."""

    summary: dict
    prt_rgb: np.ndarray
    prt_alpha: np.ndarray
    prt_background: np.ndarray | None
    ref: object  # ReferenceImage
    obj: np.ndarray
    error_map: np.ndarray
    tonemap: object
    arrays: dict = field(default_factory=dict)


def is_glossy(scene) -> bool:
    return any(p.bsdf.get("type") not in ("diffuse", "twosided") or
               (p.bsdf.get("type") == "twosided" and p.bsdf.get("bsdf", {}).get("type") != "diffuse")
               for p in scene.parts)


def engine_settings(engine, lighting) -> dict:
    return {"t_srbfs": engine.t_count, "transfer_resolution": engine.transfer_resolution,
            "projection": engine.projection, "visibility_resolution": engine.visibility.resolution,
            "l_srbfs": int(lighting.n)}


def evaluate(scene, lighting, *, camera=None, engine=None, spp: int = 1024, seeds=(1, 2), vertex_spp: int | None = None,
             path_spp: int = 0, prt_spp: int = 16, tonemap=None, strokes=None, env_image=None, env_spp: int = 0,
             source: str = "", checks_on: bool = True, stroke_spp: int | None = None, reference=None,
             vertex_reference=None, blocked=None, geometry=None) -> Evaluation:
    """Compare the PRT engine with Mitsuba for ``scene`` under ``lighting`` (module docstring).

    Parameters
    ----------
    spp : samples per pixel of each of the two reference renders (``seeds``).
    vertex_spp : samples per vertex of the per-vertex reference (default ``spp``; 0 skips it).
    path_spp : if > 0, also render full ``path`` at this spp (reported, not bounded).
    strokes : list of :class:`ibrush.strokes.Stroke`, optional: painted targets whose fidelity
        is measured (sessions; :func:`stroke_fidelity`), at ``stroke_spp`` (default ``spp``).
    env_image : the original env-map image a ``lighting`` was fitted to, optional; with
        ``env_spp > 0`` the reference is also rendered under it (what the SRBF fit loses).
    reference, vertex_reference, geometry, blocked : precomputed
        :class:`~validation.reference.ReferenceImage`, :class:`~validation.reference.ReferenceVertices`,
        :func:`~validation.metrics.pixel_geometry` and :func:`~validation.metrics.blocked_light` of the
        same scene, camera and lighting (the accuracy study reuses them across engine settings).
    """
    t_start = time.perf_counter()
    cam = camera or scene.camera
    eng = engine or engine_for(scene, progress=False)
    t0 = time.perf_counter()
    prt = render_prt(scene, lighting, cam, engine=eng, spp=prt_spp)
    t_prt = time.perf_counter() - t0
    ref = reference if reference is not None else render_reference(scene, lighting, cam, spp=spp, seeds=seeds)
    obj = metrics.object_mask(ref.alpha, prt.alpha)
    ref.measure_noise(obj)
    geo = geometry if geometry is not None else metrics.pixel_geometry(scene, cam)
    blocked = blocked if blocked is not None else metrics.blocked_light(scene, lighting, geo)
    shadow = metrics.shadow_mask(blocked, obj)
    high = metrics.highlight_mask(ref.rgb, obj)
    grazing = metrics.grazing_mask(geo, cam, obj)
    img = metrics.image_metrics(prt.rgb, ref.rgb, obj, shadow=shadow, highlight=high, noise=ref.noise, grazing=grazing)
    for name, m in (("shadow", shadow), ("highlight", high)):
        if m.any():
            img[name]["reference_noise"] = float(ReferenceNoise.of(ref, m))
    summary = {
        "scene": scene.name, "n_vertices": scene.n_vertices, "lighting": lighting.name or source, "source": source,
        "camera": cam.to_dict(), "resolution": [cam.width, cam.height],
        "materials": {p.name: p.bsdf for p in scene.parts},
        "engine": engine_settings(eng, lighting), "reference": ref.to_dict(), "image": img,
        "definitions": {
            "rel_rmse": "||prt - ref||_2 / ||ref||_2 over linear RGB of the object pixels (alpha >= 0.999 in both)",
            "rel_rmse_noise_corrected": "sqrt(rel_rmse^2 - noise^2), noise = the averaged reference's relRMSE",
            "pixel_rel_error": "||prt_p - ref_p|| / max(||ref_p||, 0.01 mean ||ref||), percentiles over object pixels",
            "shadow": f"object pixels with > {metrics.SHADOW_THRESHOLD:.0%} of their (luminance x cosine weighted) "
                      "env light blocked (Mitsuba ray casts from the surface point seen through the pixel centre)",
            "highlight": f"the brightest {100 - metrics.HIGHLIGHT_PERCENTILE}% of the object pixels (reference "
                         "luminance)",
            "grazing": f"object pixels / visible vertices seen at cos(shading normal, view) < {metrics.GRAZING_COS}: "
                       "Mitsuba renders black where the interpolated normal faces away from the camera and PRT "
                       "does not model that; reported on their own and excluded from the *_without_grazing numbers",
        },
        "timings": {"prt_seconds": round(t_prt, 3), "reference_seconds": round(ref.seconds, 3)},
    }
    arrays = {"blocked": blocked, "shadow": shadow, "highlight": high, "geometry": geo}
    # ----------------------------------------------------------------- per vertex
    vspp = spp if vertex_spp is None else vertex_spp
    if vspp or vertex_reference is not None:
        vref = vertex_reference or render_vertex_reference(scene, lighting, cam, spp=vspp, seeds=seeds)
        vis = vref.visible
        ev = metrics.rel_rmse(prt.radiance[vis], vref.radiance[vis])
        gv = metrics.grazing_vertices(scene, cam, vis)
        facing = vis & ~gv
        summary["vertices"] = {"rel_rmse": ev, "rel_rmse_noise_corrected": metrics.noise_corrected(ev, vref.noise),
                               "grazing": {"n_vertices": int(gv.sum()),
                                           "rel_rmse": metrics.rel_rmse(prt.radiance[gv], vref.radiance[gv])
                                           if gv.any() else float("nan")},
                               "rel_rmse_without_grazing": metrics.rel_rmse(prt.radiance[facing], vref.radiance[facing])
                               if facing.any() else float("nan"),
                               "pixel_free_percentiles": metrics.percentiles(
                                   metrics.pixel_errors(prt.radiance[vis], vref.radiance[vis],
                                                        np.ones(int(vis.sum()), bool))),
                               "reference": vref.to_dict()}
        summary["timings"]["vertex_reference_seconds"] = round(vref.seconds, 3)
        arrays["vertex_reference"] = vref
    # ----------------------------------------------------------------- checks
    if checks_on:
        out = []
        names = [p.name for p in scene.parts]
        gi = next((i for i, n in enumerate(names) if n in GROUND_PARTS), None)
        if gi is not None and len(names) > 1:
            out.append(checks.shadow_ratio_check(prt.rgb, ref.rgb, geo, blocked, obj, gi))
        if is_glossy(scene):
            out.append(checks.highlight_check(prt.rgb, ref.rgb, obj))
        summary["checks"] = out
    # ----------------------------------------------------------------- path / original env map
    if path_spp:
        pref = render_reference(scene, lighting, cam, integrator="path", spp=path_spp, seeds=seeds)
        pref.measure_noise(obj)
        summary["path"] = {"reference": pref.to_dict(),
                           "rel_rmse_direct_vs_path": metrics.rel_rmse(ref.rgb, pref.rgb, obj),
                           "prt_vs_path": metrics.rel_rmse(prt.rgb, pref.rgb, obj),
                           "path_over_direct_mean": float(pref.rgb[obj].sum() / max(ref.rgb[obj].sum(), 1e-30))}
        arrays["path"] = pref
    if env_image is not None and env_spp:
        oref = render_reference(scene, env_image, cam, spp=env_spp, seeds=seeds)
        oref.measure_noise(obj)
        fit_vs = metrics.rel_rmse(ref.rgb, oref.rgb, obj)
        prt_vs = metrics.rel_rmse(prt.rgb, oref.rgb, obj)
        both = float(np.hypot(ref.noise, oref.noise))
        summary["original_envmap"] = {"reference": oref.to_dict(),
                                      "rel_rmse_fit_vs_original": fit_vs,
                                      "rel_rmse_fit_vs_original_noise_corrected": metrics.noise_corrected(fit_vs, both),
                                      "prt_vs_original": prt_vs,
                                      "prt_vs_original_noise_corrected": metrics.noise_corrected(prt_vs, oref.noise)}
        if shadow.any():
            s_err = metrics.rel_rmse(prt.rgb, oref.rgb, shadow)
            summary["original_envmap"]["shadow_prt_vs_original"] = s_err
            summary["original_envmap"]["shadow_prt_vs_original_noise_corrected"] = metrics.noise_corrected(
                s_err, ReferenceNoise.of(oref, shadow))
        names = [p.name for p in scene.parts]
        gi = next((i for i, n in enumerate(names) if n in GROUND_PARTS), None)
        if checks_on and gi is not None and len(names) > 1:
            summary["original_envmap"]["shadow_ratio"] = checks.shadow_ratio_check(prt.rgb, oref.rgb, geo, blocked,
                                                                                   obj, gi)
        arrays["original"] = oref
    # ----------------------------------------------------------------- tone map, strokes
    tm = tonemap or auto_tonemap(ref.rgb, obj.astype(np.float32))
    summary["tonemap"] = tm.to_dict()
    if strokes:
        t0 = time.perf_counter()
        summary["strokes"] = stroke_fidelity(strokes, scene, lighting, tm, engine=eng, spp=stroke_spp or spp,
                                             seeds=seeds)
        summary["timings"]["stroke_seconds"] = round(time.perf_counter() - t0, 3)
    summary["timings"]["total_seconds"] = round(time.perf_counter() - t_start, 3)
    return Evaluation(summary, prt.rgb, prt.alpha, prt.background, ref, obj,
                      metrics.pixel_error_map(prt.rgb, ref.rgb, obj), tm, arrays)


class ReferenceNoise:
    @staticmethod
    def of(ref, mask) -> float:
        a, b = (r[..., :3][mask].astype(np.float64) for r in ref.renders)
        den = np.linalg.norm(0.5 * (a + b))
        return float(np.linalg.norm(a - b) / (2 * den)) if den > 0 else float("nan")


# --------------------------------------------------------------------------- strokes
def ciede2000_display(a_hdr, b_hdr, tm) -> np.ndarray:
    """CIEDE2000 between HDR colors ``(n, 3)`` after the display tone map (``tm``, clip, sRGB)."""
    def lab(x):
        d = srgb_encode(np.clip(apply(tm, np.asarray(x, np.float64).reshape(-1, 3)), 0, 1))
        return rgb2lab(d.reshape(-1, 1, 3)).reshape(-1, 3)

    return deltaE_ciede2000(lab(a_hdr), lab(b_hdr))


def stroke_colors(scene, lighting, strokes, *, spp: int = 1024, seeds=(1, 2), engine=None) -> list:
    """``[(mitsuba, prt), ...]``: the HDR colors ``(3,)`` of each stroke -- the weighted mean, over
    the stroke's painted vertices that face its camera, of the radiance leaving each vertex
    toward the stroke's eye; Mitsuba's (:func:`validation.reference.vertex_radiance`, two seeds
    averaged) and the PRT engine's (``None`` without ``engine``). The solver weights the vertices
    alike. ``(None, None)`` for a stroke none of whose vertices faces its camera.

    Strokes painted from the same eye share one Mitsuba call per seed and one PRT view.
    """
    out = [(None, None)] * len(strokes)
    groups: dict = {}
    for k, s in enumerate(strokes):
        groups.setdefault(tuple(np.round(s.eye, 9)), []).append(k)
    for eye, members in groups.items():
        cam = strokes[members[0]].camera
        sel = []
        for k in members:
            s = strokes[k]
            ids = np.asarray(s.vertex_ids)
            wo = s.camera.view_directions(scene.vertices[ids])
            front = np.einsum("ij,ij->i", wo, scene.normals[ids].astype(np.float64)) > 1e-6
            sel.append((ids[front], np.asarray(s.weights, np.float64)[front]))
        allv = np.unique(np.concatenate([i for i, _ in sel])) if sel else np.zeros(0, int)
        if len(allv) == 0:
            continue
        runs = [vertex_radiance(scene, lighting, cam, spp=spp, seed=sd, vertices=allv) for sd in seeds]
        mit_v = 0.5 * (runs[0] + runs[1])
        prt_v = None
        if engine is not None:
            prt_v = prt_radiance(scene, lighting, np.asarray(eye), engine=engine)[0][allv].astype(np.float64)
        for k, (ids, w) in zip(members, sel):
            if len(ids) == 0 or w.sum() <= 0:
                continue
            pos = np.searchsorted(allv, ids)
            mit = (w[:, None] * mit_v[pos]).sum(0) / w.sum()
            prt = None if prt_v is None else (w[:, None] * prt_v[pos]).sum(0) / w.sum()
            out[k] = (mit, prt)
    return out


def stroke_fidelity(strokes, scene, lighting, tm, *, engine=None, spp: int = 1024, seeds=(1, 2),
                    bound: float = STROKE_DE_BOUND) -> dict:
    """The painted-target fidelity of a session: for every enabled stroke, CIEDE2000 between its
    painted color and the color Mitsuba renders there (:func:`stroke_colors`), both after the
    display tone map ``tm``; also the PRT engine's own color there.

    A stroke is **consistent** when the PRT solution itself meets it (CIEDE2000(painted, PRT)
    <= ``bound``): strokes that contradict each other or ask for more than non-negative light
    can give are reported, but the bound is on the consistent ones.
    """
    out = []
    strokes = [s for s in strokes if getattr(s, "enabled", True)]
    colors = stroke_colors(scene, lighting, strokes, spp=spp, seeds=seeds, engine=engine)
    for s, (mit, prt) in zip(strokes, colors):
        rec = {"id": s.id, "brush": s.brush, "n_vertices": int(len(s.vertex_ids)),
               "painted": [float(x) for x in s.color]}
        if mit is None:
            rec["visible"] = False
            out.append(rec)
            continue
        rec["visible"] = True
        rec["mitsuba"] = mit.tolist()
        rec["delta_e"] = float(ciede2000_display(np.asarray(s.color)[None], mit[None], tm)[0])
        if prt is not None:
            rec["prt"] = prt.tolist()
            rec["delta_e_prt"] = float(ciede2000_display(np.asarray(s.color)[None], prt[None], tm)[0])
            rec["delta_e_prt_vs_mitsuba"] = float(ciede2000_display(prt[None], mit[None], tm)[0])
            rec["consistent"] = bool(rec["delta_e_prt"] <= bound)
        else:
            rec["consistent"] = True
        out.append(rec)
    des = [o["delta_e"] for o in out if "delta_e" in o and o["consistent"]]
    return {"per_stroke": out, "bound": bound, "n_strokes": len(out), "n_measured": len(des),
            "n_inconsistent": int(sum(1 for o in out if "delta_e" in o and not o["consistent"])),
            "max_delta_e": float(max(des)) if des else float("nan"),
            "mean_delta_e": float(np.mean(des)) if des else float("nan"),
            "within_bound": int(sum(d <= bound for d in des)),
            "definition": "CIEDE2000 (scikit-image) between the painted HDR color and the weighted mean of "
                          "Mitsuba's per-vertex radiance toward the stroke's eye over its painted vertices, "
                          "both through the display tone map and sRGB; consistent = the PRT solution meets the "
                          f"stroke within {bound}"}


# --------------------------------------------------------------------------- output
def display_images(ev: Evaluation):
    """``(prt, ref)`` uint8 sRGB images under the report's tone map (PRT composited over the env
    map like the reference, whose missed rays see the env map)."""
    prt = to_display(ev.prt_rgb, ev.prt_alpha, ev.tonemap, ev.prt_background)
    ref = to_display(ev.ref.rgb, np.ones_like(ev.ref.alpha), ev.tonemap)
    return prt, ref


def compare_figure(ev: Evaluation, path=None, vmax: float = 0.2) -> bytes:
    """PRT | Mitsuba | per-pixel relative error (colour bar), titled with the numbers; PNG bytes.
    With a reference under the original env map (``ev.arrays["original"]``) a second row shows
    it, the shadow region (outlined on the PRT image) and the per-pixel error of PRT against it."""
    import matplotlib
    import matplotlib.ticker
    from matplotlib.figure import Figure  # no pyplot: its import and figure manager cost a start-up ~1 s

    s = ev.summary
    im = s["image"]
    prt, ref = display_images(ev)
    orig = ev.arrays.get("original")
    rows = 2 if orig is not None else 1
    fig = Figure(figsize=(13.2, 4.6 * rows))
    axs = fig.subplots(rows, 3, gridspec_kw={"width_ratios": [1, 1, 1.2]}, squeeze=False)
    ax = axs[0]
    ax[0].imshow(prt)
    ax[0].set_title(f"PRT (ibrush)  {s['engine']['t_srbfs']} T / {s['engine']['l_srbfs']} L-SRBFs\n"
                    f"{s['engine']['projection']}, vis {s['engine']['visibility_resolution']}, "
                    f"transfer {s['engine']['transfer_resolution']}", fontsize=9)
    r = s["reference"]
    ax[1].imshow(ref)
    ax[1].set_title(f"Mitsuba {r['integrator']}, 2 x {r['spp']} spp (seeds {r['seeds'][0]}, {r['seeds'][1]})\n"
                    f"reference noise {r['noise']:.2%}", fontsize=9)
    err = np.ma.masked_invalid(ev.error_map)
    cmap = matplotlib.colormaps["magma"].with_extremes(bad=(0.55, 0.55, 0.55))
    h = ax[2].imshow(err, cmap=cmap, vmin=0, vmax=vmax)
    p = im["pixel_rel_error"]
    ax[2].set_title(f"per-pixel relative error (clipped at {vmax:.0%})\n"
                    f"p50 {p['p50']:.1%}  p95 {p['p95']:.1%}  p99 {p['p99']:.1%}", fontsize=9)
    cb = fig.colorbar(h, ax=ax[2], fraction=0.046, pad=0.04)
    cb.ax.yaxis.set_major_formatter(matplotlib.ticker.PercentFormatter(1.0, decimals=0))
    if orig is not None:
        o = s["original_envmap"]
        b = axs[1]
        b[0].imshow(to_display(orig.rgb, np.ones_like(orig.alpha), ev.tonemap))
        b[0].set_title(f"Mitsuba under the original map, 2 x {o['reference']['spp']} spp\n"
                       f"the lighting alone: {o['rel_rmse_fit_vs_original']:.2%} (noise-corrected "
                       f"{o['rel_rmse_fit_vs_original_noise_corrected']:.2%})", fontsize=9)
        b[1].imshow(prt)
        sh = ev.arrays.get("shadow")
        if sh is not None and sh.any():
            b[1].contour(sh.astype(float), levels=[0.5], colors=["cyan"], linewidths=0.8)
        b[1].set_title("PRT with the shadow region outlined" + (
            f"\nshadow region vs original {o['shadow_prt_vs_original']:.2%}" if "shadow_prt_vs_original" in o else ""),
            fontsize=9)
        eo = np.ma.masked_invalid(metrics.pixel_error_map(ev.prt_rgb, orig.rgb, ev.obj))
        h2 = b[2].imshow(eo, cmap=cmap, vmin=0, vmax=vmax)
        b[2].set_title(f"PRT vs the original map: {o['prt_vs_original']:.2%} (noise-corrected "
                       f"{o['prt_vs_original_noise_corrected']:.2%})", fontsize=9)
        cb2 = fig.colorbar(h2, ax=b[2], fraction=0.046, pad=0.04)
        cb2.ax.yaxis.set_major_formatter(matplotlib.ticker.PercentFormatter(1.0, decimals=0))
    for a in axs.ravel():
        a.set_xticks([])
        a.set_yticks([])
    title = (f"{s['scene']} under '{s['lighting']}': object-pixel relRMSE {im['rel_rmse']:.2%} "
             f"(noise-corrected {im['rel_rmse_noise_corrected']:.2%})")
    if "vertices" in s:
        title += f", vertex relRMSE {s['vertices']['rel_rmse']:.2%}"
    if "strokes" in s and s["strokes"]["n_measured"]:
        title += (f"\n{s['strokes']['n_measured']} consistent strokes: max CIEDE2000 {s['strokes']['max_delta_e']:.2f} "
                  f"(bound {s['strokes']['bound']})")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)  # (Agg: a Figure without pyplot prints through it)
    data = buf.getvalue()
    if path is not None:
        atomic_write(path, data)
    return data


def _pct(x) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.2%}"


def markdown(summary: dict) -> str:
    """The short human-readable report."""
    s = summary
    im = s["image"]
    e = s["engine"]
    r = s["reference"]
    lines = [f"# ibrush validation: {s['scene']} under '{s['lighting']}'", "",
             f"{s['n_vertices']} vertices, {s['resolution'][0]} x {s['resolution'][1]} pixels; PRT with "
             f"{e['t_srbfs']} T-SRBFs ({e['projection']}), {e['l_srbfs']} L-SRBFs, visibility 6 x "
             f"{e['visibility_resolution']}², transfer 6 x {e['transfer_resolution']}²; reference Mitsuba "
             f"`{r['integrator']}`, 2 x {r['spp']} spp, seeds {r['seeds']}.", "",
             "| measure | value |", "|---|---|",
             f"| object-pixel relRMSE ({im['n_pixels']} px) | {_pct(im['rel_rmse'])} |",
             f"| … with the reference noise taken out | {_pct(im['rel_rmse_noise_corrected'])} |",
             f"| reference's own noise (averaged image / one render) | {_pct(r['noise'])} / "
             f"{_pct(r['noise_single_render'])} |"]
    if "vertices" in s:
        v = s["vertices"]
        lines.append(f"| vertex relRMSE ({v['reference']['n_visible']} visible vertices, "
                     f"2 x {v['reference']['spp']} spp) | {_pct(v['rel_rmse'])} (noise {_pct(v['reference']['noise'])}) |")
        if "grazing" in v:
            lines.append(f"| … without the {v['grazing']['n_vertices']} vertices seen at cos(n, v) < "
                         f"{metrics.GRAZING_COS} / at those alone | {_pct(v['rel_rmse_without_grazing'])} / "
                         f"{_pct(v['grazing']['rel_rmse'])} |")
    p = im["pixel_rel_error"]
    lines.append(f"| per-pixel relative error p50 / p95 / p99 | {_pct(p['p50'])} / {_pct(p['p95'])} / {_pct(p['p99'])} |")
    if "grazing" in im:
        g = im["grazing"]
        lines.append(f"| object pixels without the grazing ones (cos(n, v) < {metrics.GRAZING_COS}, "
                     f"{g['fraction']:.1%} of the pixels, where Mitsuba renders the interpolated normal black) / "
                     f"the grazing ones alone | {_pct(im['rel_rmse_without_grazing'])} / {_pct(g['rel_rmse'])} |")
    for name in ("shadow", "highlight"):
        if name in im:
            m = im[name]
            lines.append(f"| relRMSE in the {name} region ({m['fraction']:.1%} of the pixels) | "
                         f"{_pct(m['rel_rmse'])} (noise {_pct(m.get('reference_noise'))}) |")
    lines.append(f"| PRT / reference mean brightness | {im['mean_ratio']:.4f} |")
    if "path" in s:
        pa = s["path"]
        lines.append(f"| full `path` / `direct` mean (interreflection, not modelled) | {pa['path_over_direct_mean']:.4f} "
                     f"(relRMSE direct vs path {_pct(pa['rel_rmse_direct_vs_path'])}) |")
    if "original_envmap" in s:
        o = s["original_envmap"]
        lines.append(f"| reference under the SRBF fit vs under the original env map | {_pct(o['rel_rmse_fit_vs_original'])} |")
        if "prt_vs_original_noise_corrected" in o:
            lines.append(f"| … noise-corrected (both references' noise) | "
                         f"{_pct(o['rel_rmse_fit_vs_original_noise_corrected'])} |")
            lines.append(f"| PRT vs the reference under the original env map (noise-corrected) | "
                         f"{_pct(o['prt_vs_original'])} ({_pct(o['prt_vs_original_noise_corrected'])}) |")
        if "shadow_prt_vs_original" in o:
            lines.append(f"| … in the shadow region (noise-corrected) | {_pct(o['shadow_prt_vs_original'])} "
                         f"({_pct(o['shadow_prt_vs_original_noise_corrected'])}) |")
        if "shadow_ratio" in o and o["shadow_ratio"].get("applicable"):
            r = o["shadow_ratio"]
            lines.append(f"| shadow / surround ratio, PRT vs the original map | {r['ratio_prt']:.3f} vs "
                         f"{r['ratio_ref']:.3f} ({r['relative_difference']:+.1%}) |")
    for c in s.get("checks", []):
        if c["check"] == "shadow_ratio" and not c.get("applicable", True):
            lines.append(f"| shadow / surround luminance ratio | n/a: no clear cast shadow on the ground "
                         f"({c['shadow_pixels']} shadow, {c['surround_pixels']} surround pixels) |")
        elif c["check"] == "shadow_ratio":
            lines.append(f"| shadow / surround luminance ratio, PRT vs Mitsuba | {c['ratio_prt']:.3f} vs "
                         f"{c['ratio_ref']:.3f} ({c['relative_difference']:+.1%}, tolerance ±{c['tolerance']:.0%}): "
                         f"{'pass' if c['passed'] else 'FAIL'} |")
        elif c["check"] == "highlight":
            lines.append(f"| highlight offset / peak ratio | {c['offset_px']:.2f} px (≤ {c['max_offset_px']}) / "
                         f"{c['peak_ratio']:.3f} (±{c['peak_tolerance']:.0%}): {'pass' if c['passed'] else 'FAIL'} |")
    if "strokes" in s:
        st = s["strokes"]
        lines.append(f"| consistent strokes within CIEDE2000 ≤ {st['bound']} of Mitsuba | {st['within_bound']} of "
                     f"{st['n_measured']} (max {st['max_delta_e']:.2f}, mean {st['mean_delta_e']:.2f}; "
                     f"{st['n_inconsistent']} inconsistent) |")
    if "input" in s and "srbf_fit" in s["input"]:
        f = s["input"]["srbf_fit"]
        lines.append(f"| env map -> {e['l_srbfs']} L-SRBFs: diffuse irradiance error / power ratio | "
                     f"{_pct(f['irradiance'])} / {f['power']:.3f} |")
    t = s["timings"]
    lines += ["", f"Time: {t['total_seconds']:.1f} s in all (PRT image {t['prt_seconds']:.2f} s, reference "
              f"{t['reference_seconds']:.1f} s" + (f", vertex reference {t['vertex_reference_seconds']:.1f} s"
                                                   if "vertex_reference_seconds" in t else "") + ").", ""]
    if "strokes" in s and s["strokes"]["per_stroke"]:
        lines += ["| stroke | brush | painted (HDR) | Mitsuba (HDR) | CIEDE2000 vs Mitsuba | vs PRT |",
                  "|---|---|---|---|---|---|"]
        for k in s["strokes"]["per_stroke"]:
            if "delta_e" in k:
                lines.append(f"| {k['id']} | {k['brush']} | {_rgb(k['painted'])} | {_rgb(k['mitsuba'])} | "
                             f"{k['delta_e']:.2f}{'' if k['consistent'] else ' (inconsistent)'} | "
                             f"{k.get('delta_e_prt', float('nan')):.2f} |")
            else:
                lines.append(f"| {k['id']} | {k['brush']} | {_rgb(k['painted'])} | faces away | – | – |")
        lines.append("")
    lines += ["Definitions: " + "; ".join(f"**{k}**: {v}" for k, v in s["definitions"].items()) + ".", ""]
    return "\n".join(lines)


def _rgb(x) -> str:
    return "(" + ", ".join(f"{v:.3g}" for v in x) + ")"


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def write_report(ev: Evaluation, out_dir, *, figure: bool = True) -> dict:
    """Write ``compare.png``, ``report.json`` and ``report.md`` into ``out_dir``; returns the paths. With
    ``figure=False`` the caller draws ``compare.png`` itself (``compare_figure(ev, paths["compare"])``: ``ibrush
    check`` draws each case's while the next case runs)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"compare": out / "compare.png", "json": out / "report.json", "markdown": out / "report.md"}
    if figure:
        compare_figure(ev, paths["compare"])
    atomic_write(paths["json"], json.dumps(_jsonable(ev.summary), indent=2))
    atomic_write(paths["markdown"], markdown(ev.summary))
    return paths
