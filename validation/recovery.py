"""Ground-truth recovery study (the paper's user study, Figure 15, automated).

``python -m validation.recovery [--out results/recovery] [--n 5 20 100]``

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
3. **solve** (:class:`ibrush.solve.Solver`, 162 L-SRBFs) and render the solved lighting with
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
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HDR_MAP = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "envmaps" / "studio_small_03_1k.hdr"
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
    from ibrush.strokes import from_screen

    from .report import stroke_colors

    from ibrush.errors import IbrushError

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
    from .report import ciede2000_display

    out = np.full(obj.shape, np.nan)
    out[obj] = ciede2000_display(a_rgb[obj], b_rgb[obj], tm)
    return out


def recover(scene, camera, target_ref, obj, strokes, tm, *, engine=None, count: int = 162, spp: int = 256,
            seeds=(1, 2), stroke_spp: int = 512) -> Recovery:
    """Solve for ``strokes`` and compare the Mitsuba rendering of the solution with the target."""
    from ibrush.solve import Solver

    from . import metrics
    from .reference import render_reference
    from .report import stroke_fidelity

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
        from .sunsky import sunsky_latlong

        out["sunsky"] = sunsky_latlong()
    if hdr is not None and Path(hdr).exists():
        from .reference import read_envmap

        img = read_envmap(hdr)  # validated lat-long, read with ibrush.io.images.read_hdr_image
        out[Path(hdr).stem] = img
    return out


def _env_display(env, tm, height=64):
    from ibrush.tonemap import to_uint8

    from .reference import downsample_envmap

    img = env.to_latlong(height) if hasattr(env, "to_latlong") else downsample_envmap(np.asarray(env), height)
    return to_uint8(tm, img)


def figure(path, scene, camera, target_name, target_env, target_ref, recs, tm) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibrush.render import to_display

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
           "stroke_max_delta_e", "stroke_mean_delta_e", "n_over_bound", "n_lights", "solve_s", "target_noise"]


def run(out, *, scenes=("statue", "teapot"), ns=NS, spp: int = 1024, solved_spp: int = 256, stroke_spp: int = 512,
        seed: int = 0, repeats: int = 3, hdr: Path | None = HDR_MAP, progress: bool = True,
        sunsky: bool = False) -> list[dict]:
    """Run the study into ``out`` (see the module docstring); returns the rows (one per scene,
    target, N and repeat; repeat ``r`` draws its stroke sites with seed ``seed + r``)."""
    from tqdm import tqdm

    from ibrush.cache import atomic_write
    from ibrush.pipeline import engine_for
    from ibrush.render import auto_tonemap

    from . import metrics
    from .reference import render_reference
    from .scenes import scene_lighting, small_scene

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    jobs = []
    for name in scenes:
        tg = {f"preset {scene_lighting(name).name}": scene_lighting(name)}
        tg.update(targets(hdr=hdr, sunsky=sunsky))
        for tname, env in tg.items():
            jobs.append((name, tname, env))
    bar = tqdm(total=len(jobs) * len(ns) * repeats, desc="recovery study", unit="solve", disable=not progress, file=sys.stderr)
    for name, tname, env in jobs:
        sc = small_scene(name)
        cam = sc.camera
        eng = engine_for(sc, progress=False)
        tref = render_reference(sc, env, cam, spp=spp)
        obj = metrics.object_mask(tref.alpha)
        tref.measure_noise(obj)
        tm = auto_tonemap(tref.rgb, obj.astype(np.float32))
        for rep in range(repeats):
            rng = np.random.default_rng(seed + rep)
            pix = sample_pixels(obj, max(ns), rng)
            all_strokes = paint_from_target(sc, cam, env, pix, spp=stroke_spp, prefix=f"r{rep}s")
            recs = []
            for n in ns:
                bar.set_postfix_str(f"{name} / {tname} / N={n} / repeat {rep}")
                rec = recover(sc, cam, tref, obj, all_strokes[:n], tm, engine=eng, spp=solved_spp,
                              stroke_spp=stroke_spp, seeds=(2 * rep + 1, 2 * rep + 2))
                recs.append(rec)
                rows.append({"scene": name, "target": tname, "n": n, "repeat": rep, **rec.numbers,
                             "target_noise": tref.noise})
                bar.update(1)
            if rep == 0:
                safe = "".join(ch if ch.isalnum() else "_" for ch in tname)
                figure(out / f"recovery_{name}_{safe}.png", sc, cam, tname, env, tref, recs, tm)
    bar.close()
    with open(out / "recovery.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.6g}" if isinstance(r.get(k), float) else r.get(k)) for k in COLUMNS})
    atomic_write(out / "recovery.md", markdown(rows))
    return rows


def markdown(rows) -> str:
    """One line per scene, target and N: mean (and spread, min-max) over the repeats."""
    lines = ["| scene | target | N | repeats | relRMSE (linear), mean (min-max) | mean CIEDE2000 | p95 CIEDE2000 | "
             "strokes: worst CIEDE2000 (consistent) | consistent strokes | consistent strokes over 3 | solve |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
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
                     f"{int(col('n_over_bound').sum())} of {int(col('n_consistent').sum())} | "
                     f"{col('solve_s').mean() * 1e3:.0f} ms |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m validation.recovery", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results/recovery")
    ap.add_argument("--scenes", nargs="+", default=["statue", "teapot"])
    ap.add_argument("--n", type=int, nargs="+", default=list(NS))
    ap.add_argument("--spp", type=int, default=1024, help="spp of each of the two target renders")
    ap.add_argument("--solved-spp", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="stroke-site draws per N (seeds seed, seed+1, ...)")
    ap.add_argument("--no-hdr", action="store_true", help="skip the real HDR map target")
    ap.add_argument("--no-sunsky", action="store_true", help="skip the generated sun + sky target")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = run(args.out, scenes=args.scenes, ns=tuple(sorted(args.n)), spp=args.spp, solved_spp=args.solved_spp,
               seed=args.seed, repeats=args.repeats, hdr=None if args.no_hdr else HDR_MAP,
               sunsky=not args.no_sunsky)
    print(markdown(rows))
    print(f"wrote {args.out} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
