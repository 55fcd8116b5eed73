"""Accuracy study: PRT error against Mitsuba ``direct`` while one engine setting changes at a time.

``python -m validation.study [--out results/study] [--spp 1024] [--scenes statue teapot gold_teapot]``

Scenes (:mod:`validation.scenes`, about 3.5k vertices, 128 x 128): ``statue`` (diffuse statue on
a plane, cast shadows), ``teapot`` (roughplastic GGX), ``gold_teapot`` (roughconductor GGX, Au).
Around the defaults (642 T-SRBFs, least squares, visibility 6 x 32², transfer 6 x 8², 162
L-SRBFs, GGX alpha 0.3) one parameter at a time takes each of its values:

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

Lighting cases (issue 12, parameter ``lighting``, at the default settings): each scene under
``studio_small_03`` (``../shared/data``, when present) and under the generated ``sunsky`` map
(:mod:`validation.sunsky`), both imported as ibrush does (sharp regions split off, the rest on
the L-SRBFs, :func:`validation.inputs.envmap_inputs`); these rows also hold
``original_rel_rmse`` (PRT against Mitsuba under the *original* map) and
``original_fit_rel_rmse`` (Mitsuba under the approximation against Mitsuba under the original),
with the original reference's noise. ``--only lighting`` runs just these.

Each row holds the object-pixel relative RMSE (measured and with the reference's noise taken
out), its per-pixel percentiles, the relative RMSE over the visible vertices, in the shadow and
highlight regions, the reference noise, and times: precomputation (visibility cast + tables;
the visibility cast is timed without the disk cache), one view change (``engine.view``, after a warm-up
call) and one lighting change (``T' L``). All times are wall-clock on whatever machine runs it
(2 shared cores here): rough.

Written into ``--out``: ``results.csv`` (one row per setting, appended as each finishes, so an
interrupted run resumes where it stopped: rows already there are skipped), ``refs/`` (the
Mitsuba references, cached as ``.npz`` per scene, lighting and roughness), ``results.md`` (the
tables), ``error_vs_parameter.png``, ``time_vs_error.png`` and ``compare_<scene>.png`` (the
report figure at the default settings).
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import sys
import time
from pathlib import Path

import numpy as np

DEFAULTS = {"t_srbfs": 642, "projection": "least_squares", "visibility_resolution": 32, "transfer_resolution": 8,
            "l_srbfs": 162, "roughness": 0.3}
SWEEP = {
    "t_srbfs": [162, 642, 2562],
    "projection": ["independent", "least_squares", "direct"],
    "visibility_resolution": [8, 16, 32],
    "transfer_resolution": [4, 8, 16],
    "l_srbfs": [162, 642],
    "roughness": [0.1, 0.2, 0.3, 0.5],
}
SCENES = ("statue", "teapot", "gold_teapot")
#: the env-map lighting cases (``parameter = "lighting"``), see the module docstring
LIGHTINGS = ("studio_small_03", "sunsky")
COLUMNS = ["scene", "parameter", "value", "t_srbfs", "projection", "visibility_resolution", "transfer_resolution",
           "l_srbfs", "roughness", "rel_rmse", "rel_rmse_noise_corrected", "p50", "p95", "p99", "vertex_rel_rmse",
           "shadow_rel_rmse", "highlight_rel_rmse", "reference_noise", "vertex_reference_noise", "spp",
           "precompute_s", "view_s", "lighting_s", "n_vertices", "original_rel_rmse", "original_fit_rel_rmse",
           "original_noise"]


def lighting_image(name: str):
    """The original map of a lighting case, or None where it is not available."""
    if name == "sunsky":
        from .sunsky import sunsky_latlong

        return sunsky_latlong()
    if name == "studio_small_03":
        from .recovery import HDR_MAP
        from .reference import read_envmap

        return read_envmap(HDR_MAP) if HDR_MAP.exists() else None
    raise ValueError(f"unknown lighting case {name!r}")


def configurations(scenes=SCENES, sweep=SWEEP, lightings=()):
    """``(scene, parameter, value, settings)`` for the one-at-a-time sweep; the default setting
    appears once per scene, as parameter ``"default"``; then one row per lighting case of
    ``lightings`` (``python -m validation.study`` runs :data:`LIGHTINGS`)."""
    from .scenes import is_rough

    out = []
    for sc in scenes:
        if sweep:
            out.append((sc, "default", "", dict(DEFAULTS)))
        for name in lightings:
            out.append((sc, "lighting", name, dict(DEFAULTS)))
        for p, values in sweep.items():
            if p == "roughness" and not is_rough(sc):
                continue
            for v in values:
                if v == DEFAULTS[p]:
                    continue
                out.append((sc, p, v, {**DEFAULTS, p: v}))
    return out


def _row_key(scene, parameter, value) -> tuple:
    return (str(scene), str(parameter), str(value))


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return [r for r in csv.DictReader(fh) if r.get("scene")]


# --------------------------------------------------------------------------- references
def _ref_path(refs: Path, scene_name, lighting, roughness, spp, seeds, camera) -> Path:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(lighting.centres).tobytes())
    h.update(np.ascontiguousarray(lighting.coeffs).tobytes())
    h.update(np.ascontiguousarray(lighting.bandwidths).tobytes())
    for x in getattr(lighting, "sharp", []) or []:
        h.update(np.ascontiguousarray(x.radiance).tobytes())
        h.update(np.ascontiguousarray(x.direction).tobytes())
    h.update(repr((scene_name, roughness, spp, tuple(seeds), camera.to_dict())).encode())
    return refs / f"{scene_name}_L{lighting.n}_a{roughness}_{spp}spp_{h.hexdigest()[:10]}.npz"


def cached_reference(refs: Path, scene, lighting, *, roughness, spp, seeds, vertex_spp):
    """The image and vertex references of a scene + lighting, from ``refs`` or rendered and saved."""
    from .reference import ReferenceImage, ReferenceVertices, render_reference, render_vertex_reference

    path = _ref_path(refs, scene.name, lighting, roughness, spp, seeds, scene.camera)
    if path.exists():
        try:
            z = np.load(path)
            ref = ReferenceImage(z["rgb"], z["alpha"], [z["r0"], z["r1"]], "direct", int(z["spp"]), tuple(seeds),
                                 float(z["seconds"]))
            vref = ReferenceVertices(z["vrad"], z["vvis"], int(z["vspp"]), tuple(seeds), float(z["vseconds"]),
                                     float(z["vnoise"]), float(z["vnoise"]) * np.sqrt(2))
            return ref, vref
        except (OSError, KeyError, ValueError):
            pass  # rebuild a damaged cache file
    ref = render_reference(scene, lighting, spp=spp, seeds=seeds)
    vref = render_vertex_reference(scene, lighting, spp=vertex_spp, seeds=seeds)
    from ibrush.cache import atomic_path

    refs.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, rgb=ref.rgb, alpha=ref.alpha, r0=ref.renders[0], r1=ref.renders[1], spp=ref.spp,
                                seconds=ref.seconds, vrad=vref.radiance, vvis=vref.visible, vspp=vref.spp,
                                vseconds=vref.seconds, vnoise=vref.noise)
    return ref, vref


# --------------------------------------------------------------------------- one setting
_visibility: dict = {}


def _engine(scene, st):
    """The engine of one setting and its precomputation time: the visibility cast (timed once per
    scene and resolution in this process, without the disk cache) plus the engine's tables."""
    from ibrush.transfer import TransferEngine
    from ibrush.visibility import compute_visibility

    key = (scene.mesh_hash, st["visibility_resolution"])
    if key not in _visibility:
        t0 = time.perf_counter()
        vis = compute_visibility(scene, st["visibility_resolution"], use_cache=False, progress=False)
        _visibility[key] = (vis, time.perf_counter() - t0)
    vis, t_vis = _visibility[key]
    t0 = time.perf_counter()
    eng = TransferEngine(scene, vis, t_count=st["t_srbfs"], transfer_resolution=st["transfer_resolution"],
                         projection=st["projection"])
    return eng, t_vis + time.perf_counter() - t0


def run_one(scene, lighting, st, ref, vref, geometry, blocked, *, compare_path=None, original=None) -> dict:
    """One setting: PRT against the references (and against ``original``, the reference under a
    lighting case's original map, when given)."""
    from .report import compare_figure, evaluate

    eng, pre = _engine(scene, st)
    eye = np.array(scene.camera.origin)
    eng.view(eye, lighting.centres, lighting.bandwidths)  # warm-up (kernel compile, caches)
    t0 = time.perf_counter()
    view = eng.view(eye + 1e-6, lighting.centres, lighting.bandwidths)
    t_view = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(5):
        view.radiance(lighting.coeffs)
    t_light = (time.perf_counter() - t0) / 5
    ev = evaluate(scene, lighting, engine=eng, reference=ref, vertex_reference=vref, geometry=geometry,
                  blocked=blocked, seeds=ref.seeds, checks_on=False)
    if compare_path is not None:
        compare_figure(ev, compare_path)
    im = ev.summary["image"]
    extra = {}
    if original is not None:
        from . import metrics

        original.measure_noise(ev.obj)
        extra = {"original_rel_rmse": metrics.rel_rmse(ev.prt_rgb, original.rgb, ev.obj),
                 "original_fit_rel_rmse": metrics.rel_rmse(ref.rgb, original.rgb, ev.obj),
                 "original_noise": original.noise}
    return {**extra, "rel_rmse": im["rel_rmse"], "rel_rmse_noise_corrected": im["rel_rmse_noise_corrected"],
            **im["pixel_rel_error"], "vertex_rel_rmse": ev.summary["vertices"]["rel_rmse"],
            "shadow_rel_rmse": im.get("shadow", {}).get("rel_rmse", float("nan")),
            "highlight_rel_rmse": im.get("highlight", {}).get("rel_rmse", float("nan")),
            "reference_noise": ref.noise, "vertex_reference_noise": vref.noise, "spp": ref.spp,
            "precompute_s": pre, "view_s": t_view, "lighting_s": t_light, "n_vertices": scene.n_vertices}


def cached_original(refs: Path, scene, name: str, img, *, spp, seeds):
    """The reference image under a lighting case's original map, from ``refs`` or rendered and saved."""
    from .reference import ReferenceImage, render_reference

    h = hashlib.sha1(np.ascontiguousarray(img).tobytes())
    h.update(repr((scene.name, spp, tuple(seeds), scene.camera.to_dict())).encode())
    path = refs / f"{scene.name}_orig_{name}_{spp}spp_{h.hexdigest()[:10]}.npz"
    if path.exists():
        try:
            z = np.load(path)
            return ReferenceImage(z["rgb"], z["alpha"], [z["r0"], z["r1"]], "direct", int(z["spp"]), tuple(seeds),
                                  float(z["seconds"]))
        except (OSError, KeyError, ValueError):
            pass
    ref = render_reference(scene, img, spp=spp, seeds=seeds)
    from ibrush.cache import atomic_path

    refs.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, rgb=ref.rgb, alpha=ref.alpha, r0=ref.renders[0], r1=ref.renders[1], spp=ref.spp,
                                seconds=ref.seconds)
    return ref


def run(out: Path, *, scenes=SCENES, spp: int = 1024, vertex_spp: int = 512, seeds=(1, 2), sweep=SWEEP,
        progress: bool = True, fresh: bool = False, lightings=()) -> list[dict]:
    """Run (or resume) the sweep into ``out``; returns all rows."""
    from tqdm import tqdm

    from . import metrics
    from .scenes import scene_lighting, small_scene

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    if fresh and csv_path.exists():
        csv_path.unlink()
    rows = read_rows(csv_path)
    done = {_row_key(r["scene"], r["parameter"], r["value"]) for r in rows}
    todo = [c for c in configurations(scenes, sweep, lightings) if _row_key(*c[:3]) not in done]
    images = {}
    for name in lightings:
        img = lighting_image(name)
        if img is None:
            print(f"[study] lighting case {name}: map not available, skipped", file=sys.stderr)
            todo = [c for c in todo if not (c[1] == "lighting" and c[2] == name)]
        else:
            images[name] = img
    new_file = not csv_path.exists()
    geo_cache: dict = {}
    with open(csv_path, "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        if new_file:
            w.writeheader()
            fh.flush()
        bar = tqdm(todo, desc="accuracy study", unit="setting", disable=not progress, file=sys.stderr)
        for name, param, value, st in bar:
            bar.set_postfix_str(f"{name} {param}={value}")
            sc = small_scene(name, roughness=st["roughness"] if _is_rough(name) else None)
            if param == "lighting":
                from .inputs import envmap_inputs

                L = envmap_inputs(images[value], st["l_srbfs"], name=value).lighting
            else:
                L = scene_lighting(name, st["l_srbfs"])
            ref, vref = cached_reference(out / "refs", sc, L, roughness=st["roughness"], spp=spp, seeds=seeds,
                                         vertex_spp=vertex_spp)
            gkey = (name, st["l_srbfs"], value if param == "lighting" else "")
            if gkey not in geo_cache:
                geo = metrics.pixel_geometry(sc, sc.camera)
                geo_cache[gkey] = (geo, metrics.blocked_light(sc, L, geo))
            geo, blocked = geo_cache[gkey]
            oref = cached_original(out / "refs", sc, value, images[value], spp=spp, seeds=seeds) \
                if param == "lighting" else None
            res = run_one(sc, L, st, ref, vref, geo, blocked, original=oref,
                          compare_path=out / f"compare_{name}.png" if param == "default" else
                          out / f"compare_{name}_{value}.png" if param == "lighting" else None)
            row = {"scene": name, "parameter": param, "value": value, **st, **res}
            w.writerow({k: _fmt(row.get(k)) for k in COLUMNS})
            fh.flush()
            rows.append({k: _fmt(row.get(k)) for k in COLUMNS})
        bar.close()
    write_outputs(out, rows)
    return rows


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    return "" if v is None else str(v)


# --------------------------------------------------------------------------- outputs
def _f(r, k):
    try:
        return float(r[k])
    except (KeyError, ValueError, TypeError):
        return float("nan")


def _pct(x):
    return "–" if not np.isfinite(x) else f"{x:.2%}"


def markdown_tables(rows) -> str:
    """The default-settings table and one table per swept parameter."""
    lines = ["## Default settings", "",
             "642 T-SRBFs (least squares), 162 L-SRBFs, visibility 6 x 32², transfer 6 x 8², GGX alpha 0.3; "
             "128 x 128, Mitsuba `direct` 2 x {} spp.".format(rows[0]["spp"] if rows else "?"), "",
             "| scene | vertices | object-pixel relRMSE | noise-corrected | ref. noise | p50 / p95 / p99 | "
             "vertex relRMSE | shadow | highlight | view change | lighting change |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["parameter"] != "default":
            continue
        lines.append(f"| {r['scene']} | {r['n_vertices']} | {_pct(_f(r, 'rel_rmse'))} | "
                     f"{_pct(_f(r, 'rel_rmse_noise_corrected'))} | {_pct(_f(r, 'reference_noise'))} | "
                     f"{_pct(_f(r, 'p50'))} / {_pct(_f(r, 'p95'))} / {_pct(_f(r, 'p99'))} | "
                     f"{_pct(_f(r, 'vertex_rel_rmse'))} | {_pct(_f(r, 'shadow_rel_rmse'))} | "
                     f"{_pct(_f(r, 'highlight_rel_rmse'))} | {_f(r, 'view_s') * 1e3:.0f} ms | "
                     f"{_f(r, 'lighting_s') * 1e3:.2f} ms |")
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    lit = [r for r in rows if r["parameter"] == "lighting"]
    if lit:
        lines += ["", "## Lighting cases (env maps imported with their sharp lights split off)", "",
                  "| scene | lighting | PRT vs Mitsuba under ibrush's lighting (noise-corr.) | PRT vs Mitsuba under "
                  "the original map | the lighting alone | original ref. noise | shadow |",
                  "|---|---|---|---|---|---|---|"]
        for r in lit:
            lines.append(f"| {r['scene']} | {r['value']} | {_pct(_f(r, 'rel_rmse'))} "
                         f"({_pct(_f(r, 'rel_rmse_noise_corrected'))}) | {_pct(_f(r, 'original_rel_rmse'))} | "
                         f"{_pct(_f(r, 'original_fit_rel_rmse'))} | {_pct(_f(r, 'original_noise'))} | "
                         f"{_pct(_f(r, 'shadow_rel_rmse'))} |")
    for p in SWEEP:
        lines += ["", f"## {p}", "", "object-pixel relRMSE (noise-corrected in brackets); view change time", "",
                  "| value | " + " | ".join(scenes) + " |", "|---|" + "---|" * len(scenes)]
        for v in SWEEP[p]:
            cells = []
            for s in scenes:
                r = _find(rows, s, p, v)
                cells.append("n/a" if r is None else f"{_pct(_f(r, 'rel_rmse'))} ({_pct(_f(r, 'rel_rmse_noise_corrected'))}); "
                             f"{_f(r, 'view_s') * 1e3:.0f} ms")
            mark = " (default)" if v == DEFAULTS[p] else ""
            lines.append(f"| {v}{mark} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _find(rows, scene, param, value):
    for r in rows:
        if r["scene"] != scene:
            continue
        if r["parameter"] == param and str(r["value"]) == str(value):
            return r
        if value == DEFAULTS[param] and r["parameter"] == "default":
            if param == "roughness" and not _is_rough(scene):
                return None
            return r
    return None


def _is_rough(scene):
    from .scenes import is_rough

    return is_rough(scene)


def plots(out: Path, rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    params = list(SWEEP)
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for ax, p in zip(axes.ravel(), params):
        vals = SWEEP[p]
        x = np.arange(len(vals))
        for si, s in enumerate(scenes):
            y = [(_f(r, "rel_rmse") if (r := _find(rows, s, p, v)) is not None else np.nan) for v in vals]
            yc = [(_f(r, "rel_rmse_noise_corrected") if (r := _find(rows, s, p, v)) is not None else np.nan) for v in vals]
            if np.all(np.isnan(y)):
                continue
            ax.plot(x, np.array(y) * 100, "o-", label=s, color=f"C{si}")
            ax.plot(x, np.array(yc) * 100, "x--", color=f"C{si}", alpha=0.6)
        ax.set_xticks(x, [str(v) for v in vals])
        ax.set_title(p)
        ax.set_ylabel("object-pixel relRMSE (%)")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("PRT vs Mitsuba direct, one setting changed at a time (solid: measured, dashed: noise-corrected)")
    fig.tight_layout()
    fig.savefig(out / "error_vs_parameter.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.8))
    markers = dict(zip(params + ["default"], "os^vDP*"))
    for si, s in enumerate(scenes):
        color = f"C{si}"
        for r in rows:
            if r["scene"] != s:
                continue
            for k, (col, lab) in enumerate((("view_s", "view change (s)"), ("precompute_s", "precomputation (s)"))):
                ax[k].scatter(_f(r, col), _f(r, "rel_rmse") * 100, marker=markers.get(r["parameter"], "o"),
                              color=color, s=30)
                if r["parameter"] != "default":
                    ax[k].annotate(f"{r['parameter'][:4]}={r['value']}", (_f(r, col), _f(r, "rel_rmse") * 100),
                                   fontsize=6, alpha=0.7)
                ax[k].set_xlabel(lab)
        ax[0].scatter([], [], color=color, label=s)
    for a in ax:
        a.set_xscale("log")
        a.set_ylabel("object-pixel relRMSE (%)")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    fig.suptitle("time versus error (rough wall-clock times on 2 shared cores)")
    fig.tight_layout()
    fig.savefig(out / "time_vs_error.png", dpi=90)
    plt.close(fig)


def write_outputs(out: Path, rows) -> None:
    from ibrush.cache import atomic_write

    if not rows:
        return
    atomic_write(out / "results.md", "# ibrush accuracy study\n\n" + markdown_tables(rows))
    plots(out, rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m validation.study", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results/study")
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--spp", type=int, default=1024, help="samples per pixel of each of the two reference renders")
    ap.add_argument("--vertex-spp", type=int, default=512)
    ap.add_argument("--seeds", type=int, nargs=2, default=(1, 2))
    ap.add_argument("--fresh", action="store_true", help="start over (ignore rows already in results.csv)")
    ap.add_argument("--only", nargs="+", choices=list(SWEEP) + ["lighting"],
                    help="sweep only these parameters ('lighting': the env-map lighting cases)")
    args = ap.parse_args(argv)
    sweep = {k: v for k, v in SWEEP.items() if not args.only or k in args.only}
    lightings = LIGHTINGS if not args.only or "lighting" in args.only else ()
    t0 = time.perf_counter()
    rows = run(Path(args.out), scenes=args.scenes, spp=args.spp, vertex_spp=args.vertex_spp, seeds=tuple(args.seeds),
               sweep=sweep, fresh=args.fresh, lightings=lightings)
    print(markdown_tables(rows))
    print(f"wrote {args.out}/results.csv, results.md, error_vs_parameter.png, time_vs_error.png "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
