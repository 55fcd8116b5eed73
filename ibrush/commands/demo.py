"""``ibrush demo [--out DIR]``: the main job of ibrush, end to end, on the default scene.

The example strokes an artist painted on the statue (``scenes/statue.strokes.json``: a warm key on
the face and pedestal, a cool fill on the shadow side, the sunlit ground and the cast shadow) are
solved by the multi-scale solver into an environment of L-SRBFs (+ sharp lights); the PRT image
under it is compared with a Mitsuba reference of the same mesh, material and camera; and the
lighting is exported for the tools it renders in. Writes into ``DIR`` (default ``out/``):

* ``demo.png``: one figure, three panels of ``size x size`` pixels side by side: the PRT view with
  the strokes drawn on it | the Mitsuba reference (``direct``, 2 x ``spp``) | the per-pixel relative
  error (magma, black 0 to white :data:`ERROR_VMAX`; grey off the object), all under the stroke
  file's tone map;
* ``demo_env.exr``: the solved env map, lat-long (Mitsuba convention), linear float32 RGB;
* ``demo_export/``: ``mitsuba/scene.xml``, ``model.glb`` + ``env.exr`` (glTF) and ``scene.blend``
  (only where Blender's ``bpy`` is installed, ``make blender``; else a line says it was skipped),
  through :func:`ibrush.commands.export.write_exports`;
* ``demo.json``: the summary (error, noise, timings, lobes, files);

and prints one summary line. The Mitsuba reference, its shadow masks and the visibility go through
the content stores (:mod:`validation.refcache`, :mod:`ibrush.core.store`), so a second run renders
no reference.
"""
from __future__ import annotations

import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

#: the example strokes, relative to the scenes folder
STROKES = "statue.strokes.json"
#: the error panel's colour scale: relative error 0 .. ERROR_VMAX
ERROR_VMAX = 0.2


def run_demo(out, *, size: int = 128, spp: int = 256, env_height: int = 256, blender: bool | None = None,
             cache=None) -> dict:
    """Solve, validate and export (module docstring); returns the summary written to ``demo.json``.

    ``size``: the side in pixels of each panel (and of the Mitsuba reference); ``spp``: samples per
    pixel of each of the two reference renders (seeds 1, 2; their difference is the noise);
    ``env_height``: the height of the env maps written (width twice it); ``blender``: write
    ``scene.blend`` (None: where ``bpy`` is installed); ``cache``: a
    :class:`validation.refcache.ReferenceCache` (None: the default one, :func:`validation.refcache.default_location`).
    Summary keys: ``rel_rmse`` / ``noise`` (object-pixel relRMSE of PRT vs Mitsuba and the reference's
    own noise, fractions), ``seconds`` (wall) and ``cpu_seconds`` (this process and its children),
    ``steps`` (wall seconds of engine, solve, validate, figure, export), ``solve_seconds``, ``n_lights``, ``n_strokes``, ``exports``, ``blender_skipped`` (why, or None)."""
    from validation import refcache
    from validation.report import evaluate

    from ..engine.pipeline import engine_for
    from ..geometry.camera import Camera
    from ..geometry.scene import SCENES_DIR
    from ..io import blender as blender_io
    from ..io.export import write_latlong_exr
    from ..solver.registry import make_solver
    from ..strokes import load_strokes
    from .export import write_exports
    from .solve import scene_of_strokes

    t0, c0 = time.perf_counter(), _cpu()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    strokes_path = SCENES_DIR / STROKES
    sc = scene_of_strokes(strokes_path)
    strokes, meta = load_strokes(strokes_path, sc)
    steps = {}
    engine = engine_for(sc, progress=False)
    steps["engine"] = _lap(t0)
    solver = make_solver("multiscale", sc, engine, count=162)
    sol = solver.solve(strokes)
    steps["solve"] = _lap(t0, steps)
    for w in sol.warnings:
        print(f"warning: {w}", file=sys.stderr)
    L = sol.lighting
    painted = strokes[0].camera
    cam = Camera(**{**painted.__dict__, "resolution": (size, size * painted.height // painted.width)})
    tm = meta.get("tonemap")  # the tone map the strokes were painted under (a ToneMap), or None
    with refcache.use(cache if cache is not None else refcache.ReferenceCache(refcache.default_location())):
        ev = evaluate(sc, L, camera=cam, engine=engine, spp=spp, seeds=(1, 2), vertex_spp=0, tonemap=tm,
                      checks_on=False, source=STROKES)
    steps["validate"] = _lap(t0, steps)
    figure = demo_figure(ev, strokes, painted.width, cam.width)
    Image.fromarray(figure).save(out / "demo.png")
    write_latlong_exr(L, out / "demo_env.exr", env_height)
    steps["figure"] = _lap(t0, steps)
    want = {"mitsuba", "gltf"}
    skipped = None
    if blender is None:
        blender = blender_io.has_blender()
        if not blender:
            skipped = blender_io._FIX
    if blender:
        want.add("blender")
    exports = write_exports(sc, L, painted, out / "demo_export", want, env_height=env_height, engine=engine)
    steps["export"] = _lap(t0, steps)
    im = ev.summary["image"]
    summary = {"scene": sc.name, "strokes": STROKES, "solver": "multiscale", "n_strokes": len(strokes),
               "n_lights": int(L.n), "n_sharp": len(L.sharp), "solve_seconds": round(float(sol.seconds), 3),
               "rel_rmse": float(im["rel_rmse"]), "rel_rmse_noise_corrected": float(im["rel_rmse_noise_corrected"]),
               "noise": float(ev.summary["reference"]["noise"]), "size": [cam.width, cam.height], "spp": spp,
               "reference_seconds": ev.summary["timings"]["reference_seconds"],
               "exports": sorted(exports), "blender_skipped": skipped,
               "files": {"figure": str(out / "demo.png"), "env": str(out / "demo_env.exr"),
                         "exports": str(out / "demo_export")},
               "steps": steps, "seconds": round(time.perf_counter() - t0, 2), "cpu_seconds": round(_cpu() - c0, 2),
               "cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()}
    (out / "demo.json").write_text(json.dumps(summary, indent=2))
    return summary


def _lap(t0: float, steps: dict | None = None) -> float:
    """Seconds since ``t0`` less those of the steps already timed."""
    return round(time.perf_counter() - t0 - sum((steps or {}).values()), 2)


def _cpu() -> float:
    """CPU seconds of this process and its waited-for children (the Blender export runs in one)."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def demo_figure(ev, strokes, painted_width: int, width: int) -> np.ndarray:
    """``(H, 3 W, 3)`` uint8: PRT with the strokes drawn | Mitsuba | per-pixel relative error, each
    panel ``H x W`` (the evaluation's camera), labelled in its top-left corner. ``strokes`` are drawn
    from their screen points, given in pixels of a camera ``painted_width`` wide."""
    import matplotlib

    from validation.report import display_images

    prt, ref = display_images(ev)
    err = np.nan_to_num(np.asarray(ev.error_map, np.float64), nan=-1.0)
    rgb = matplotlib.colormaps["magma"](np.clip(err / ERROR_VMAX, 0, 1))[..., :3]
    rgb[err < 0] = 0.55
    err_img = (rgb * 255 + 0.5).astype(np.uint8)
    panels = [Image.fromarray(np.ascontiguousarray(a)) for a in (prt, ref, err_img)]
    s = width / painted_width
    d = ImageDraw.Draw(panels[0])
    for st in strokes:
        if st.screen is None or not len(st.screen):
            continue
        pts = [(float(x) * s, float(y) * s) for x, y in np.asarray(st.screen)[:, :2]]
        col = tuple(int(c) for c in np.clip(np.asarray(st.color) ** (1 / 2.2) * 255 * 1.6, 0, 255))
        w = max(2, int(round(st.radius * s)))
        if len(pts) > 1:
            d.line(pts, fill=(255, 255, 255), width=w + 2)
            d.line(pts, fill=col, width=w)
        else:
            x, y = pts[0]
            d.ellipse((x - w, y - w, x + w, y + w), fill=col, outline=(255, 255, 255))
    im = ev.summary["image"]
    labels = ("PRT (ibrush), strokes", f"Mitsuba, 2 x {ev.summary['reference']['spp']} spp",
              f"error {im['rel_rmse']:.1%} (0-{ERROR_VMAX:.0%})")
    for p, text in zip(panels, labels):
        if p.width >= 64:
            dd = ImageDraw.Draw(p)
            dd.rectangle((0, 0, min(p.width, 6 * len(text) + 4), 12), fill=(0, 0, 0))
            dd.text((2, 1), text, fill=(255, 255, 255))
    return np.concatenate([np.asarray(p) for p in panels], axis=1)


def cmd_demo(args):
    from ..core.errors import IbrushError

    if not 8 <= args.size <= 2048:
        raise IbrushError("must be an integer in [8, 2048]", field="--size")
    if args.spp < 1:
        raise IbrushError("must be a positive integer", field="--spp")
    s = run_demo(Path(args.out), size=args.size, spp=args.spp)
    if s["blender_skipped"]:
        print(f"note: Blender export skipped: {s['blender_skipped']}", file=sys.stderr)
    print(f"{s['scene']}: {s['n_strokes']} strokes solved (multiscale, {s['n_lights']} L-SRBFs, "
          f"{s['steps']['solve']:.1f} s with the solver's set-up); PRT vs Mitsuba relRMSE {s['rel_rmse']:.1%} (reference noise "
          f"{s['noise']:.1%}); exported {', '.join(s['exports'])}; {s['seconds']:.1f} s "
          f"({s['cpu_seconds']:.1f} s CPU) -> {args.out}/demo.png, demo_env.exr, demo_export/")
    return 0


def register(sub):
    p = sub.add_parser("demo", help="solve the example strokes on the statue, compare with Mitsuba, export: "
                                    "out/demo.png, out/demo_env.exr, out/demo_export/")
    p.add_argument("--out", default="out")
    p.add_argument("--size", type=int, default=128, help="side of each panel and of the Mitsuba reference (pixels)")
    p.add_argument("--spp", type=int, default=256, help="samples per pixel of each of the two reference renders")
    p.set_defaults(func=cmd_demo)
