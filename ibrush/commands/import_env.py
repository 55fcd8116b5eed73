"""``ibrush import-env MAP [--mask MASK] --scene SCENE --out SESSION``: an imported HDR map as a session.

The map (EXR or Radiance HDR, any size, 2:1) is loaded by the rule of :mod:`ibrush.lighting.lossy`
(lossy-compression ringing clamped to 0, with a warning naming its texels and share of the power),
split into its sharp lights (suns, the moon, lamps, windows: :func:`ibrush.lighting.split.split_sharp`;
``--no-split`` turns that off) and a remainder fitted with L-SRBFs (162, 642 or 2,562: the first whose fit
meets the shading-error bound of :mod:`ibrush.lighting.lobe_count`, unless ``--count`` names one) and, with
a mask, split into groups; the session folder holds the usual session files plus the original
map and its fit, labels and group scales (:func:`ibrush.lighting.envmap.save_environment`). Then
``ibrush solve SESSION STROKES.json --out DIR`` edits it: one non-negative scale per group and
channel (:func:`ibrush.lighting.envmap.solve_groups`). Bad input (not 2:1, NaN, more negative power
than ringing, an unreadable file, a mask of the wrong aspect or with too many labels) exits with code 2
and writes nothing.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


def cmd_import_env(args):
    from ..core.errors import IbrushError
    from ..geometry.scene import load_scene
    from ..lighting.envmap import import_environment, render_fit_error, save_environment
    from ..lighting.lobe_count import COUNTS, choice_line
    from ..lighting.split import describe, light_line
    from ..session.model import Session

    sc = load_scene(args.scene)
    if args.count is not None and args.count not in COUNTS:
        raise IbrushError("must be 162, 642 or 2562", field="--count")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise IbrushError("exists and is not a folder", file=out, field="--out")
    t0 = time.perf_counter()
    env, info = import_environment(args.map, args.mask, count=args.count, fit_height=args.fit_height,
                                   split=not args.no_split)
    info["import_seconds"] = time.perf_counter() - t0
    if "warning" in info:
        print(f"warning: {info['warning']}", file=sys.stderr)
    if args.render_error:
        from ..geometry.camera import Camera

        small = sc.with_camera(Camera(**{**sc.camera.__dict__, "resolution": (128, 128)}))
        info.update(render_fit_error(small, env.original, env.lighting(), spp=args.spp))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        ses = Session(sc, scene_ref=str(args.scene), lighting=env.lighting())
        ses.save(tmp)
        save_environment(env, tmp)
        (tmp / "import_report.json").write_text(json.dumps(info, indent=2))
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"imported {args.map}: {env.original.shape[1]} x {env.original.shape[0]}, {env.base.n} L-SRBFs, "
          f"{env.n_groups} group(s) {info['lobes_per_group']}, in {info['import_seconds']:.1f} s")
    load = info.get("load") or {}
    if load.get("message"):
        print(f"{'warning' if load['shown'] else 'note'}: {load['message']}", file=sys.stderr)
    sp = info.get("split")
    if sp is not None:
        print(f"  sharp lights: {describe(sp)} (split in {info['split_seconds']:.2f} s)")
        for e in sp["lights"]:
            print(f"    {light_line(e)}")
        print(f"  L-SRBFs fitted to the remainder ({100 * (1 - sp['sharp_power_share']):.1f} % of the power)")
    print(f"  smooth fit: {info['count']} L-SRBFs in {info['seconds']:.1f} s, relative RMSE "
          f"{100 * info['map_rel_rmse_resampled']:.1f} % pixel by pixel against the remainder they fit (at "
          f"{info['fit_height']} rows), power ratio {info['power_ratio'][1]:.3f}"
          + ("; the sharp lights are the map's own pixels (discs: the same power); the edges they leave in the "
             "remainder dominate that RMSE, not what a render sees (--render-error measures that)"
             if sp and sp["lights"] else ""))
    if "count_choice" in info:
        print(f"  lobe count: {choice_line(info['count_choice'])}")
    if "render_rel_rmse" in info:
        print(f"  rendering under the fit vs the original (Mitsuba direct): relative RMSE "
              f"{100 * info['render_rel_rmse']:.1f} % (reference noise {100 * info['reference_noise']:.1f} %)")
    print(f"wrote the session {out}")
    return 0


def solve_session(args, session_dir: Path):
    """``ibrush solve SESSION STROKES.json --out DIR`` for a session made by ``import-env``."""
    from ..core.errors import IbrushError
    from ..engine.images import auto_tonemap
    from ..engine.pipeline import engine_for, render_prt, write_image
    from ..io import export
    from ..io.images import write_exr
    from ..io.mitsuba_scene import export_folder
    from ..lighting.envmap import load_environment
    from ..session.model import Session
    from ..solver.groups import solve_groups
    from ..strokes import load_strokes

    ses = Session.load(session_dir)
    sc = ses.scene
    env = load_environment(session_dir)
    if env is None:
        raise IbrushError("this session has no imported environment map; give a scene file to solve from "
                          "scratch, leave the stroke file out to solve the session's own strokes, or make the "
                          "session with 'ibrush import-env'", file=session_dir)
    if args.strokes is None:  # ibrush solve SESSION: the session's own strokes
        strokes, meta = list(ses.strokes), {"tonemap": ses.tonemap}
    else:
        strokes, meta = load_strokes(args.strokes, sc)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise IbrushError("exists and is not a folder", file=out, field="--out")
    engine = engine_for(sc, progress=not args.quiet)
    sol = solve_groups(sc, env, strokes, engine=engine)
    for w in sol.warnings:
        print(f"warning: {w}", file=sys.stderr)
    env.scales = sol.scales
    L = sol.lighting
    cam = strokes[0].camera if strokes else sc.camera
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    names = ("env.exr", "env_srbf.exr", "env.png", "render.png", "lighting.json", "report.json", "mitsuba")
    try:
        write_exr(tmp / "env.exr", env.edited_original())  # original resolution, sharp where the mask is
        export.write_latlong_exr(L, tmp / "env_srbf.exr", args.env_height)
        export.write_preview_png(L, tmp / "env.png", min(args.env_height, 512), meta.get("tonemap"))
        L.save(tmp / "lighting.json")
        r = render_prt(sc, L, cam, engine=engine)
        write_image(tmp / "render.png", r, sc.with_camera(cam), meta.get("tonemap") or auto_tonemap(r.rgb, r.alpha))
        # the Mitsuba export uses the edited original map, not its SRBF approximation
        export_folder(sc.with_camera(cam), L, tmp / "mitsuba", spp=args.spp, env_image=env.edited_original())
        report = {"scene": sc.name, "session": str(session_dir), "strokes_file": str(args.strokes),
                  "groups": env.n_groups, "scales": sol.scales.tolist(), "n_lights": L.n,
                  "solve_seconds": sol.seconds, "strokes": sol.residuals, "warnings": sol.warnings,
                  "mitsuba_env": "edited original (original x per-group scale)"}
        (tmp / "report.json").write_text(json.dumps(report, indent=2))
        out.mkdir(parents=True, exist_ok=True)
        for name in names:
            dst = out / name
            if dst.is_dir():
                shutil.rmtree(dst)
            os.replace(tmp / name, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"{'stroke':<14} {'target (linear RGB)':<24} {'rendered':<24} {'rel.err':>7}  status")
    for r in sol.residuals:
        t = " ".join(f"{x:6.3f}" for x in r["target"])
        g = " ".join(f"{x:6.3f}" for x in r["rendered"])
        print(f"{r['id'][:14]:<14} {t:<24} {g:<24} {100 * r['relative']:6.1f}%  {r['status']}")
    print(f"{env.n_groups} group scales solved in {1000 * sol.seconds:.1f} ms; wrote {', '.join(names)} to {out}")
    return 0


def register(sub):
    p = sub.add_parser("import-env", help="import an HDR env map (+ mask of editable groups) as a session")
    p.add_argument("map", help="lat-long map, .exr or .hdr, 2:1")
    p.add_argument("--mask", help="image of the map's aspect: flat colors or integer labels, one group each")
    p.add_argument("--scene", required=True, help="scene .toml, mesh file, or built-in scene name")
    p.add_argument("--out", required=True, help="session folder to write")
    p.add_argument("--count", type=int, default=None,
                   help="L-SRBFs of the fit (162, 642, 2562; default: the first of them whose fit meets the "
                        "import's shading-error bound, ibrush.lighting.lobe_count)")
    p.add_argument("--fit-height", type=int, default=128, help="rows of the resampled map that is fitted")
    p.add_argument("--render-error", action="store_true",
                   help="also measure the rendering error of the fit through Mitsuba (a few seconds)")
    p.add_argument("--spp", type=int, default=256)
    p.add_argument("--no-split", action="store_true",
                   help="fit the whole map with L-SRBFs (no sharp lights split off)")
    p.set_defaults(func=cmd_import_env)
