"""Benchmarks: the paper's Table 1 steps on meshes of the paper's sizes, ``make bench``.

``python -m validation.bench [--quick] [--out results/bench] [--sections table1,...]``

Each figure is the median of several runs after a warm-up, with min and max; the machine's core
count and the peak memory (RSS) are recorded. Results go to ``OUT/table1.csv`` and ``OUT/table1.md``.
Meshes: the fish (Blub, 7.1k), the Stanford bunny decimated to 17.5k and full (34.8k) and the
dragon (23k) from ``../shared/data/meshes`` when present; otherwise built-in scenes decimated or
subdivided to the same vertex counts (the table says which).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ibrush.engine.transfer import TransferEngine
from ibrush.engine.visibility import compute_visibility
from ibrush.geometry.builtin import make_builtin
from ibrush.geometry.scene import build_scene, load_scene
from ibrush.lighting import model as lighting
from ibrush.solver.paper import Solver

from . import bench_first_minute as first_minute
from . import bench_solver as bs
from .bench_peer import compare
from .bench_setup import (
    GLOSSY,
    PAPER,
    ROOT,
    bench_meshes,
    painted_strokes,
    peak_rss_mb,
    timed,
)


def table1(quick=False, runs=7):
    """Precomputation, viewpoint change, lighting change (162/642), solve (if available)."""
    rows = []
    for label, key, sc, source in bench_meshes(quick):
        print(f"[bench] {label}: {sc.n_vertices} vertices ({source})", flush=True)
        # precomputation: visibility (uncached) + tables + engine set-up
        cache = tempfile.mkdtemp(prefix="ibrush-bench-cache-")
        old = os.environ.get("IBRUSH_CACHE")
        os.environ["IBRUSH_CACHE"] = cache
        try:
            t0 = time.perf_counter()
            vis = compute_visibility(sc, 32, progress=False, use_cache=False)
            eng = TransferEngine(sc, vis)
            pre = time.perf_counter() - t0
            vis_s = vis.seconds
        finally:
            if old is None:
                os.environ.pop("IBRUSH_CACHE")
            else:
                os.environ["IBRUSH_CACHE"] = old
            shutil.rmtree(cache, ignore_errors=True)
        res = {"mesh": label, "source": source, "vertices": sc.n_vertices, "precompute_s": pre,
               "visibility_s": vis_s}
        eye0 = np.array(sc.camera.origin)
        centre = 0.5 * (sc.vertices.min(0) + sc.vertices.max(0))
        for n_l in (162, 642):
            L = lighting.preset("warm_key_cool_fill", n_l)
            eng.kernel(L.centres, L.bandwidths)  # basis set-up is per lighting basis, not per view
            k = [0]

            def view_change():
                k[0] += 1
                ang = 0.3 * k[0]
                R = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
                return eng.view(centre + R @ (eye0 - centre), L.centres, L.bandwidths)

            tv = timed(view_change, runs=runs)
            v = view_change()
            tl = timed(lambda: v.radiance(L.coeffs), runs=max(runs, 30), warmup=3)
            res[f"view_{n_l}"] = tv
            res[f"light_{n_l}"] = tl
            res[f"bandwidth_{n_l}_GBps"] = v.bytes_per_lighting_change / tl.median / 1e9
        res["paper"] = PAPER.get(key)
        rows.append(res)
        print(f"         precompute {pre:.2f} s | view(162) {res['view_162'].fmt()} | "
              f"light 162 {res['light_162'].fmt()} | light 642 {res['light_642'].fmt()}", flush=True)
    return rows


def solve_timings(scene, runs=7):
    """Lighting estimation (one full solve, cold and warm) at 162/642 L-SRBFs with 200 and 2,000
    painted vertices; the one-time view transfer is excluded (reported separately)."""
    rows = []
    for n_l in (162, 642):
        solver = Solver(scene, count=n_l)
        t0 = time.perf_counter()
        solver.view(np.array(scene.camera.origin))
        t_view = time.perf_counter() - t0
        for n_p in (200, 2000):
            st = painted_strokes(scene, n_p)

            def from_scratch():  # new strokes: rows gathered, normal equations assembled, NNLS cold
                solver.reset()
                return solver.solve(st, warm=False)

            cold = timed(from_scratch, runs=runs)
            # an interactive edit: recolour one stroke and re-solve (warm start, cached sums)
            k = [0]

            def edit():
                k[0] += 1
                st[0] = st[0].recolored(np.array([0.1, 0.2, 0.3]) * (1 + 0.1 * (k[0] % 5)))
                return solver.solve(st)

            warm = timed(edit, runs=runs)
            rows.append({"n_l": n_l, "painted": n_p, "cold": cold, "edit": warm, "view_s": t_view})
            print(f"         solve n_l={n_l} painted={n_p}: full {cold.fmt()} | edit {warm.fmt()}", flush=True)
    return rows


def stream_bandwidth(nbytes=256 << 20, runs=7) -> float:
    """This machine's streaming memory bandwidth (GB/s): numpy copy of ``nbytes``, read + write."""
    a = np.ones(nbytes // 4, np.float32)
    b = np.empty_like(a)
    t = timed(lambda: np.copyto(b, a), runs=runs)
    return 2 * a.nbytes / t.median / 1e9


def scaling(runs=5, out: Path | None = None, include_150k=True):
    """View and lighting-change times against the vertex count (built-in subdivided spheres and
    statue, 7.6k -> 35k -> 150k) and against the L-SRBF count (162 -> 642 -> 2562)."""
    targets = [7634, 17483, 23960, 34834] + ([150000] if include_150k else [])
    rows = []
    for nv in targets:
        v, f = make_builtin("teapot", segments=int(np.sqrt(nv / 32.0)) + 2)
        sc = build_scene(name=f"teapot{nv}", raw_parts=[("teapot", v, f)], materials={"default": GLOSSY},
                         target_vertices=nv if len(v) > nv else None)
        t0 = time.perf_counter()
        vis = compute_visibility(sc, 32, progress=False)
        eng = TransferEngine(sc, vis)
        pre = time.perf_counter() - t0
        for n_l in (162, 642, 2562):
            if nv >= 150000 and n_l == 2562:
                continue
            L = lighting.preset("warm_key_cool_fill", n_l)
            eng.kernel(L.centres, L.bandwidths)
            eye = np.array(sc.camera.origin)
            tv = timed(lambda: eng.view(eye, L.centres, L.bandwidths), runs=max(2, runs // 2))
            vt = eng.view(eye, L.centres, L.bandwidths)
            tl = timed(lambda: vt.radiance(L.coeffs), runs=max(runs, 20), warmup=2)
            rows.append({"vertices": sc.n_vertices, "n_l": n_l, "precompute_s": pre, "view": tv, "light": tl})
            print(f"[scaling] {sc.n_vertices} vertices, {n_l} L-SRBFs: view {tv.fmt()}, light {tl.fmt()}", flush=True)
        del eng, vis
    if out is not None:
        plot_scaling(rows, out)
    return rows


def plot_scaling(rows, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for n_l, m in (("162", "o"), ("642", "s"), ("2562", "^")):
        rr = [r for r in rows if str(r["n_l"]) == n_l]
        if not rr:
            continue
        x = [r["vertices"] for r in rr]
        ax[0].loglog(x, [r["view"].median * 1e3 for r in rr], marker=m, label=f"viewpoint change, {n_l} L-SRBFs")
        ax[1].loglog(x, [r["light"].median * 1e3 for r in rr], marker=m, label=f"lighting change, {n_l} L-SRBFs")
    for a, t in zip(ax, ("viewpoint change (ms)", "lighting change (ms)")):
        a.set_xlabel("vertices")
        a.set_ylabel(t)
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("ibrush scaling (median of several runs; rough plastic, 2-core machine)")
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=110)
    plt.close(fig)


def write_table1(rows, out: Path, extra_rows=()):
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "table1.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["mesh", "source", "vertices", "precompute_s", "visibility_s", "view_162_ms", "view_162_min",
                    "view_162_max", "light_162_ms", "light_162_min", "light_162_max", "light_642_ms", "light_642_min",
                    "light_642_max", "bandwidth_642_GBps"])
        for r in rows:
            w.writerow([r["mesh"], r["source"], r["vertices"], f"{r['precompute_s']:.3f}", f"{r['visibility_s']:.3f}",
                        *(f"{x * 1e3:.3f}" for x in (r["view_162"].median, r["view_162"].lo, r["view_162"].hi,
                                                      r["light_162"].median, r["light_162"].lo, r["light_162"].hi,
                                                      r["light_642"].median, r["light_642"].lo, r["light_642"].hi)),
                        f"{r['bandwidth_642_GBps']:.2f}"])
    lines = [f"Machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}, peak RSS {peak_rss_mb():.0f} MB. "
             "Median [min–max] of several runs after a warm-up. Material: rough plastic GGX α = 0.3 "
             "(view dependent, the expensive case). Paper: GeForce 8800 + Core2 2.4 GHz.", "",
             "| mesh | vertices | precompute (s) | paper | viewpoint change | paper | lighting change 162 | paper "
             "| lighting change 642 | paper |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        p = r["paper"]
        pp = (f"{p[1]} s", f"{p[2]} ms", f"{1000 / p[3]:.1f} ms ({p[3]} FPS)", f"{1000 / p[4]:.1f} ms ({p[4]} FPS)") \
            if p else ("–",) * 4
        lines.append(f"| {r['mesh']} ({r['source']}) | {r['vertices']} | {r['precompute_s']:.1f} | {pp[0]} | "
                     f"{r['view_162'].fmt()} | {pp[1]} | {r['light_162'].fmt()} | {pp[2]} | {r['light_642'].fmt()} | "
                     f"{pp[3]} |")
    for e in extra_rows:
        lines.append(e)
    (out / "table1.md").write_text("\n".join(lines) + "\n")
    return out / "table1.md"


def _solve_md(rows):
    lines = ["| L-SRBFs | painted vertices | solve from scratch | paper | interactive edit (recolour + re-solve) |",
             "|---:|---:|---:|---:|---:|"]
    for r in rows:
        paper = "1–5 s" if r["n_l"] == 162 else "–"
        lines.append(f"| {r['n_l']} | {r['painted']} | {r['cold'].fmt()} | {paper} | {r['edit'].fmt()} |")
    return lines


def _scaling_md(rows):
    lines = ["| vertices | L-SRBFs | viewpoint change | lighting change |", "|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['vertices']} | {r['n_l']} | {r['view'].fmt()} | {r['light'].fmt()} |")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m validation.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two meshes, fewer runs, no 150k mesh, 10 s peer")
    ap.add_argument("--out", default=str(ROOT / "results" / "bench"))
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--sections", default="first_minute,table1,solve,bandwidth,scaling,solver,peer",
                    help="comma-separated subset of first_minute,table1,solve,bandwidth,scaling,solver,peer")
    ap.add_argument("--baseline", type=Path, help="first_minute: a checkout of an earlier commit, timed in turn")
    ap.add_argument("--peer-budget", type=float, default=60.0, help="seconds of Mitsuba optimisation")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sections = set(args.sections.split(","))
    runs = 3 if args.quick else args.runs
    md = [f"# ibrush benchmarks", "", f"`python -m validation.bench` on {os.cpu_count()} cores "
          f"({time.strftime('%Y-%m-%d')}). Every figure is the median [min–max] of several runs after a warm-up.", ""]
    rows = []
    if "first_minute" in sections:  # first: fresh processes, before this one's runs warm anything else
        fm = first_minute.measure(runs, args.baseline, log=lambda m: print(f"[bench] {m}", flush=True))
        md += first_minute.markdown(first_minute.summary(fm), runs) + [""]
    if "table1" in sections:
        rows = table1(args.quick, runs=runs)
        write_table1(rows, out)
        md += ["## The paper's Table 1", "", (out / "table1.md").read_text(), ""]
    if "solve" in sections:
        sc = next((r for r in bench_meshes(True) if r[0] == "dragon"), None)
        scene, label = (sc[2], f"{sc[0]} ({sc[3]})") if sc else (load_scene("teapot"), "teapot")
        print(f"[bench] solve timings on {label}", flush=True)
        srows = solve_timings(scene, runs=runs)
        md += ["## Lighting estimation", "", f"On {label}, {scene.n_vertices} vertices; 10 diffuse strokes "
               "covering the painted vertices; the one-time view transfer (0.1–0.3 s per camera position) "
               "excluded. Paper: 1–5 s for 162 L-SRBFs.", ""] + _solve_md(srows) + [""]
    if "bandwidth" in sections and rows:
        bw = stream_bandwidth()
        md += ["## The physical limit of the lighting-change step", "",
               f"Streaming copy (numpy, 256 MiB, read + write): **{bw:.1f} GB/s**.", "",
               "| mesh | T' bytes per frame (642 L-SRBFs) | achieved GB/s | ratio to the copy |", "|---|---:|---:|---:|"]
        for r in rows:
            md.append(f"| {r['mesh']} | {r['bandwidth_642_GBps'] * r['light_642'].median * 1e9 / 1e6:.1f} MB | "
                      f"{r['bandwidth_642_GBps']:.1f} | {r['bandwidth_642_GBps'] / bw:.2f} |")
        md += ["", "The lighting-change step is one streaming read of the front-facing rows of T' "
               "(float32, contiguous); the ratio says how close it runs to this machine's memory bandwidth.", ""]
    if "scaling" in sections:
        srows = scaling(runs=runs, out=out, include_150k=not args.quick)
        md += ["## Scaling", "", "Built-in teapot tessellated and decimated to each vertex count, rough plastic. "
               "![scaling](img/scaling.png)", ""] + _scaling_md(srows) + [""]
    if "solver" in sections:
        grid = bs.strokes_by_lobes(strokes=(20, 200) if args.quick else (20, 200, 800),
                                   log=lambda m: print(m, flush=True))
        plot = bs.plot_grid(grid, out)
        md += bs.markdown(grid, bs.dragon_targets(runs), bs.web_view_rebuild(), f"img/{plot.name}",
                          bs.display_view_change())
    if "peer" in sections:
        pr = compare(budget_s=10.0 if args.quick else args.peer_budget, log=lambda m: print(m, flush=True))
        curve = pr.pop("curve")
        _plot_peer(curve, pr, out)
        f = lambda x: "–" if x is None else f"{100 * x:.1f} %"
        md += ["## Against Mitsuba's differentiable rendering", "",
               f"Scene {pr['scene']}, {pr['painted']} painted vertices (targets: Mitsuba `direct` under the scene's "
               f"preset), judged by Mitsuba per-vertex `direct` radiance (judge noise {f(pr['judge_noise'])}).", "",
               "| method | time | painted-target error |", "|---|---:|---:|",
               f"| ibrush solve (162 L-SRBFs) | {pr['ibrush_solve_s'] * 1e3:.1f} ms (+ {pr['ibrush_view_s']:.2f} s "
               f"one-time view transfer) | {f(pr['ibrush_error'])} |",
               f"| Mitsuba prb + Adam, after 1 s | 1 s | {f(pr['mitsuba_error_1s'])} |",
               f"| Mitsuba prb + Adam, after 10 s | 10 s | {f(pr['mitsuba_error_10s'])} |",
               f"| Mitsuba prb + Adam, after 60 s | 60 s | {f(pr['mitsuba_error_60s'])} |", "",
               f"Mitsuba needs **{pr['mitsuba_time_to_ibrush_error_s'] or float('nan'):.1f} s** to reach ibrush's "
               f"error ({pr['mitsuba_iterations']} Adam iterations in the budget); "
               + (f"ibrush's solve is **{pr['speedup_to_same_error']:.0f}x** faster to the same error."
                  if pr["speedup_to_same_error"] else "it never reaches it within the budget."),
               "![peer](img/peer.png)", ""]

        (out / "peer.json").write_text(json.dumps(pr, indent=2))
    (out / "benchmarks.md").write_text("\n".join(md) + "\n")
    print((out / "benchmarks.md").read_text())
    print(f"wrote {out / 'benchmarks.md'}")
    return 0


def _plot_peer(curve, pr, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogx([t for t, _ in curve], [100 * e for _, e in curve], "o-", ms=3, label="Mitsuba prb + Adam (env texels)")
    ax.semilogx([pr["ibrush_solve_s"]], [100 * pr["ibrush_error"]], "r*", ms=14, label="ibrush solve")
    ax.axhline(100 * pr["judge_noise"], color="gray", ls=":", label="judge noise")
    ax.set_xlabel("seconds of compute")
    ax.set_ylabel("painted-target error (%)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "peer.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
