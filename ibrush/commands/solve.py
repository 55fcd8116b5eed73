"""``ibrush solve SCENE STROKES.json --out DIR``: strokes -> lighting -> files.

Writes ``env.exr`` (lat-long, Mitsuba convention), ``env.png`` (tone-mapped preview),
``env_cross.png`` (cube-map cross), ``render.png`` (the PRT image under the solved lighting from
the first stroke's camera), ``lighting.json`` (the solved L-SRBFs), ``mitsuba/`` (scene.xml +
meshes + env.exr, renders with ``mitsuba mitsuba/scene.xml`` as it is) and ``report.json``
(per-stroke residuals, solve time, number of L-SRBFs), and prints a short table.

All outputs are assembled in a temporary folder beside ``DIR`` and moved into place only when
everything succeeded: bad input (a malformed stroke file, an unknown version, strokes of another
mesh, vertex ids outside the mesh, NaN / infinite / negative colours) is an ``IbrushError``
(exit code 2) and writes nothing.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

OUTPUTS = ("env.exr", "env.png", "env_cross.png", "render.png", "lighting.json", "report.json", "mitsuba")


def cmd_solve(args):
    from ..errors import IbrushError
    from ..io import export
    from ..pipeline import engine_for, render_prt, write_image
    from ..render import auto_tonemap
    from ..scene import load_scene
    from ..solve import Solver
    from ..strokes import load_strokes

    if Path(args.scene).is_dir() and (Path(args.scene) / "session.json").exists():
        from .import_env import solve_session  # a session made by 'ibrush import-env': edit its map

        return solve_session(args, Path(args.scene))
    if not (args.diffuse_exponent >= 0 and args.diffuse_exponent < 1e3):
        raise IbrushError("must be a finite number >= 0", field="--diffuse-exponent")
    sc = load_scene(args.scene)
    strokes, meta = load_strokes(args.strokes, sc)
    if args.env_height < 2 or args.env_height > 8192:
        raise IbrushError("must be an integer in [2, 8192]", field="--env-height")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise IbrushError("exists and is not a folder", file=out, field="--out")
    engine = engine_for(sc, progress=not args.quiet)
    solver = Solver(sc, engine, count=args.l_srbfs, diffuse_exponent=args.diffuse_exponent)
    t0 = time.perf_counter()
    sol = solver.solve(strokes)
    for w in sol.warnings:
        print(f"warning: {w}", file=sys.stderr)
    L = sol.lighting
    cam = strokes[0].camera if strokes else sc.camera

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        export.write_latlong_exr(L, tmp / "env.exr", args.env_height)
        export.write_preview_png(L, tmp / "env.png", min(args.env_height, 512), meta.get("tonemap"))
        export.write_cross(L, tmp / "env_cross.png", max(16, min(args.env_height // 2, 256)), meta.get("tonemap"))
        L.save(tmp / "lighting.json")
        r = render_prt(sc, L, cam, engine=engine)
        tm = meta.get("tonemap") or auto_tonemap(r.rgb, r.alpha)
        write_image(tmp / "render.png", r, sc.with_camera(cam), tm)
        export.export_mitsuba(sc, L, tmp / "mitsuba", camera=cam, env_height=args.env_height, spp=args.spp)
        report = {"scene": sc.name, "scene_file": str(args.scene), "strokes_file": str(args.strokes),
                  "mesh_hash": sc.mesh_hash, "n_vertices": sc.n_vertices, "diffuse_exponent": args.diffuse_exponent,
                  "camera": cam.to_dict(), **sol.to_dict()}
        (tmp / "report.json").write_text(json.dumps(report, indent=2))
        # move into place
        out.mkdir(parents=True, exist_ok=True)
        for name in OUTPUTS:
            src, dst = tmp / name, out / name
            if dst.is_dir() and not dst.is_symlink():
                shutil.rmtree(dst)
            os.replace(src, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _print_table(sol, time.perf_counter() - t0)
    print(f"wrote {', '.join(OUTPUTS)} to {out}")
    return 0


def _print_table(sol, total):
    print(f"{'stroke':<14} {'brush':<8} {'verts':>6} {'target (linear RGB)':<24} {'rendered':<24} {'rel.err':>7}  status")
    for r in sol.results:
        t = " ".join(f"{x:6.3f}" for x in r.target)
        g = " ".join(f"{x:6.3f}" for x in r.rendered)
        rel = "   -   " if r.relative != r.relative else f"{100 * r.relative:6.1f}%"
        print(f"{r.id[:14]:<14} {r.brush:<8} {r.n_vertices:>6} {t:<24} {g:<24} {rel:>7}  {r.status}")
    print(f"{sol.n_lights} L-SRBFs ({sol.lighting.n_base} base + {sol.n_added} added), "
          f"{sol.n_painted} painted vertices, solved in {1000 * sol.seconds:.1f} ms")


def register(sub):
    from ..solve import DIFFUSE_EXPONENT

    p = sub.add_parser("solve", help="solve the lighting from a stroke file and write env map, render, Mitsuba scene")
    p.add_argument("scene", help="scene .toml, mesh file, built-in scene name, or a session folder made by "
                                 "'ibrush import-env' (then the strokes edit the imported map's groups)")
    p.add_argument("strokes", help="stroke file (.json, format 'ibrush-strokes')")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--l-srbfs", type=int, default=162, choices=(162, 642, 2562), help="base L-SRBFs (default 162)")
    p.add_argument("--diffuse-exponent", type=float, default=DIFFUSE_EXPONENT,
                   help=f"exponent p of the diffuse brush's weights w = (t'/max t')^p (default {DIFFUSE_EXPONENT}; "
                        "1 is the paper's rule exactly)")
    p.add_argument("--env-height", type=int, default=512, help="lat-long env map height (width = 2 x height)")
    p.add_argument("--spp", type=int, default=256, help="samples per pixel in the exported Mitsuba scene")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_solve)
