"""``ibrush study bases --out DIR [--scene SCENE] [--lighting MAP] [--study FILE.toml]``: the PRT bases study.

Without ``--study`` a small version (:data:`validation.bases.SMALL`: one scene and map, a few settings of every
basis: SH, Haar, uniform SRBFs, free Gaussians, the sharp-light split, the multi-scale dictionary) runs in a few
minutes on 2 cores; ``--scene`` (a scene TOML, a mesh file, a validation scene name or ``builtin:NAME``) and
``--lighting`` (an ``.exr`` / ``.hdr`` map or ``sunsky``) put a researcher's own mesh and map in it. ``--study``
runs a whole study file (``validation/studies/bases.toml`` is the shipped one). Writes into ``DIR``:
``results.md`` (one table per scene and map, a row per basis and setting), ``results.csv``, ``timings.csv`` and
``error_<scene>_<map>.png``; ``DIR`` is also the study's store, so a second run resumes (docs/accuracy.md).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path


def cmd_study(args) -> int:
    from validation import bases
    from validation.distributed import summary_line

    from ..core.errors import IbrushError

    try:
        if args.study:
            if args.scene or args.lighting:
                raise IbrushError("give either --study or --scene / --lighting", field="--study")
            study = bases.load_bases_study(args.study)
        else:
            study = bases.small_study(args.scene, args.lighting)
    except IbrushError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    out = Path(args.out)
    rows, stats = bases.run_study(study, out, scheduler=args.scheduler, n_workers=args.workers,
                                  progress=not args.quiet, log=None if args.quiet else print)
    print((out / "results.md").read_text())
    print(summary_line(stats, len(rows), "basescells"))
    print(f"wrote {out}/results.md, results.csv, timings.csv, error_*.png ({time.perf_counter() - t0:.0f} s)")
    return 0


def register(sub):
    p = sub.add_parser("study", help="studies of ibrush's approximations against Mitsuba (bases: SH, Haar, SRBFs, "
                                     "Gaussians)",
                       description="Run a study against Mitsuba direct. 'bases': every PRT basis on the same engine "
                                   "and scenes, the error decomposed into the lighting alone and the transfer "
                                   "(docs/accuracy.md).")
    p.add_argument("which", choices=["bases"], help="the study (bases: the PRT approximations)")
    p.add_argument("--out", default="ibrush-study", help="output folder and store (default: ./ibrush-study)")
    p.add_argument("--scene", help="a scene TOML, mesh file, validation scene or builtin:NAME (default: statue)")
    p.add_argument("--lighting", help="an .exr / .hdr lat-long map or 'sunsky' (default: sunsky)")
    p.add_argument("--study", help="a whole bases study file instead of the small version "
                                   "(validation/studies/bases.toml)")
    p.add_argument("--scheduler", default="serial", help="'serial' (this process, default), 'local' (a Dask "
                                                         "LocalCluster) or tcp://HOST:8786")
    p.add_argument("--workers", type=int, help="LocalCluster workers (default: one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_study)
