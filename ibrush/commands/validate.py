"""``ibrush validate SCENE [--lighting FILE|PRESET|SESSION] --out DIR``: the PRT engine against
Mitsuba 3 (``validation/``): ``compare.png``, ``report.json``, ``report.md``.

Exit codes: 0 when the report's own checks (shadow ratio, highlight, where they apply) pass and
every bound given on the command line (``--max-error 3%`` and the others of :data:`BOUND_FLAGS`,
:mod:`validation.bounds`) holds; 1 when one does not (a bound whose reference noise is at least
half of it counts as not holding: the spp needed is printed); 2 on bad input."""
from __future__ import annotations

import time
from pathlib import Path


def _resolution(cam, args):
    if args.resolution:
        return tuple(args.resolution)
    w, h = cam.width, cam.height
    s = min(1.0, args.max_side / max(w, h))
    return max(8, int(round(w * s))), max(8, int(round(h * s)))


#: command-line flag -> bound name (validation.boundkinds.KINDS)
BOUND_FLAGS = {"--max-error": "rel_rmse", "--max-error-noise-corrected": "rel_rmse_noise_corrected",
               "--max-shadow-error": "shadow_rel_rmse", "--max-highlight-error": "highlight_rel_rmse",
               "--max-vertex-error": "vertex_rel_rmse", "--max-delta-e": "stroke_delta_e"}


def _bounds(args):
    from validation.bounds import Bound, parse_limit

    out = []
    for flag, name in BOUND_FLAGS.items():
        v = getattr(args, flag[2:].replace("-", "_"))
        if v is not None:
            out.append(Bound(name, parse_limit(name, v, field=flag)))
    return out


def cmd_validate(args):
    from validation.inputs import resolve
    from validation.report import evaluate, write_report

    from ..core.errors import IbrushError
    from ..engine.pipeline import engine_for
    from ..geometry.camera import Camera
    from ..geometry.scene import load_scene
    from ..lighting.lobe_count import choice_line
    from ..lighting.split import describe

    if args.spp < 1 or (args.vertex_spp is not None and args.vertex_spp < 0) or args.path_spp < 0:
        raise IbrushError("sample counts must be positive", field="--spp")
    if args.seeds[0] == args.seeds[1]:
        raise IbrushError("give two different seeds", field="--seeds")
    bounds = _bounds(args)
    if args.vertex_spp == 0 and any(b.needs_vertices() for b in bounds):
        raise IbrushError("a vertex bound needs the per-vertex reference (--vertex-spp > 0)", field="--max-vertex-error")
    t0 = time.perf_counter()
    if args.scene.startswith("validation:"):  # the small scenes of ibrush's own CI (validation/scenes.py)
        from validation.checkfile import resolve_lighting, resolve_scene

        sc = resolve_scene(args.scene)
        inp = resolve_lighting(sc, args.scene, args.lighting, args.l_srbfs)
    else:
        sc = load_scene(args.scene)
        inp = resolve(sc, args.lighting, args.l_srbfs, split=not args.no_split)
    cam = inp.camera or sc.camera
    cam = Camera(**{**cam.__dict__, "resolution": _resolution(cam, args)})
    eng = engine_for(sc, t_count=args.t_srbfs, transfer_resolution=args.transfer_resolution,
                     projection=args.projection, visibility_resolution=args.visibility_resolution)
    if any(b.name == "stroke_delta_e" for b in bounds) and not inp.strokes:
        raise IbrushError("a stroke bound needs a session with strokes as --lighting", field="--max-delta-e")
    from validation import refcache
    from validation.bounds import check_bounds, own_check_verdicts

    cache = refcache.ReferenceCache(args.cache) if args.cache else None
    with refcache.use(cache):
        ev = evaluate(sc, inp.lighting, camera=cam, engine=eng, spp=args.spp, seeds=tuple(args.seeds),
                      vertex_spp=args.vertex_spp, path_spp=args.path_spp, tonemap=inp.tonemap, strokes=inp.strokes,
                      env_image=inp.env_image,
                      env_spp=((args.env_spp or args.spp // 4) if inp.env_image is not None else 0),
                      source=inp.source)
        verdicts = check_bounds(ev, bounds, strokes={"scene": sc, "lighting": inp.lighting, "strokes": inp.strokes,
                                                     "seeds": tuple(args.seeds), "stroke_spp": args.spp})
    own = own_check_verdicts(ev.summary)
    ev.summary["bounds"] = [v.to_dict() for v in verdicts]
    ev.summary["passed"] = all(v.holds for v in verdicts + own)
    ev.summary["input"] = {"kind": inp.kind, "source": inp.source}
    if inp.env_fit_error is not None:
        ev.summary["input"]["srbf_fit"] = inp.env_fit_error
    paths = write_report(ev, Path(args.out))
    im = ev.summary["image"]
    print(f"{sc.name}: object-pixel relRMSE {im['rel_rmse']:.2%} (reference noise {ev.summary['reference']['noise']:.2%})"
          + (f", vertex relRMSE {ev.summary['vertices']['rel_rmse']:.2%}" if "vertices" in ev.summary else "")
          + f"; {time.perf_counter() - t0:.1f} s")
    if "strokes" in ev.summary:
        st = ev.summary["strokes"]
        print(f"  strokes: {st['within_bound']} of {st['n_measured']} consistent strokes within CIEDE2000 "
              f"{st['bound']} (max {st['max_delta_e']:.2f})")
    if (inp.env_fit_error or {}).get("load", {}).get("message"):
        print(f"  {'warning' if inp.env_fit_error['load']['shown'] else 'note'}: {inp.env_fit_error['load']['message']}")
    if "count_choice" in (inp.env_fit_error or {}):
        print(f"  {choice_line(inp.env_fit_error['count_choice'])}")
    if "split" in (inp.env_fit_error or {}):
        sp = inp.env_fit_error["split"]
        print(f"  sharp lights: {describe(sp)}; L-SRBFs fitted to the rest")
    if "original_envmap" in ev.summary:
        o = ev.summary["original_envmap"]
        print(f"  against Mitsuba under the original map: PRT {o['prt_vs_original']:.2%} "
              f"(noise-corrected {o['prt_vs_original_noise_corrected']:.2%}); the lighting alone "
              f"{o['rel_rmse_fit_vs_original']:.2%} (noise-corrected {o['rel_rmse_fit_vs_original_noise_corrected']:.2%})"
              + (f"; shadow region {o['shadow_prt_vs_original']:.2%} (noise-corrected "
                 f"{o['shadow_prt_vs_original_noise_corrected']:.2%})" if "shadow_prt_vs_original" in o else ""))
        if "shadow_ratio" in o and o["shadow_ratio"]["applicable"]:
            r = o["shadow_ratio"]
            print(f"  shadow/surround ratio vs the original: PRT {r['ratio_prt']:.3f}, Mitsuba {r['ratio_ref']:.3f} "
                  f"({100 * r['relative_difference']:+.1f} %)")
    for c in ev.summary.get("checks", []):
        print(f"  {c['check']}: {'n/a' if c['passed'] is None else 'pass' if c['passed'] else 'FAIL'}")
    for v in verdicts:
        print(f"  {v.bound}: {v.status.upper() if v.status != 'pass' else 'pass'}: {v.message}")
    for k, p in paths.items():
        print(f"  {k:>8}: {p}")
    return 0 if ev.summary["passed"] else 1


def register(sub):
    p = sub.add_parser("validate", help="compare the PRT image with a Mitsuba reference (error report)")
    p.add_argument("scene", help="scene .toml, mesh file, built-in scene name, builtin:NAME or validation:NAME")
    p.add_argument("--lighting", help="preset name, lighting .json, env map .exr/.hdr (lat-long, 2:1) or a "
                                      "session (default: the scene's preset)")
    p.add_argument("--out", required=True, help="output folder (compare.png, report.json, report.md)")
    p.add_argument("--spp", type=int, default=1024, help="samples per pixel of each of the two reference renders")
    p.add_argument("--seeds", type=int, nargs=2, default=(1, 2), metavar=("A", "B"),
                   help="sampler seeds of the two reference renders (their difference is the noise)")
    p.add_argument("--vertex-spp", type=int, default=None, help="samples per vertex of the per-vertex reference "
                                                                "(default: --spp; 0 skips it)")
    p.add_argument("--path-spp", type=int, default=0, help="also render full path tracing at this spp "
                                                           "(interreflection, reported, not bounded)")
    p.add_argument("--resolution", type=int, nargs=2, metavar=("W", "H"), help="image size (default: the "
                                                                               "camera's, at most --max-side)")
    p.add_argument("--max-side", type=int, default=256, help="longest image side when --resolution is not given")
    p.add_argument("--l-srbfs", type=int, default=None, choices=(162, 642, 2562),
                   help="L-SRBFs of a preset (default 162) or env map (default: the first count whose fit meets the "
                        "import's shading-error bound, ibrush.lighting.lobe_count)")
    p.add_argument("--no-split", action="store_true", help="env maps: fit the whole map with L-SRBFs (no sharp "
                   "lights split off)")
    p.add_argument("--env-spp", type=int, default=0, help="spp of the reference under the original env map "
                   "(default spp / 4)")
    p.add_argument("--t-srbfs", type=int, default=None, choices=(162, 642, 2562))
    p.add_argument("--projection", default=None, help="T-SRBF projection (default: the scene's / engine's)")
    p.add_argument("--transfer-resolution", type=int, default=None, choices=(4, 8, 16, 32))
    p.add_argument("--visibility-resolution", type=int, default=None, choices=(8, 16, 32))
    for flag, name in BOUND_FLAGS.items():
        from validation.boundkinds import KINDS

        label, unit = KINDS[name]
        p.add_argument(flag, default=None, metavar="3%" if unit == "fraction" else "X",
                       help=f"bound on the {label} (exit 1 when exceeded)")
    p.add_argument("--cache", default=None, help="reuse and store Mitsuba references in this folder or fsspec URL "
                                                 "(validation/refcache.py; default: no cache)")
    p.set_defaults(func=cmd_validate)
