"""Does the import's lobe-count proxy track the lighting alone? (issue 21, :mod:`ibrush.lighting.lobe_count`)

``python -m validation.lobe_count_check [--maps DIR] [--counts 162 642] [--spp 1024] [--size 64]``: for
every map of the folder, the sharp-light split of the import, then for each count the import's fit of
the remainder (:func:`ibrush.lighting.envmap.fit_lighting`, 128 rows), its proxy
(:func:`ibrush.lighting.lobe_count.shading_error`) and the lighting alone: Mitsuba ``direct`` on the
statue under the approximation (sharp lights + the fit) against Mitsuba under the original map, relative
RMSE over the object pixels, noise-corrected by both references' noise (raw in brackets). A markdown
table on stdout.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ibrush.lighting.envmap import fit_lighting, resample
from ibrush.lighting.lobe_count import PROXY_HEIGHT, shading_error
from ibrush.lighting.split import split_sharp

from . import metrics
from .reference import read_envmap, render_reference
from .scenes import small_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m validation.lobe_count_check", description=__doc__.split("\n\n")[0])
    ap.add_argument("--maps", default=str(Path(__file__).resolve().parents[1].parent / "shared/data/envmaps"))
    ap.add_argument("--counts", type=int, nargs="+", default=[162, 642])
    ap.add_argument("--spp", type=int, default=1024)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--scene", default="statue")
    args = ap.parse_args(argv)
    sc = small_scene(args.scene, resolution=(args.size, args.size))
    print(f"| map | count | proxy: diffuse | glossy | the lighting alone, {args.scene} (raw) |")
    print("|---|---:|---:|---:|---:|")
    for p in sorted(Path(args.maps).glob("*")):
        if p.suffix.lower() not in (".exr", ".hdr"):
            continue
        img = read_envmap(p)
        lights, rem, _ = split_sharp(img)
        orig = render_reference(sc, img, spp=args.spp, seeds=(1, 2))
        obj = metrics.object_mask(orig.alpha)
        orig.measure_noise(obj)
        for n in args.counts:
            L, _ = fit_lighting(rem, n, 128)
            e = shading_error(L.to_latlong(PROXY_HEIGHT, 2 * PROXY_HEIGHT), resample(rem, PROXY_HEIGHT),
                              resample(img, PROXY_HEIGHT))
            L.sharp = lights
            ap_ = render_reference(sc, L, spp=args.spp, seeds=(1, 2))
            ap_.measure_noise(obj)
            raw = metrics.rel_rmse(ap_.rgb, orig.rgb, obj)
            nc = metrics.noise_corrected(raw, float(np.hypot(ap_.noise, orig.noise)))
            print(f"| {p.stem} | {n} | {100 * e['diffuse']:.2f} | {100 * e['glossy']:.2f} | {100 * nc:.2f} "
                  f"({100 * raw:.2f}) |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
