"""Accuracy study: PRT error against Mitsuba ``direct`` while the engine settings change.

``python -m validation.study [--study FILE.toml] [--out results/study] [--scheduler tcp://HOST:8786 | local | serial]
[--workers N] [--store URL]``

The study is described by a study file (:mod:`validation.studyfile`); without ``--study`` it is
the built-in sweep, ``validation/studies/accuracy.toml``: scenes (:mod:`validation.scenes`,
about 3.5k vertices, 128 x 128) ``statue`` (diffuse statue on a plane, cast shadows), ``teapot``
(roughplastic GGX), ``gold_teapot`` (roughconductor GGX, Au); around the defaults (642 T-SRBFs,
least squares, visibility 6 x 32², transfer 6 x 8², 162 L-SRBFs, GGX alpha 0.3) one parameter at
a time takes each of its values:

==========================  =========================================  ==================
parameter                   values                                     scenes
==========================  =========================================  ==================
``t_srbfs``                 162, 642, 2562                             all
``projection``              independent, least_squares, direct         all
``visibility_resolution``   8, 16, 32 (texels per cube face side)      all
``transfer_resolution``     4, 8, 16                                   all
``l_srbfs``                 162, 642                                   all
``roughness`` (GGX alpha)   0.1, 0.2, 0.3, 0.5                         glossy ones
==========================  =========================================  ==================

Lighting cases (issue 12, parameter ``lighting``, at the default settings; ``lighting_cases`` of
the study file): each scene under ``studio_small_03`` (``../shared/data``, when present) and
under the generated ``sunsky`` map (:mod:`validation.sunsky`), both imported as ibrush does
(sharp regions split off, the rest on the L-SRBFs, :func:`validation.inputs.envmap_inputs`);
these rows also hold ``original_rel_rmse`` (PRT against Mitsuba under the *original* map) and
``original_fit_rel_rmse`` (Mitsuba under the approximation against Mitsuba under the original),
with the original reference's noise, the shadow region against the original and what the split
kept (``sharp_discs``, ``sharp_regions``, ``sharp_power_share``). ``--only lighting`` runs just these;
a study file's ``{ folder = ... }`` lighting case is a folder of maps, and the run then also writes
the map catalogue: ``catalogue.md`` (one row per map, both noise-corrected and raw) and
``catalogue.png`` (each map, its split, PRT beside Mitsuba under the original;
``validation/studies/maps.toml``, issue 21).

It runs as a graph of tasks (:mod:`validation.distributed`) on a Dask ``LocalCluster`` sized to
this machine by default, on an existing cluster with ``--scheduler tcp://HOST:8786``, or in this
process with ``--scheduler serial``: one **reference** task per scene, lighting, roughness and
seed pair (two Mitsuba ``direct`` renders, the per-vertex reference, the pixel geometry and the
blocked-light fractions for the shadow mask), one **visibility** task per mesh and visibility
resolution (the engine precomputation), and one **cell** per (scene, lighting, seeds, setting)
that needs both. Each writes its result to the store (:mod:`validation.store`, content-hash
keyed; ``--store``, by default ``--out`` itself), so a rerun computes only missing cells.

Each row of ``results.csv`` holds the object-pixel relative RMSE (measured and with the
reference's noise taken out), its per-pixel percentiles, the relative RMSE over the visible
vertices, in the shadow and highlight regions, the reference noise, and whether the study file's
bounds hold. Rows are sorted and numbers formatted (6 significant digits), so the same study
file gives the same ``results.csv``, ``results.md``, ``error_vs_parameter.png`` and
``compare_<scene>.png`` however it was scheduled. Times are kept apart, in ``timings.csv``,
``timings.md`` and ``time_vs_error.png``: precomputation (visibility cast + tables), one view
change (``engine.view``, after a warm-up call), one lighting change (``T' L``), each cell's
compute time, and the sweep's total compute and wall time. All times are wall-clock on whatever
machine runs it (2 shared cores here): rough.
"""
from __future__ import annotations

import argparse
import csv
import io
import sys
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np

from ibrush.core.cache import atomic_write
from ibrush.core.errors import IbrushError
from ibrush.engine.images import auto_tonemap, to_display
from ibrush.engine.transfer import TransferEngine

from . import metrics
from . import studyscenes as cases
from .distributed import Task, TaskGraph, add_run_arguments, run_graph, summary_line
from .metrics import PixelGeometry
from .reference import downsample_envmap, render_reference, render_vertex_reference
from .report import ReferenceNoise, compare_figure, evaluate
from .store import Store, content_key
from .studyfile import DEFAULTS, LightingSpec, Study, bounds_status, builtin, load_study
from .studyscenes import HDR_MAP, is_rough, original_image

SWEEP = {
    "t_srbfs": [162, 642, 2562],
    "projection": ["independent", "least_squares", "direct"],
    "visibility_resolution": [8, 16, 32],
    "transfer_resolution": [4, 8, 16],
    "l_srbfs": [162, 642],
    "roughness": [0.1, 0.2, 0.3, 0.5],
}
SCENES = ("statue", "teapot", "gold_teapot")
#: the built-in env-map lighting cases (``parameter = "lighting"``), see the module docstring
LIGHTINGS = ("studio_small_03", "sunsky")
KEY_COLUMNS = ["scene", "lighting", "seeds", "parameter", "value"]
SETTING_COLUMNS = ["t_srbfs", "projection", "visibility_resolution", "transfer_resolution", "l_srbfs", "roughness"]
METRIC_COLUMNS = ["rel_rmse", "rel_rmse_noise_corrected", "p50", "p95", "p99", "vertex_rel_rmse", "shadow_rel_rmse",
                  "highlight_rel_rmse", "reference_noise", "vertex_reference_noise", "original_rel_rmse",
                  "original_fit_rel_rmse", "original_noise", "original_rel_rmse_noise_corrected",
                  "original_fit_rel_rmse_noise_corrected", "original_shadow_rel_rmse",
                  "original_shadow_rel_rmse_noise_corrected", "sharp_discs",
                  "sharp_regions", "sharp_power_share"]
COLUMNS = KEY_COLUMNS + SETTING_COLUMNS + METRIC_COLUMNS + ["spp", "n_vertices", "bounds"]
TIMING_COLUMNS = KEY_COLUMNS + ["precompute_s", "view_s", "lighting_s", "cell_s", "reference_s", "visibility_s"]


def configurations(scenes=SCENES, sweep=SWEEP, lightings=()):
    """``(scene, parameter, value, settings)`` for the one-at-a-time sweep; the default setting
    appears once per scene, as parameter ``"default"`` (unless only lighting cases are run), then
    one row per lighting case of ``lightings`` (names, :data:`LIGHTINGS`)."""
    st = Study(kind="accuracy", name="", scenes=list(scenes), lightings=[], seeds=[(1, 2)], spp=1, sweep=dict(sweep),
               lighting_cases=[LightingSpec(n, n) for n in lightings])
    out = []
    for sc in scenes:
        cells = st.settings(is_rough(sc))
        out += [(sc, p, v, s) for p, v, s in cells if p == "default"]
        out += [(sc, "lighting", n, dict(DEFAULTS)) for n in lightings]
        out += [(sc, p, v, s) for p, v, s in cells if p != "default"]
    return out


def lighting_case(name: str):
    """The :class:`~validation.studyfile.LightingSpec` of a built-in lighting case
    (``"studio_small_03"``: ``../shared/data``'s HDR map; ``"sunsky"``: generated), or None where
    its map is not available."""
    if name == "sunsky":
        return LightingSpec("sunsky", "sunsky")
    if name == "studio_small_03":
        return LightingSpec(str(HDR_MAP), name) if HDR_MAP.exists() else None
    raise ValueError(f"unknown lighting case {name!r}")


def lighting_image(name: str):
    """The original map of a built-in lighting case, or None where it is not available."""
    spec = lighting_case(name)
    return None if spec is None else original_image(spec.spec)


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return [r for r in csv.DictReader(fh) if r.get("scene")]


# --------------------------------------------------------------------------- the graph
def _seeds_label(seeds) -> str:
    return f"{seeds[0]}-{seeds[1]}"


def build_tasks(study) -> list:
    """The task graph of an accuracy ``study`` (module docstring), references and visibility
    casts first, then the cells in row order."""
    graph = TaskGraph()
    add = graph.add
    for name in study.scenes:
        rough = cases.is_rough(name)
        settings = study.settings(rough)
        for li, base in enumerate(study.lightings):
            for seeds in study.seeds:
                items = [(base, p, v, st, None) for p, v, st in settings if p == "default"]
                if li == 0:  # the lighting cases, at the defaults, once per scene and seed pair
                    items += [(c, "lighting", c.label, dict(study.defaults), c) for c in study.lighting_cases]
                items += [(base, p, v, st, None) for p, v, st in settings if p != "default"]
                for lspec, param, value, st, case in items:
                    sspec = cases.scene_spec(name, roughness=st["roughness"] if rough else None,
                                             resolution=study.resolution)
                    sc = cases.build_scene(sspec)
                    L = cases.build_lighting(lspec.spec, name, st["l_srbfs"])
                    ref_desc = {"what": "accuracy reference", "scene": cases.scene_description(sc),
                                "lighting": cases.lighting_key(L), "spp": study.spp, "vertex_spp": study.vertex_spp,
                                "seeds": list(seeds), "integrator": "direct", "mitsuba": _mitsuba_version()}
                    rkey = add(Task(content_key(ref_desc), "refs", "npz", "validation.study:reference_task",
                                    {"scene": sspec, "lighting": lspec.spec, "scene_name": name,
                                     "l_srbfs": st["l_srbfs"], "spp": study.spp, "vertex_spp": study.vertex_spp,
                                     "seeds": list(seeds)}, (), f"reference {name} / {lspec.label} / {st['l_srbfs']}"))
                    vkey = add(Task(cases.visibility_key(sc, st["visibility_resolution"]), "visibility", "npz",
                                    "validation.studyscenes:visibility_task",
                                    {"scene": sspec, "resolution": st["visibility_resolution"]}, (),
                                    f"visibility {name} / {st['visibility_resolution']}"))
                    deps = [rkey, vkey]
                    okey = None
                    if case is not None:  # Mitsuba under the original map, for the original_* columns
                        odesc = {"what": "original-map reference", "scene": cases.scene_description(sc),
                                 "image": content_key({}, cases.original_image(case.spec).astype(np.float32)),
                                 "spp": study.spp, "seeds": list(seeds), "mitsuba": _mitsuba_version()}
                        okey = add(Task(content_key(odesc), "originals", "json", "validation.study:original_task",
                                        {"scene": sspec, "image": case.spec, "spp": study.spp, "seeds": list(seeds)},
                                        (), f"original {name} / {case.label}"))
                        deps.append(okey)
                    row_key = {"scene": name, "lighting": base.label, "seeds": _seeds_label(seeds),
                               "parameter": param, "value": _fmt(value)}
                    compare = param in ("default", "lighting")
                    cdesc = {"what": "accuracy cell", "ref": rkey, "vis": vkey, "original": okey, "settings": st,
                             "row": row_key, "compare": compare}
                    add(Task(content_key(cdesc), "cells", "json", "validation.study:cell_task",
                             {"scene": sspec, "lighting": lspec.spec, "scene_name": name, "settings": st,
                              "row": row_key, "ref": rkey, "vis": vkey, "compare": compare,
                              "original": case.spec if case is not None else None,
                              "spp": study.spp, "vertex_spp": study.vertex_spp, "seeds": list(seeds)},
                             tuple(deps), f"{name} {param}={value}", True))
    return graph.tasks()


def _mitsuba_version() -> str:
    return version("mitsuba")


# --------------------------------------------------------------------------- tasks
def reference_task(store, task) -> dict:
    """Image + per-vertex reference and blocked light of one scene and lighting, rendered into the
    store's reference cache (:mod:`validation.refcache`, active while a task runs), and the pixel
    geometry, stored as ``refs/<key>.npz``."""
    s = task.spec
    sc = cases.build_scene(s["scene"])
    L = cases.build_lighting(s["lighting"], s["scene_name"], s["l_srbfs"])
    seeds = tuple(s["seeds"])
    ref = render_reference(sc, L, spp=s["spp"], seeds=seeds)
    vref = render_vertex_reference(sc, L, spp=s["vertex_spp"], seeds=seeds) if s["vertex_spp"] else None
    t0 = time.perf_counter()
    geo = metrics.pixel_geometry(sc, sc.camera)
    metrics.blocked_light(sc, L, geo)
    t_geo = time.perf_counter() - t0
    store.put_npz("refs", task.key, geo_hit=geo.hit, geo_points=geo.points, geo_normals=geo.normals,
                  geo_part=geo.part, geo_face=geo.face,
                  seconds=np.array(ref.seconds + (vref.seconds if vref else 0.0) + t_geo))
    return {}


def original_task(store, task) -> dict:
    """Mitsuba under a lighting case's original env map, rendered into the reference cache."""
    s = task.spec
    sc = cases.build_scene(s["scene"])
    ref = render_reference(sc, cases.original_image(s["image"]), spp=s["spp"], seeds=tuple(s["seeds"]))
    store.put_json("originals", task.key, {"seconds": ref.seconds})
    return {}


def load_reference(store, key, sc, L, spec):
    """``(ReferenceImage, ReferenceVertices, PixelGeometry, blocked, seconds)`` of a reference task:
    the renders from the reference cache (a miss renders again), the geometry from ``refs/<key>.npz``."""
    z = store.get_npz("refs", key)
    geo = PixelGeometry(z["geo_hit"], z["geo_points"], z["geo_normals"], z["geo_part"], z["geo_face"])
    seeds = tuple(spec["seeds"])
    ref = render_reference(sc, L, spp=spec["spp"], seeds=seeds)
    # vertex_spp = 0: no per-vertex reference (vref None, its columns NaN)
    vref = render_vertex_reference(sc, L, spp=spec["vertex_spp"], seeds=seeds) if spec["vertex_spp"] else None
    return ref, vref, geo, metrics.blocked_light(sc, L, geo), float(z["seconds"])


def cell_task(store, task) -> dict:
    """One row: the engine of one setting against the stored reference (and, for the default
    setting, the comparison figure, stored as ``figures/<key>.png``)."""
    s = task.spec
    st = s["settings"]
    sc = cases.build_scene(s["scene"])
    L = cases.build_lighting(s["lighting"], s["scene_name"], st["l_srbfs"])
    ref, vref, geo, blocked, t_ref = load_reference(store, s["ref"], sc, L, s)
    vis, t_vis = cases.load_visibility(store, s["vis"], sc)
    t0 = time.perf_counter()
    eng = TransferEngine(sc, vis, t_count=st["t_srbfs"], transfer_resolution=st["transfer_resolution"],
                         projection=st["projection"])
    pre = t_vis + time.perf_counter() - t0
    eye = np.array(sc.camera.origin)
    eng.view(eye, L.centres, L.bandwidths)  # warm-up (kernel compile, caches)
    t0 = time.perf_counter()
    view = eng.view(eye + 1e-6, L.centres, L.bandwidths)
    t_view = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(5):
        view.radiance(L.coeffs)
    t_light = (time.perf_counter() - t0) / 5
    ev = evaluate(sc, L, engine=eng, reference=ref, vertex_reference=vref, geometry=geo, blocked=blocked,
                  seeds=ref.seeds, checks_on=False)
    if s["compare"]:
        store.put_bytes("figures", task.key, "png", compare_figure(ev))
    im = ev.summary["image"]
    extra = {}
    if s.get("original"):
        original = render_reference(sc, cases.original_image(s["original"]), spp=s["spp"], seeds=tuple(s["seeds"]))
        original.measure_noise(ev.obj)
        prt_vs = metrics.rel_rmse(ev.prt_rgb, original.rgb, ev.obj)
        fit_vs = metrics.rel_rmse(ref.rgb, original.rgb, ev.obj)
        shadow = ev.arrays["shadow"]
        s_err = metrics.rel_rmse(ev.prt_rgb, original.rgb, shadow) if shadow.any() else float("nan")
        split = cases.split_info(s["original"])
        extra = {"original_rel_rmse": prt_vs,
                 "original_fit_rel_rmse": fit_vs,
                 "original_noise": original.noise,
                 "original_rel_rmse_noise_corrected": metrics.noise_corrected(prt_vs, original.noise),
                 "original_fit_rel_rmse_noise_corrected": metrics.noise_corrected(
                     fit_vs, float(np.hypot(ref.noise, original.noise))),
                 "original_shadow_rel_rmse": s_err,
                 "original_shadow_rel_rmse_noise_corrected": metrics.noise_corrected(
                     s_err, ReferenceNoise.of(original, shadow)) if shadow.any() else float("nan"),
                 "sharp_discs": split["n_discs"], "sharp_regions": split["n_regions"],
                 "sharp_power_share": split["sharp_power_share"]}
        # the catalogue's contact sheet (write_outputs): PRT and Mitsuba under the original, linear RGB
        store.put_npz("catalogue", task.key, prt=ev.prt_rgb.astype(np.float32),
                      original=original.rgb.astype(np.float32), obj=ev.obj)
    metrics_ = {**extra, "rel_rmse": im["rel_rmse"], "rel_rmse_noise_corrected": im["rel_rmse_noise_corrected"],
                **im["pixel_rel_error"],
                "vertex_rel_rmse": ev.summary.get("vertices", {}).get("rel_rmse", float("nan")),
                "shadow_rel_rmse": im.get("shadow", {}).get("rel_rmse", float("nan")),
                "highlight_rel_rmse": im.get("highlight", {}).get("rel_rmse", float("nan")),
                "reference_noise": ref.noise, "vertex_reference_noise": vref.noise if vref else float("nan"),
                "spp": ref.spp,
                "n_vertices": sc.n_vertices}
    row = {**s["row"], **{k: st[k] for k in SETTING_COLUMNS}, **metrics_}
    timings = {**s["row"], "precompute_s": pre, "view_s": t_view, "lighting_s": t_light, "reference_s": t_ref,
               "visibility_s": t_vis}
    store.put_json("cells", task.key, {"row": row, "timings": timings, "figure": bool(s["compare"])})
    return {}


# --------------------------------------------------------------------------- running
def run_study(study, out, *, store=None, scheduler="serial", n_workers=None, progress=True, client=None,
              log=print) -> tuple[list[dict], object]:
    """Run (or resume) ``study`` into ``out``; returns ``(rows, RunStats)``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = Store(store or out)
    tasks = build_tasks(study)
    stats = run_graph(tasks, store, scheduler=scheduler, n_workers=n_workers, progress=progress, client=client,
                      desc="accuracy study", log=log)
    rows, timings = collect(study, tasks, store, stats)
    write_outputs(out, rows, timings=timings, stats=stats, store=store, tasks=tasks, study=study)
    return rows, stats


def collect(study, tasks, store, stats) -> tuple[list[dict], list[dict]]:
    """The formatted rows and timing rows of every cell, in the study's order."""
    rows, timings = [], []
    for t in tasks:
        if not t.is_cell:
            continue
        c = store.get_json("cells", t.key)
        row = dict(c["row"])
        row["bounds"] = bounds_status(row, study.bound(row["scene"]))
        rows.append({k: _fmt(row.get(k)) for k in COLUMNS})
        tm = dict(c["timings"])
        tm["cell_s"] = stats.seconds.get(t.key, float("nan"))
        timings.append({k: _fmt(tm.get(k)) for k in TIMING_COLUMNS})
    return rows, timings





def run(out: Path, *, scenes=SCENES, spp: int = 1024, vertex_spp: int = 512, seeds=(1, 2), sweep=SWEEP,
        progress: bool = True, fresh: bool = False, lightings=(), scheduler: str = "serial", n_workers=None,
        store=None, study=None) -> list[dict]:
    """Run (or resume) the one-at-a-time sweep of ``scenes`` into ``out``; returns all rows.

    ``fresh`` forgets the cells already in the store (the references and visibility casts are
    kept: they are content-keyed, so they are still right)."""
    if study is None:
        cases = []
        for n in lightings:
            c = lighting_case(n)
            if c is None:
                print(f"[study] lighting case {n}: map not available, skipped", file=sys.stderr)
            else:
                cases.append(c)
        study = Study(kind="accuracy", name="accuracy study", scenes=list(scenes),
                      lightings=[LightingSpec("scene", "scene")], seeds=[tuple(seeds)], spp=spp,
                      vertex_spp=vertex_spp, sweep=dict(sweep), lighting_cases=cases)
    out = Path(out)
    if fresh:
        _forget_cells(study, store or out)
    rows, _ = run_study(study, out, store=store, scheduler=scheduler, n_workers=n_workers, progress=progress,
                        log=None)
    return rows


def _fmt(v):
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6g}"
    return "" if v is None else str(v)


# --------------------------------------------------------------------------- outputs
def _f(r, k):
    try:
        return float(r[k])
    except (KeyError, ValueError, TypeError):
        return float("nan")


def _pct(x):
    return "–" if not np.isfinite(x) else f"{x:.2%}"


def _cases(rows) -> list:
    """The (scene, lighting, seeds) cases of ``rows`` in order, with their display labels."""
    keys = list(dict.fromkeys((r["scene"], r.get("lighting", "scene"), r.get("seeds", "")) for r in rows))
    many_l = len({k[1] for k in keys}) > 1
    many_s = len({k[2] for k in keys}) > 1
    out = []
    for k in keys:
        lab = k[0]
        if many_l:
            lab += f" / {k[1]}"
        if many_s:
            lab += f" (seeds {k[2]})"
        out.append((k, lab))
    return out


def _case_of(r) -> tuple:
    return (r["scene"], r.get("lighting", "scene"), r.get("seeds", ""))


def markdown_tables(rows, study=None) -> str:
    """The default-settings table, one table per swept parameter, and the rows over a bound."""
    defaults = study.defaults if study is not None else DEFAULTS
    sweep = study.sweep if study is not None else SWEEP
    lines = ["## Default settings", "",
             "{t_srbfs} T-SRBFs ({projection}), {l_srbfs} L-SRBFs, visibility 6 x {visibility_resolution}², "
             "transfer 6 x {transfer_resolution}², GGX alpha {roughness}; ".format(**defaults) +
             "Mitsuba `direct` 2 x {} spp.".format(rows[0]["spp"] if rows else "?"), "",
             "| case | vertices | object-pixel relRMSE | noise-corrected | ref. noise | p50 / p95 / p99 | "
             "vertex relRMSE | shadow | highlight |",
             "|---|---|---|---|---|---|---|---|---|"]
    cases = _cases(rows)
    label = dict(cases)
    for r in rows:
        if r["parameter"] != "default":
            continue
        lines.append(f"| {label[_case_of(r)]} | {r['n_vertices']} | {_pct(_f(r, 'rel_rmse'))} | "
                     f"{_pct(_f(r, 'rel_rmse_noise_corrected'))} | {_pct(_f(r, 'reference_noise'))} | "
                     f"{_pct(_f(r, 'p50'))} / {_pct(_f(r, 'p95'))} / {_pct(_f(r, 'p99'))} | "
                     f"{_pct(_f(r, 'vertex_rel_rmse'))} | {_pct(_f(r, 'shadow_rel_rmse'))} | "
                     f"{_pct(_f(r, 'highlight_rel_rmse'))} |")
    lit = [r for r in rows if r["parameter"] == "lighting"]
    if lit:
        lines += ["", "## Lighting cases (env maps imported with their sharp lights split off)", "",
                  "| case | lighting | PRT vs Mitsuba under ibrush's lighting (noise-corr.) | PRT vs Mitsuba under "
                  "the original map | the lighting alone | original ref. noise | shadow |",
                  "|---|---|---|---|---|---|---|"]
        for r in lit:
            lines.append(f"| {label[_case_of(r)]} | {r['value']} | {_pct(_f(r, 'rel_rmse'))} "
                         f"({_pct(_f(r, 'rel_rmse_noise_corrected'))}) | {_pct(_f(r, 'original_rel_rmse'))} | "
                         f"{_pct(_f(r, 'original_fit_rel_rmse'))} | {_pct(_f(r, 'original_noise'))} | "
                         f"{_pct(_f(r, 'shadow_rel_rmse'))} |")
    if any(r["parameter"] == "grid" for r in rows):
        lines += ["", "## Grid", "", "| case | settings | object-pixel relRMSE | noise-corrected |", "|---|---|---|---|"]
        for r in rows:
            if r["parameter"] in ("grid", "default"):
                lines.append(f"| {label[_case_of(r)]} | {r['value'] or 'defaults'} | {_pct(_f(r, 'rel_rmse'))} | "
                             f"{_pct(_f(r, 'rel_rmse_noise_corrected'))} |")
    else:
        for p in sweep:
            lines += ["", f"## {p}", "", "object-pixel relRMSE (noise-corrected in brackets)", "",
                      "| value | " + " | ".join(lab for _, lab in cases) + " |", "|---|" + "---|" * len(cases)]
            for v in sweep[p]:
                cells = []
                for case, _ in cases:
                    r = _find(rows, case, p, v, defaults)
                    cells.append("n/a" if r is None else
                                 f"{_pct(_f(r, 'rel_rmse'))} ({_pct(_f(r, 'rel_rmse_noise_corrected'))})")
                mark = " (default)" if v == defaults[p] else ""
                lines.append(f"| {v}{mark} | " + " | ".join(cells) + " |")
    bounded = [r for r in rows if r.get("bounds")]
    if bounded:
        over = [r for r in bounded if r["bounds"] != "ok"]
        lines += ["", "## Bounds of interest", "", f"{len(bounded) - len(over)} of {len(bounded)} rows within "
                  "the study file's bounds."]
        if over:
            lines += ["", "| case | parameter | value | over |", "|---|---|---|---|"]
            lines += [f"| {label[_case_of(r)]} | {r['parameter']} | {r['value']} | {r['bounds'][6:]} |" for r in over]
    return "\n".join(lines) + "\n"


def timings_markdown(rows, timings, stats=None) -> str:
    """Times per cell and in total (rough wall-clock; not part of the reproducible outputs)."""
    label = dict(_cases(rows))
    lines = ["# ibrush accuracy study: times", "",
             "Wall-clock on whatever ran each task (shared cores: rough). `cell` is the compute time of the cell "
             "task in this run (blank when it came from the store); precomputation = visibility cast + engine tables.",
             ""]
    if stats is not None:
        n_cells = stats.computed.get("cells", 0)
        lines += [f"- scheduler: {stats.scheduler}, {stats.n_workers} worker(s)",
                  f"- tasks computed: " + (", ".join(f"{v} {k}" for k, v in sorted(stats.computed.items())) or "none")
                  + "; found in the store: " + (", ".join(f"{v} {k}" for k, v in sorted(stats.cached.items()))
                                                or "none"),
                  f"- total compute {stats.total_compute_s:.1f} s, wall {stats.wall_s:.1f} s"
                  + (f", {n_cells / (stats.wall_s / 60):.2f} cells per minute" if n_cells and stats.wall_s > 0 else ""),
                  ""]
    lines += ["| case | parameter | value | precompute | view change | lighting change | cell |",
              "|---|---|---|---|---|---|---|"]
    for r, t in zip(rows, timings):
        cell = _f(t, "cell_s")
        lines.append(f"| {label[_case_of(r)]} | {r['parameter']} | {r['value']} | {_f(t, 'precompute_s'):.2f} s | "
                     f"{_f(t, 'view_s') * 1e3:.0f} ms | {_f(t, 'lighting_s') * 1e3:.2f} ms | "
                     + (f"{cell:.1f} s" if np.isfinite(cell) else "") + " |")
    return "\n".join(lines) + "\n"


def _find(rows, case, param, value, defaults=DEFAULTS):
    for r in rows:
        if _case_of(r) != case:
            continue
        if r["parameter"] == param and str(r["value"]) == _fmt(value):
            return r
        if value == defaults[param] and r["parameter"] == "default":
            if param == "roughness" and not _is_rough(case[0]):
                return None
            return r
    return None


def _is_rough(scene):
    return is_rough(scene)


def _savefig(fig, path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, metadata={"Software": None})
    atomic_write(path, buf.getvalue())


def catalogue_markdown(rows) -> str:
    """The map catalogue (the lighting cases of the rows, issue 21): per map what the import kept as
    sharp lights, then per scene PRT vs Mitsuba under the original map, the lighting alone and the
    shadow region against the original (noise-corrected), in %."""
    lit = [r for r in rows if r["parameter"] == "lighting" and r.get("original_rel_rmse")]
    if not lit:
        return ""
    scenes = list(dict.fromkeys(r["scene"] for r in lit))
    maps = list(dict.fromkeys(r["value"] for r in lit))
    head = "| map | kept (discs + regions, power share) | " + " | ".join(
        f"{sc}: PRT vs original | {sc}: the lighting alone | {sc}: shadow region" for sc in scenes) + " |"
    lines = [head, "|---|---|" + "---:|" * (3 * len(scenes))]
    for m in maps:
        first = next(r for r in lit if r["value"] == m)
        kept = (f"{int(_f(first, 'sharp_discs'))} + {int(_f(first, 'sharp_regions'))}, "
                f"{100 * _f(first, 'sharp_power_share'):.1f} %")
        cells = []
        for sc in scenes:
            r = next((r for r in lit if r["value"] == m and r["scene"] == sc), None)
            if r is None:
                cells += ["–"] * 3
                continue
            cells += [f"{100 * _f(r, k):.2f} ({100 * _f(r, raw):.2f})" if np.isfinite(_f(r, k)) else "–"
                      for k, raw in (("original_rel_rmse_noise_corrected", "original_rel_rmse"),
                                     ("original_fit_rel_rmse_noise_corrected", "original_fit_rel_rmse"),
                                     ("original_shadow_rel_rmse_noise_corrected", "original_shadow_rel_rmse"))]
        lines.append(f"| {m} | {kept} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _map_display(img, height: int = 64) -> np.ndarray:
    """A lat-long map ``(H, W, 3)`` as ``(height, 2 height, 3)`` sRGB floats in [0, 1] (area-averaged,
    exposed so that the 99th-percentile luminance is white)."""
    x = downsample_envmap(img, height)
    lum = x @ np.array([0.2126, 0.7152, 0.0722])
    return np.clip(x / max(float(np.percentile(lum, 99)), 1e-30), 0, 1) ** (1 / 2.2)


def contact_sheet(out: Path, rows, store, tasks) -> bool:
    """``catalogue.png``: one row per map of the lighting cases: the map, its split (the smooth
    remainder, the pixels the sharp lights took tinted red), then per scene PRT beside Mitsuba under
    the original map (one tone map per pair, from Mitsuba's object pixels). False without such rows."""
    cells = [(t, r) for t, r in zip([t for t in tasks if t.is_cell], rows)
             if r["parameter"] == "lighting" and t.spec.get("original") and store.exists("catalogue", t.key, "npz")]
    if not cells:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    maps = list(dict.fromkeys(t.spec["original"] for t, _ in cells))
    scenes = list(dict.fromkeys(r["scene"] for _, r in cells))
    ncol = 2 + 2 * len(scenes)
    fig, axs = plt.subplots(len(maps), ncol, figsize=(2.0 * ncol + 1.0, 1.75 * len(maps) + 0.4), squeeze=False,
                            gridspec_kw={"width_ratios": [2, 2] + [1] * (2 * len(scenes))})
    for i, spec in enumerate(maps):
        img, rem, taken = cases.split_images(spec)
        ax = axs[i]
        ax[0].imshow(_map_display(img))
        ax[0].set_ylabel(Path(spec).stem, fontsize=8)
        ax[0].set_title("map" if i == 0 else "", fontsize=8)
        rd = _map_display(rem)
        tk = downsample_envmap(np.repeat(taken[..., None], 3, -1).astype(np.float64), rd.shape[0])[..., 0] > 0
        rd[tk] = 0.4 * rd[tk] + 0.6 * np.array([1.0, 0.0, 0.0])
        ax[1].imshow(rd)
        info = cases.split_info(spec)
        ax[1].set_title(f"split: {info['n_discs']} disc(s) + {info['n_regions']} region(s), "
                        f"{100 * info['sharp_power_share']:.0f} % sharp", fontsize=7)
        for j, sc in enumerate(scenes):
            hit = [(t, r) for t, r in cells if t.spec["original"] == spec and r["scene"] == sc]
            for a in ax[2 + 2 * j: 4 + 2 * j]:
                a.set_xticks([]), a.set_yticks([])
            if not hit:
                continue
            t, r = hit[0]
            z = store.get_npz("catalogue", t.key)
            obj = z["obj"].astype(np.float32)
            tm = auto_tonemap(z["original"], obj)
            ax[2 + 2 * j].imshow(to_display(z["prt"], obj, tm))
            ax[3 + 2 * j].imshow(to_display(z["original"], obj, tm))
            ax[2 + 2 * j].set_title(f"{sc} PRT, {100 * _f(r, 'original_rel_rmse_noise_corrected'):.1f} %", fontsize=7)
            ax[3 + 2 * j].set_title(f"{sc} Mitsuba (original)", fontsize=7)
        for a in ax[:2]:
            a.set_xticks([]), a.set_yticks([])
    fig.tight_layout()
    _savefig(fig, out / "catalogue.png")
    plt.close(fig)
    return True


def plots(out: Path, rows, timings=None, study=None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    defaults = study.defaults if study is not None else DEFAULTS
    sweep = study.sweep if study is not None else SWEEP
    cases = _cases(rows)
    params = list(sweep)
    if params and not any(r["parameter"] == "grid" for r in rows):
        ncol = min(3, len(params))
        nrow = -(-len(params) // ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.4 * ncol, 3.75 * nrow), squeeze=False)
        for ax, p in zip(axes.ravel(), params):
            vals = sweep[p]
            x = np.arange(len(vals))
            for si, (case, lab) in enumerate(cases):
                rs = [_find(rows, case, p, v, defaults) for v in vals]
                y = [_f(r, "rel_rmse") if r is not None else np.nan for r in rs]
                yc = [_f(r, "rel_rmse_noise_corrected") if r is not None else np.nan for r in rs]
                if np.all(np.isnan(y)):
                    continue
                ax.plot(x, np.array(y) * 100, "o-", label=lab, color=f"C{si}")
                ax.plot(x, np.array(yc) * 100, "x--", color=f"C{si}", alpha=0.6)
            ax.set_xticks(x, [str(v) for v in vals])
            ax.set_title(p)
            ax.set_ylabel("object-pixel relRMSE (%)")
            ax.set_ylim(bottom=0)
            ax.grid(alpha=0.3)
        for ax in axes.ravel()[len(params):]:
            ax.axis("off")
        axes[0, 0].legend(fontsize=8)
        fig.suptitle("PRT vs Mitsuba direct, one setting changed at a time (solid: measured, dashed: noise-corrected)")
        fig.tight_layout()
        _savefig(fig, out / "error_vs_parameter.png")
        plt.close(fig)
    if not timings:
        return
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.8))
    markers = dict(zip(params + ["default", "grid"], "os^vDP*hH"))
    label = dict(cases)
    for si, (case, lab) in enumerate(cases):
        color = f"C{si}"
        for r, t in zip(rows, timings):
            if _case_of(r) != case:
                continue
            for k, (col, xl) in enumerate((("view_s", "view change (s)"), ("precompute_s", "precomputation (s)"))):
                ax[k].scatter(_f(t, col), _f(r, "rel_rmse") * 100, marker=markers.get(r["parameter"], "o"),
                              color=color, s=30)
                if r["parameter"] != "default":
                    ax[k].annotate(f"{r['parameter'][:4]}={r['value']}", (_f(t, col), _f(r, "rel_rmse") * 100),
                                   fontsize=6, alpha=0.7)
                ax[k].set_xlabel(xl)
        ax[0].scatter([], [], color=color, label=label[case])
    for a in ax:
        a.set_xscale("log")
        a.set_ylabel("object-pixel relRMSE (%)")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    fig.suptitle("time versus error (rough wall-clock times on 2 shared cores)")
    fig.tight_layout()
    _savefig(fig, out / "time_vs_error.png")
    plt.close(fig)


def _write_csv(path, rows, columns) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in columns})
    atomic_write(Path(path), buf.getvalue())


def write_outputs(out: Path, rows, *, timings=None, stats=None, store=None, tasks=None, study=None) -> None:
    """``results.csv``, ``results.md``, ``error_vs_parameter.png``, ``compare_*.png`` (identical for the
    same study file and seeds however it ran), ``timings.csv``, ``timings.md``, ``time_vs_error.png`` and,
    with lighting cases, ``catalogue.md`` and ``catalogue.png``."""
    out = Path(out)
    if not rows:
        return
    _write_csv(out / "results.csv", rows, COLUMNS)
    atomic_write(out / "results.md", "# ibrush accuracy study\n\n" + markdown_tables(rows, study))
    if timings is not None:
        _write_csv(out / "timings.csv", timings, TIMING_COLUMNS)
        atomic_write(out / "timings.md", timings_markdown(rows, timings, stats))
    plots(out, rows, timings, study)
    cat = catalogue_markdown(rows)
    if cat:
        atomic_write(out / "catalogue.md", "# ibrush map catalogue\n\n" + cat)
    if store is not None and tasks is not None:
        contact_sheet(out, rows, store, tasks)
        label = dict(_cases(rows))
        first = {}
        for t, r in zip([t for t in tasks if t.is_cell], rows):
            if t.spec.get("compare") and store.exists("figures", t.key, "png"):
                case = _case_of(r)
                name = r["scene"] if not first.get(r["scene"]) else \
                    "".join(ch if ch.isalnum() else "_" for ch in label[case])
                if r["parameter"] == "lighting":
                    name = f"{name}_{r['value']}"
                else:
                    first[r["scene"]] = True
                atomic_write(out / f"compare_{name}.png", store.get_bytes("figures", t.key, "png"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m validation.study", description=__doc__.split("\n\n")[0])
    add_run_arguments(ap, study_help="study file (TOML); default: the built-in sweep, validation/studies/accuracy.toml",
                      out="results/study")
    ap.add_argument("--scenes", nargs="+", help="only these scenes of the study file")
    ap.add_argument("--spp", type=int, help="override the study file's samples per pixel (each of two renders)")
    ap.add_argument("--vertex-spp", type=int)
    ap.add_argument("--seeds", type=int, nargs=2, help="override the study file's seed pairs with one pair")
    ap.add_argument("--fresh", action="store_true", help="recompute every cell (references and casts stay cached)")
    ap.add_argument("--only", nargs="+", help="sweep only these parameters ('lighting': only the lighting cases)")
    args = ap.parse_args(argv)
    try:
        study = load_study(args.study or builtin("accuracy"))
        if args.scenes:
            unknown = [s for s in args.scenes if s not in study.scenes]
            if unknown:
                raise IbrushError(f"not a scene of the study file: {', '.join(unknown)}", field="--scenes")
            study.scenes = [s for s in study.scenes if s in args.scenes]
        if args.only:
            unknown = [p for p in args.only if p not in study.sweep and p != "lighting"]
            if unknown:
                raise IbrushError(f"not a swept parameter of the study file: {', '.join(unknown)}", field="--only")
            study.sweep = {k: v for k, v in study.sweep.items() if k in args.only}
            if "lighting" not in args.only:
                study.lighting_cases = []
        for flag, attr in ((args.spp, "spp"), (args.vertex_spp, "vertex_spp")):
            if flag is not None:
                if flag < 1:
                    raise IbrushError("must be at least 1", field=f"--{attr.replace('_', '-')}")
                setattr(study, attr, flag)
        if args.seeds:
            if args.seeds[0] == args.seeds[1]:
                raise IbrushError("give two different seeds", field="--seeds")
            study.seeds = [tuple(args.seeds)]
    except IbrushError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    if args.fresh:
        _forget_cells(study, args.store or args.out)
    rows, stats = run_study(study, Path(args.out), store=args.store, scheduler=args.scheduler, n_workers=args.workers)
    print(markdown_tables(rows, study))
    print(summary_line(stats, len(rows)))
    print(f"wrote {args.out}/results.csv, results.md, error_vs_parameter.png, compare_*.png, timings.csv, "
          f"timings.md, time_vs_error.png ({time.perf_counter() - t0:.0f} s)")
    return 0


def _forget_cells(study, store_url) -> None:
    st = Store(store_url)
    for t in build_tasks(study):
        if t.is_cell and st.exists(t.kind, t.key, t.ext):
            st.fs.rm(st.path(t.kind, t.key, t.ext))





if __name__ == "__main__":
    sys.exit(main())
