"""Ground-truth recovery study (the paper's user study, Figure 15, automated).

``python -m validation.recovery [--study FILE.toml] [--out results/recovery] [--n 5 20 100] [--scheduler ...]``

The study is a study file (:mod:`validation.studyfile`, default ``validation/studies/recovery.toml``)
run as a task graph (:mod:`validation.distributed`): a target reference per scene and target, a
visibility cast per scene, a stroke set per repeat and a cell per N, each in the result store, so a
rerun computes only what is missing and the files are the same however it was scheduled (solve
times go to ``timings.csv`` / ``timings.md``).

For each scene and each known target environment:

1. the **target**: Mitsuba ``direct`` renders the scene under the target environment (an L-SRBF
   preset, the real HDR map ``../shared/data/envmaps/studio_small_03_1k.hdr`` when present,
   read with :func:`ibrush.io.images.read_hdr_image`, and the generated sun + sky map
   (:mod:`validation.sunsky`, sun 40 deg up; ``--no-sunsky`` skips it). A sun is beyond what the
   lobe solver can recover from diffuse dabs (the key-light tool is issue 11's): this target shows
   by how much;
2. **strokes**: ``N`` diffuse-brush dabs (:func:`ibrush.strokes.from_screen`, radius
   ``radius_px`` pixels) at random object pixels of the target (away from the silhouette, spread
   out by rejection sampling), each painted with the target's color there: the brush-weighted
   mean of Mitsuba's radiance toward the camera over the dab's vertices
   (:func:`validation.report.stroke_colors`), as a user picking colors from the target image;
3. **solve** (:class:`ibrush.solver.paper.Solver`, 162 L-SRBFs) and render the solved lighting with
   Mitsuba;
4. **error** of the solved rendering against the target over the object pixels: relative RMSE
   (linear HDR), the mean and 95th percentile of the per-pixel CIEDE2000 after the display tone
   map (the target's ROI exposure), and the stroke fidelity (CIEDE2000 at the strokes).

Each N is repeated (``--repeats``, default 3) with new random stroke sites; the table gives the
mean and range over the repeats, the pictures show the first.

Written into ``--out``: ``recovery.csv``, ``recovery.md`` and one picture per scene and target,
``recovery_<scene>_<target>.png``: the target (with the N = max strokes marked) and its env map,
then for each N the solved rendering with its strokes, the solved env map and the CIEDE2000 map.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from pathlib import Path as _P

import numpy as np

from ibrush.core.cache import atomic_write, bounded_cache
from ibrush.core.errors import IbrushError
from ibrush.core.tonemap import to_uint8
from ibrush.engine.images import auto_tonemap, to_display
from ibrush.engine.transfer import TransferEngine
from ibrush.lighting.model import Lighting
from ibrush.solver.paper import Solver
from ibrush.strokes import from_screen, strokes_from_dict, strokes_to_dict

from . import metrics
from . import studyscenes as cases
from .distributed import Task, add_run_arguments, run_graph, summary_line
from .refcache import active, use
from .reference import downsample_envmap, read_envmap, render_reference
from .report import ciede2000_display, stroke_colors, stroke_fidelity
from .store import Store, content_key
from .studyfile import DEFAULTS, LightingSpec, Study, _scene, bounds_status, builtin, load_study
from .studyscenes import HDR_MAP
from .sunsky import sunsky_latlong

NS = (5, 20, 100)
RADIUS_PX = 4.0


# --------------------------------------------------------------------------- strokes
def sample_pixels(obj, n: int, rng, *, erode: int = 2, min_dist: float | None = None) -> np.ndarray:
    """``n`` random ``(col, row)`` pixel centres inside ``obj`` (eroded by ``erode`` pixels), at
    least ``min_dist`` apart where possible (default: half the spacing of ``n`` evenly spread
    points); ``(n, 2)`` float."""
    from scipy import ndimage

    m = ndimage.binary_erosion(obj, iterations=erode) if erode else obj
    rows, cols = np.nonzero(m)
    if len(rows) == 0:
        raise ValueError("no object pixels to paint on")
    if min_dist is None:
        min_dist = 0.5 * np.sqrt(len(rows) / max(n, 1))
    order = rng.permutation(len(rows))
    chosen: list[int] = []
    for d in (min_dist, min_dist / 2, 0.0):
        for i in order:
            if len(chosen) >= n:
                break
            if i in chosen:
                continue
            if chosen and d > 0:
                dd = np.hypot(cols[chosen] - cols[i], rows[chosen] - rows[i])
                if dd.min() < d:
                    continue
            chosen.append(int(i))
        if len(chosen) >= n:
            break
    idx = np.array(chosen[:n])
    return np.stack([cols[idx] + 0.5, rows[idx] + 0.5], 1)


def paint_from_target(scene, camera, target, pixels, *, radius_px: float = RADIUS_PX, spp: int = 512,
                      seeds=(1, 2), prefix: str = "s") -> list:
    """Diffuse dabs at ``pixels (n, 2)`` painted with the target's color (module docstring)."""
    dabs = []
    for k, (c, r) in enumerate(pixels):
        try:
            dabs.append(from_screen(scene, camera, [[c, r]], (0.0, 0.0, 0.0), "diffuse", radius=radius_px,
                                    id=f"{prefix}{k}"))
        except IbrushError:  # a dab that covers no visible vertex is skipped
            continue
    colors = stroke_colors(scene, target, dabs, spp=spp, seeds=seeds)
    return [s.recolored(np.maximum(mit, 0.0)) for s, (mit, _) in zip(dabs, colors) if mit is not None]


# --------------------------------------------------------------------------- one recovery
@dataclass
class Recovery:
    n: int
    strokes: list
    lighting: object
    image: np.ndarray  # Mitsuba rendering under the solved lighting (H, W, 3)
    numbers: dict
    delta_e_map: np.ndarray


def delta_e_map(a_rgb, b_rgb, obj, tm) -> np.ndarray:
    """Per-pixel CIEDE2000 after the display tone map, NaN outside ``obj``."""
    out = np.full(obj.shape, np.nan)
    out[obj] = ciede2000_display(a_rgb[obj], b_rgb[obj], tm)
    return out


def recover(scene, camera, target_ref, obj, strokes, tm, *, engine=None, count: int = 162, spp: int = 256,
            seeds=(1, 2), stroke_spp: int = 512) -> Recovery:
    """Solve for ``strokes`` and compare the Mitsuba rendering of the solution with the target."""
    t0 = time.perf_counter()
    sol = Solver(scene, engine, count=count).solve(strokes)
    t_solve = time.perf_counter() - t0
    L = sol.lighting
    ref = render_reference(scene, L, camera, spp=spp, seeds=seeds)
    dE = delta_e_map(ref.rgb, target_ref.rgb, obj, tm)
    fid = stroke_fidelity(strokes, scene, L, tm, engine=engine, spp=stroke_spp, seeds=seeds)
    numbers = {"n_strokes": len(strokes), "rel_rmse": metrics.rel_rmse(ref.rgb, target_ref.rgb, obj),
               "mean_delta_e": float(np.nanmean(dE)), "p95_delta_e": float(np.nanpercentile(dE, 95)),
               "stroke_max_delta_e": fid["max_delta_e"], "stroke_mean_delta_e": fid["mean_delta_e"],
               "n_consistent": fid["n_measured"], "n_over_bound": fid["n_measured"] - fid["within_bound"],
               "solve_s": t_solve, "n_lights": L.n}
    return Recovery(len(strokes), strokes, L, ref.rgb, numbers, dE)


# --------------------------------------------------------------------------- targets
def targets(hdr: Path | None = HDR_MAP, sunsky: bool = False) -> dict:
    """``name -> (environment, env image for pictures)``: the scene's preset lighting is added per
    scene in :func:`run`; here the real HDR map when present and, with ``sunsky``, the generated
    sun + sky map."""
    out = {}
    if sunsky:
        out["sunsky"] = sunsky_latlong()
    if hdr is not None and Path(hdr).exists():
        img = read_envmap(hdr)  # validated lat-long, read with ibrush.io.images.read_hdr_image
        out[Path(hdr).stem] = img
    return out


def _env_display(env, tm, height=64):
    img = env.to_latlong(height) if hasattr(env, "to_latlong") else downsample_envmap(np.asarray(env), height)
    return to_uint8(tm, img)


def figure(path, scene, camera, target_name, target_env, target_ref, recs, tm) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_rows = 1 + len(recs)
    fig, ax = plt.subplots(n_rows, 3, figsize=(10.5, 3.1 * n_rows), gridspec_kw={"width_ratios": [1, 1.6, 1.15]})
    ones = np.ones(target_ref.rgb.shape[:2], np.float32)
    ax[0, 0].imshow(to_display(target_ref.rgb, ones, tm))
    last = recs[-1]
    pts = np.array([s.screen[0] for s in last.strokes if s.screen is not None]).reshape(-1, 2)
    ax[0, 0].scatter(pts[:, 0] - 0.5, pts[:, 1] - 0.5, s=4, c="cyan", lw=0)
    ax[0, 0].set_title(f"target (Mitsuba), {len(pts)} stroke sites", fontsize=9)
    ax[0, 1].imshow(_env_display(target_env, tm))
    ax[0, 1].set_title(f"target environment: {target_name}", fontsize=9)
    ax[0, 2].axis("off")
    for i, r in enumerate(recs, start=1):
        ax[i, 0].imshow(to_display(r.image, ones, tm))
        p = np.array([s.screen[0] for s in r.strokes if s.screen is not None]).reshape(-1, 2)
        ax[i, 0].scatter(p[:, 0] - 0.5, p[:, 1] - 0.5, s=6, c="cyan", lw=0)
        ax[i, 0].set_title(f"N = {r.n}: solved, rendered by Mitsuba\nrelRMSE {r.numbers['rel_rmse']:.1%}", fontsize=9)
        ax[i, 1].imshow(_env_display(r.lighting, tm))
        ax[i, 1].set_title(f"solved environment ({r.lighting.n} L-SRBFs)", fontsize=9)
        h = ax[i, 2].imshow(np.ma.masked_invalid(r.delta_e_map), cmap="magma", vmin=0, vmax=10)
        ax[i, 2].set_title(f"CIEDE2000 vs target: mean {r.numbers['mean_delta_e']:.2f}, "
                           f"p95 {r.numbers['p95_delta_e']:.1f}", fontsize=9)
        fig.colorbar(h, ax=ax[i, 2], fraction=0.046, pad=0.04)
    for a in ax.ravel():
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle(f"recovery study: {scene.name} under {target_name}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


COLUMNS = ["scene", "target", "n", "repeat", "n_strokes", "n_consistent", "rel_rmse", "mean_delta_e", "p95_delta_e",
           "stroke_max_delta_e", "stroke_mean_delta_e", "n_over_bound", "n_lights", "target_noise", "bounds"]
TIMING_COLUMNS = ["scene", "target", "n", "repeat", "solve_s", "cell_s", "target_s", "strokes_s"]


# --------------------------------------------------------------------------- the graph
def _target(spec: str, scene_name: str):
    """``(label, environment)``: the scene's preset lighting (``"scene"``), a preset, a lighting
    JSON, or an env-map image (``.exr`` / ``.hdr``, or the generated ``"sunsky"``), used as it is, not fitted."""
    img = cases.original_image(spec)
    if img is not None:
        return ("sunsky" if spec == "sunsky" else _P(spec).stem), img
    L = cases.build_lighting(spec, scene_name, 162)
    if spec.lower().endswith(".json"):
        return _P(spec).stem, L
    return f"preset {L.name}", L


def _env_key(env) -> str:
    if hasattr(env, "centres"):
        return cases.lighting_key(env)
    return content_key({"envmap": True}, np.asarray(env, np.float32))


def build_tasks(study, seed: int = 0) -> list:
    """The recovery graph: per scene and target a **target** reference, per scene the
    **visibility** cast, per repeat a **strokes** task (sites and colours), per N a **cell**."""
    tasks, cells = [], []
    for name in study.scenes:
        sspec = cases.scene_spec(name, resolution=study.resolution)
        sc = cases.build_scene(sspec)
        vkey = cases.visibility_key(sc, DEFAULTS["visibility_resolution"])
        tasks.append(Task(vkey, "visibility", "npz", "validation.studyscenes:visibility_task",
                          {"scene": sspec, "resolution": DEFAULTS["visibility_resolution"]}, (),
                          f"visibility {name}"))
        for lspec in study.lightings:
            tname, env = _target(lspec.spec, name)
            tdesc = {"what": "recovery target", "scene": cases.scene_description(sc), "env": _env_key(env),
                     "spp": study.spp, "seeds": [1, 2], "mitsuba": _mitsuba_version()}
            tkey = content_key(tdesc)
            tasks.append(Task(tkey, "targets", "json", "validation.recovery:target_task",
                              {"scene": sspec, "scene_name": name, "target": lspec.spec, "spp": study.spp}, (),
                              f"target {name} / {tname}"))
            for rep in study.repeats:
                sdesc = {"what": "recovery strokes", "target": tkey, "n": max(study.ns), "seed": seed + rep,
                         "prefix": f"r{rep}s", "stroke_spp": study.stroke_spp, "radius": RADIUS_PX}
                skey = content_key(sdesc)
                tasks.append(Task(skey, "strokes", "json", "validation.recovery:strokes_task",
                                  {"scene": sspec, "scene_name": name, "target": lspec.spec, "tkey": tkey,
                                   "spp": study.spp, "n": max(study.ns), "seed": seed + rep, "prefix": f"r{rep}s",
                                   "stroke_spp": study.stroke_spp}, (tkey,), f"strokes {name} / {tname} / {rep}"))
                for n in study.ns:
                    row = {"scene": name, "target": tname, "n": n, "repeat": rep}
                    cdesc = {"what": "recovery cell", "target": tkey, "strokes": skey, "vis": vkey, "n": n,
                             "seeds": [2 * rep + 1, 2 * rep + 2], "solved_spp": study.solved_spp,
                             "stroke_spp": study.stroke_spp, "l_srbfs": study.l_srbfs, "row": row}
                    cells.append(Task(content_key(cdesc), "cells", "npz", "validation.recovery:cell_task",
                                      {"scene": sspec, "scene_name": name, "target": lspec.spec, "tkey": tkey,
                                       "spp": study.spp, "skey": skey, "vkey": vkey, "n": n, "seeds": [2 * rep + 1, 2 * rep + 2],
                                       "solved_spp": study.solved_spp, "stroke_spp": study.stroke_spp,
                                       "l_srbfs": study.l_srbfs, "row": row}, (tkey, skey, vkey),
                                      f"{name} / {tname} / N={n} / repeat {rep}", True))
    return tasks + cells


def _mitsuba_version() -> str:
    return version("mitsuba")


def target_task(store, task) -> dict:
    """Render the target into the store's reference cache; ``targets/<key>.json`` marks it done."""
    s = task.spec
    sc = cases.build_scene(s["scene"])
    _, env = _target(s["target"], s["scene_name"])
    ref = render_reference(sc, env, sc.camera, spp=s["spp"])
    store.put_json("targets", task.key, {"seconds": ref.seconds})
    return {}


def load_target(store, spec):
    """The target :class:`~validation.reference.ReferenceImage` of a task ``spec`` (noise measured
    on its object mask; from the reference cache), the mask and the display tone map."""
    sc = cases.build_scene(spec["scene"])
    _, env = _target(spec["target"], spec["scene_name"])
    with use(active() or store.references()):
        ref = render_reference(sc, env, sc.camera, spp=spec["spp"])
    obj = metrics.object_mask(ref.alpha)
    ref.measure_noise(obj)
    return ref, obj, auto_tonemap(ref.rgb, obj.astype(np.float32))


def strokes_task(store, task) -> dict:
    s = task.spec
    sc = cases.build_scene(s["scene"])
    _, env = _target(s["target"], s["scene_name"])
    _, obj, _ = load_target(store, s)
    t0 = time.perf_counter()
    pix = sample_pixels(obj, s["n"], np.random.default_rng(s["seed"]))
    strokes = paint_from_target(sc, sc.camera, env, pix, spp=s["stroke_spp"], prefix=s["prefix"])
    store.put_json("strokes", task.key, {"strokes": strokes_to_dict(strokes, sc), "seconds": time.perf_counter() - t0})
    return {}


def load_strokes(store, key, sc):
    d = store.get_json("strokes", key)
    return strokes_from_dict(d["strokes"], sc)[0], float(d["seconds"])


def cell_task(store, task) -> dict:
    s = task.spec
    sc = cases.build_scene(s["scene"])
    tref, obj, tm = load_target(store, s)
    strokes, _ = load_strokes(store, s["skey"], sc)
    vis, _ = cases.load_visibility(store, s["vkey"], sc)
    ekey = (s["vkey"], content_key(cases.scene_description(sc)))  # same mesh, other materials: another engine
    if ekey not in _engines:
        _engines.clear()   # one engine at a time: the old one goes before the new one is built
    eng = _engines.get_or_make(ekey, lambda: TransferEngine(sc, vis))
    rec = recover(sc, sc.camera, tref, obj, strokes[: s["n"]], tm, engine=eng, count=s["l_srbfs"],
                  spp=s["solved_spp"], stroke_spp=s["stroke_spp"], seeds=tuple(s["seeds"]))
    nums = {k: v for k, v in rec.numbers.items() if k != "solve_s"}
    row = {**s["row"], **nums, "target_noise": tref.noise}
    L = rec.lighting
    store.put_npz("cells", task.key, image=rec.image, delta_e=rec.delta_e_map, centres=L.centres,
                  bandwidths=L.bandwidths, coeffs=L.coeffs, n_base=np.array(L.n_base), name=np.array(L.name or ""),
                  row=np.array(json.dumps(row, sort_keys=True)), solve_s=np.array(rec.numbers["solve_s"]))
    return {}


_engines = bounded_cache(1)


def load_cell(store, key):
    z = store.get_npz("cells", key)
    L = Lighting(z["centres"], z["bandwidths"], z["coeffs"], str(z["name"]), int(z["n_base"]))
    return json.loads(str(z["row"])), float(z["solve_s"]), L, z["image"], z["delta_e"]


def run_study(study, out, *, store=None, scheduler="serial", n_workers=None, progress=True, client=None, log=print,
              seed: int = 0):
    """Run (or resume) a recovery ``study`` into ``out``; returns ``(rows, RunStats)``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = Store(store or out)
    tasks = build_tasks(study, seed)
    stats = run_graph(tasks, store, scheduler=scheduler, n_workers=n_workers, progress=progress, client=client,
                      desc="recovery study", log=log)

    rows, timings, figs = [], [], {}
    by_key = {t.key: t for t in tasks}
    for t in tasks:
        if not t.is_cell:
            continue
        row, solve_s, L, image, dE = load_cell(store, t.key)
        row["bounds"] = bounds_status(row, study.bound(row["scene"]))
        rows.append(row)
        tk, sk = t.spec["tkey"], t.spec["skey"]
        timings.append({**{k: row[k] for k in ("scene", "target", "n", "repeat")}, "solve_s": solve_s,
                        "cell_s": stats.seconds.get(t.key, float("nan")), "target_s": stats.seconds.get(tk, float("nan")),
                        "strokes_s": stats.seconds.get(sk, float("nan"))})
        if row["repeat"] == study.repeats[0]:
            figs.setdefault((row["scene"], row["target"]), (t, []))[1].append((row, L, image, dE, by_key[sk]))
    for (name, tname), (t, recs) in figs.items():
        sc = cases.build_scene(t.spec["scene"])
        tref, obj, tm = load_target(store, t.spec)
        strokes, _ = load_strokes(store, recs[0][4].key, sc)
        _, env = _target(t.spec["target"], name)
        rs = [Recovery(r["n"], strokes[: r["n"]], L, image, {**r, "solve_s": 0.0}, dE) for r, L, image, dE, _ in recs]
        safe = "".join(ch if ch.isalnum() else "_" for ch in tname)
        figure(out / f"recovery_{name}_{safe}.png", sc, sc.camera, tname, env, tref, rs, tm)
    _write_csv(out / "recovery.csv", rows, COLUMNS)
    _write_csv(out / "timings.csv", timings, TIMING_COLUMNS)
    atomic_write(out / "recovery.md", markdown(rows))
    atomic_write(out / "timings.md", timings_markdown(rows, timings, stats))
    return rows, stats


def _fmt(v):
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6g}"
    return "" if v is None else str(v)


def _write_csv(path, rows, columns) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k)) for k in columns})
    atomic_write(path, buf.getvalue())


def timings_markdown(rows, timings, stats) -> str:
    lines = ["# ibrush recovery study: times", "", "Wall-clock, shared cores: rough.", "",
             "- " + summary_line(stats, len(rows)), "",
             "| scene | target | N | repeat | solve | cell |", "|---|---|---|---|---|---|"]
    for t in timings:
        cell = t["cell_s"]
        lines.append(f"| {t['scene']} | {t['target']} | {t['n']} | {t['repeat']} | {t['solve_s'] * 1e3:.0f} ms | "
                     + (f"{cell:.1f} s" if np.isfinite(cell) else "") + " |")
    return "\n".join(lines) + "\n"


def run(out, *, scenes=("statue", "teapot"), ns=NS, spp: int = 1024, solved_spp: int = 256, stroke_spp: int = 512,
        seed: int = 0, repeats: int = 3, hdr: Path | None = HDR_MAP, progress: bool = True,
        sunsky: bool = False, scheduler: str = "serial", n_workers=None, store=None) -> list[dict]:
    """Run the study into ``out`` (see the module docstring); returns the rows (one per scene,
    target, N and repeat; repeat ``r`` draws its stroke sites with seed ``seed + r``)."""
    lights = [LightingSpec("scene", "scene")]
    if sunsky:
        lights.append(LightingSpec("sunsky", "sunsky"))
    if hdr is not None and Path(hdr).exists():
        lights.append(LightingSpec(str(Path(hdr).resolve()), Path(hdr).stem))
    study = Study(kind="recovery", name="recovery study", scenes=list(scenes), lightings=lights, seeds=[(1, 2)],
                  spp=spp, ns=tuple(sorted(ns)), repeats=tuple(range(repeats)), solved_spp=solved_spp,
                  stroke_spp=stroke_spp)
    rows, _ = run_study(study, out, store=store, scheduler=scheduler, n_workers=n_workers, progress=progress,
                        log=None, seed=seed)
    return rows


def markdown(rows) -> str:
    """One line per scene, target and N: mean (and spread, min-max) over the repeats."""
    lines = ["| scene | target | N | repeats | relRMSE (linear), mean (min-max) | mean CIEDE2000 | p95 CIEDE2000 | "
             "strokes: worst CIEDE2000 (consistent) | consistent strokes | consistent strokes over 3 |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    keys = list(dict.fromkeys((r["scene"], r["target"], r["n"]) for r in rows))
    for key in keys:
        g = [r for r in rows if (r["scene"], r["target"], r["n"]) == key]

        def col(k):
            return np.array([float(r[k]) for r in g])

        rel = col("rel_rmse")
        cons = col("n_consistent").sum() / max(col("n_strokes").sum(), 1)
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {len(g)} | {rel.mean():.1%} ({rel.min():.1%}-{rel.max():.1%}) | "
                     f"{col('mean_delta_e').mean():.2f} | {col('p95_delta_e').mean():.1f} | "
                     f"{np.nanmax(col('stroke_max_delta_e')):.2f} | {cons:.0%} | "
                     f"{int(col('n_over_bound').sum())} of {int(col('n_consistent').sum())} |")
    over = [r for r in rows if r.get("bounds", "ok") not in ("ok", "")]
    if any(r.get("bounds") for r in rows):
        lines += ["", f"Bounds of interest: {len(rows) - len(over)} of {len(rows)} rows within the study file's bounds."]
        lines += [f"- {r['scene']} / {r['target']} / N = {r['n']} / repeat {r['repeat']}: {r['bounds'][6:]}"
                  for r in over]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m validation.recovery", description=__doc__.split("\n\n")[0])
    add_run_arguments(ap, study_help="study file (TOML, kind = \"recovery\"); default: validation/studies/recovery.toml",
                      out="results/recovery")
    ap.add_argument("--scenes", nargs="+")
    ap.add_argument("--n", type=int, nargs="+", help="override the study file's stroke counts")
    ap.add_argument("--spp", type=int, help="spp of each of the two target renders")
    ap.add_argument("--solved-spp", type=int)
    ap.add_argument("--seed", type=int, default=0, help="offset of the stroke-site seeds")
    ap.add_argument("--repeats", type=int, help="stroke-site draws per N (repeats 0 .. R-1)")
    ap.add_argument("--no-hdr", action="store_true", help="skip the real HDR map target")
    ap.add_argument("--no-sunsky", action="store_true", help="skip the generated sun + sky target")
    args = ap.parse_args(argv)
    try:
        study = load_study(args.study or builtin("recovery"))
        if study.kind != "recovery":
            raise IbrushError(f"a recovery study needs kind = \"recovery\", not {study.kind!r}",
                              file=study.file, field="study.kind")
        if args.scenes:
            study.scenes = [_scene(v, Path.cwd(), None, f"--scenes[{i}]") for i, v in enumerate(args.scenes)]
        if args.n:
            if min(args.n) < 1:
                raise IbrushError("must be at least 1", field="--n")
            study.ns = tuple(sorted(args.n))
        for flag, attr in ((args.spp, "spp"), (args.solved_spp, "solved_spp")):
            if flag is not None:
                if flag < 1:
                    raise IbrushError("must be at least 1", field=f"--{attr.replace('_', '-')}")
                setattr(study, attr, flag)
        if args.repeats is not None:
            if args.repeats < 1:
                raise IbrushError("must be at least 1", field="--repeats")
            study.repeats = tuple(range(args.repeats))
        if args.no_hdr:
            study.lightings = [x for x in study.lightings if not x.spec.lower().endswith((".exr", ".hdr"))]
        if args.no_sunsky:
            study.lightings = [x for x in study.lightings if x.spec != "sunsky"]
    except IbrushError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rows, stats = run_study(study, args.out, store=args.store, scheduler=args.scheduler, n_workers=args.workers,
                            seed=args.seed)

    print(markdown(rows))
    print(summary_line(stats, len(rows)))
    print(f"wrote {args.out} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
