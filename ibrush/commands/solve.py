"""``ibrush solve [SCENE] STROKES.json --out DIR``: strokes -> lighting -> files.

What can be inferred need not be given: ``ibrush solve STROKES.json`` loads the scene the stroke
file names (``scene.file``, relative to the stroke file, or a built-in scene of the same name), and
``ibrush solve SESSION`` re-solves a saved session (the web app's folders included) exactly as the
app solves it: its own strokes on its own scene, base grid and solver settings, rendered from its
camera with its tone map (:func:`solve_saved_session`). An explicit scene still wins, and the
stroke file's ``mesh_hash`` is checked against it.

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

import contextlib
import dataclasses
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

OUTPUTS = ("env.exr", "env.png", "env_cross.png", "render.png", "lighting.json", "report.json", "mitsuba")


def cmd_solve(args):
    from ..core import budget

    with budget.limited(args.memory_budget, field="--memory-budget"):
        return _solve(args)


def _solve(args):
    from ..core.errors import IbrushError
    from ..engine.images import auto_tonemap
    from ..engine.pipeline import engine_for, render_prt, write_image
    from ..geometry.scene import load_scene
    from ..io import export
    from ..solver.paper import DIFFUSE_EXPONENT
    from ..solver.registry import make_solver
    from ..strokes import load_strokes

    session = session_path(args.scene)
    if session is None and args.strokes is not None and session_path(args.strokes) is not None:
        # ibrush solve SCENE SESSION: a session whose scene only 'ibrush serve' knew (a folder or argument)
        return solve_saved_session(args, session_path(args.strokes), scene=load_scene(args.scene))
    inferred = None
    if args.strokes is None and session is None:
        if _looks_like_strokes(args.scene):  # ibrush solve STROKES.json: the scene from the stroke file
            inferred, args.strokes = scene_of_strokes(args.scene), args.scene
            args.scene = inferred.spec
        else:
            raise IbrushError("give a stroke file (ibrush solve [SCENE] STROKES.json), or a saved session",
                              field="strokes")
    if session is not None:
        from ..lighting.envmap import load_environment
        from .import_env import solve_session  # a session made by 'ibrush import-env': edit its map

        if load_environment(session.parent) is not None or args.strokes is not None:
            return solve_session(args, session.parent)  # (without a map: its error says what to do)
        return solve_saved_session(args, session)  # a saved session alone: as the app solves it
    sc = inferred or load_scene(args.scene)
    strokes, meta = load_strokes(args.strokes, sc)
    for w in meta["warnings"]:  # e.g. strokes saved on an earlier preparation of the mesh, re-covered
        print(f"warning: {w}", file=sys.stderr)
    # the options win; else the settings the stroke file was solved with (the web app writes them)
    saved = meta.get("solver") or {}
    base = saved.get("base") if args.l_srbfs is None else None
    if args.l_srbfs is None:
        args.l_srbfs = int(saved.get("count") or 162) if base is None else base.n
    if args.diffuse_exponent is None:
        args.diffuse_exponent = saved.get("diffuse_exponent", DIFFUSE_EXPONENT)
    if args.solver is None:
        args.solver = saved.get("solver") or "paper"
    if not (args.diffuse_exponent >= 0 and args.diffuse_exponent < 1e3):
        raise IbrushError("must be a finite number >= 0", field="--diffuse-exponent")
    if args.env_height < 2 or args.env_height > 8192:
        raise IbrushError("must be an integer in [2, 8192]", field="--env-height")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise IbrushError("exists and is not a folder", file=out, field="--out")
    engine = engine_for(sc, progress=not args.quiet)
    solver = make_solver(args.solver, sc, engine, count=args.l_srbfs, base=base,
                         diffuse_exponent=args.diffuse_exponent)
    t0 = time.perf_counter()
    sol = solver.solve(strokes, fixed=saved.get("fixed") or [])  # the sun the page solved them around
    for w in sol.warnings:
        print(f"warning: {w}", file=sys.stderr)
    L = sol.lighting
    cam = strokes[0].camera if strokes else sc.camera
    # per-stroke results by the app's rule (Solver.results: what the lighting renders at the reachable
    # vertices, sharp lights included), so the table and report.json say what the web app's stroke list says
    lobes = {r.id: r.lobe for r in sol.results}
    results = [dataclasses.replace(r, lobe=lobes.get(r.id)) for r in solver.results(strokes, L)]

    with _staged_outputs(out) as tmp:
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
                  "solver": args.solver, "camera": cam.to_dict(), **sol.to_dict(), "sharp": _sharp_summary(L),
                  "strokes": [r.to_dict() for r in results]}
        (tmp / "report.json").write_text(json.dumps(report, indent=2))
    _print_results(results, L, time.perf_counter() - t0)
    print(f"wrote {', '.join(OUTPUTS)} to {out}")
    return 0


def solve_saved_session(args, folder: Path, scene=None):
    """``ibrush solve SESSION --out DIR``: a saved session (:class:`ibrush.session.model.Session`, also
    a folder of the web app) re-solved exactly as the app solves it: its strokes on its base
    lighting's grid with its solver settings, rendered from its camera with its tone map, and
    its per-stroke results by :meth:`Session.stroke_results` (what the app's stroke list shows).
    A session editing an imported map keeps its saved lighting (the map's groups are solved by
    the app).
    ``scene``: the session's scene when the session cannot name it (``ibrush solve SCENE SESSION``: a
    scene from a folder or argument of ``ibrush serve``)."""
    from ..core.errors import IbrushError
    from ..session.model import Session

    if args.env_height < 2 or args.env_height > 8192:
        raise IbrushError("must be an integer in [2, 8192]", field="--env-height")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise IbrushError("exists and is not a folder", file=out, field="--out")
    ses = Session.load(folder, scene)  # a folder or its session.json
    for w in ses.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if args.solver is not None:  # the option wins over the session's own solver
        ses.set_solver(args.solver, solve=False, commit=False)
    t0 = time.perf_counter()
    sol = None
    if ses.extra.get("env") is None and not ses.held:  # a turned lighting is the state's as it is
        sol = ses.solve(commit=False)
        for w in (sol.warnings if sol is not None else ()):
            print(f"warning: {w}", file=sys.stderr)
    results = list(ses.stroke_results().values())
    seconds = time.perf_counter() - t0
    L, sc, cam = ses.lighting, ses.scene, ses.camera
    report = {"scene": sc.name, "scene_file": ses.scene_ref, "session": str(folder),
              "strokes_file": f"{folder} (its strokes)", "mesh_hash": sc.mesh_hash, "n_vertices": sc.n_vertices,
              "diffuse_exponent": ses.diffuse_exponent, "solver": ses.solver_kind, "n_base": L.n_base,
              "n_lights": L.n, "sharp": _sharp_summary(L),
              "camera": cam.to_dict(), "tonemap": ses.tonemap.to_dict(),
              "solve_seconds": None if sol is None else sol.seconds,
              "warnings": [] if sol is None else list(sol.warnings), "strokes": [r.to_dict() for r in results]}
    _write_outputs(out, ses, report, args)
    _print_results(results, L, seconds)
    print(f"wrote {', '.join(OUTPUTS)} to {out}")
    return 0


def _write_outputs(out: Path, ses, report: dict, args) -> None:
    """The files of OUTPUTS for a session's current lighting, assembled in a temporary sibling
    folder and moved into place only when all were written."""
    from ..io import export

    L, sc, cam, tm = ses.lighting, ses.scene, ses.camera, ses.tonemap
    with _staged_outputs(out) as tmp:
        export.write_latlong_exr(L, tmp / "env.exr", args.env_height)
        export.write_preview_png(L, tmp / "env.png", min(args.env_height, 512), tm)
        export.write_cross(L, tmp / "env_cross.png", max(16, min(args.env_height // 2, 256)), tm)
        L.save(tmp / "lighting.json")
        ses.write_render(tmp / "render.png")
        export.export_mitsuba(sc, L, tmp / "mitsuba", camera=cam, env_height=args.env_height, spp=args.spp)
        (tmp / "report.json").write_text(json.dumps(report, indent=2))


@contextlib.contextmanager
def _staged_outputs(out: Path):
    """A temporary folder beside ``out`` to write OUTPUTS into; they are moved into ``out`` only when
    the block finished without an error, and the temporary folder is removed either way."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        yield tmp
        out.mkdir(parents=True, exist_ok=True)
        for name in OUTPUTS:
            src, dst = tmp / name, out / name
            if dst.is_dir() and not dst.is_symlink():
                shutil.rmtree(dst)
            os.replace(src, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _print_results(results, L, seconds):
    print(f"{'stroke':<14} {'brush':<8} {'verts':>6} {'target (linear RGB)':<24} {'rendered':<24} {'rel.err':>7}  status")
    for r in results:
        t = " ".join(f"{x:6.3f}" for x in r.target)
        g = " ".join(f"{x:6.3f}" for x in r.rendered)
        rel = "   -   " if r.relative != r.relative else f"{100 * r.relative:6.1f}%"
        print(f"{r.id[:14]:<14} {r.brush:<8} {r.n_vertices:>6} {t:<24} {g:<24} {rel:>7}  {r.status}")
    print(f"{L.n} L-SRBFs ({L.n_base} base + {L.n - L.n_base} added) in {1000 * seconds:.1f} ms")
    if L.sharp:
        print("sharp lights: " + ", ".join(f"{x.name or x.kind} ({x.kind}, power {x.power().sum():.3g})" for x in L.sharp))


def _sharp_summary(L) -> list:
    """The sharp lights of ``L`` for report.json: name, kind, direction, angular radius, power (RGB)."""
    return [{"name": x.name, "kind": x.kind, "direction": x.direction.tolist(), "radius": float(x.radius),
             "power": x.power().tolist(), **({"pixels": int(len(x.pixels))} if x.kind == "region" else {})}
            for x in L.sharp]


def session_path(spec) -> Path | None:
    """The ``session.json`` of a saved session (a folder holding one, or the JSON file itself), else None."""
    p = Path(str(spec))
    if p.is_dir() and (p / "session.json").exists():
        return p / "session.json"
    if p.is_file() and p.suffix.lower() == ".json":
        try:
            with open(p, "rb") as fh:
                head = fh.read(4096)
        except OSError:
            return None
        if b'"ibrush-session"' in head:
            return p
    return None


def _looks_like_strokes(spec) -> bool:
    return Path(str(spec)).suffix.lower() == ".json"


def scene_of_strokes(path):
    """The scene a stroke file names: ``scene.file`` (a scene or mesh path relative to the stroke file,
    or ``builtin:NAME``), else the built-in scene (``scenes/NAME.toml``) of ``scene.name``.

    Returns the loaded :class:`~ibrush.geometry.scene.Scene`; its mesh hash is checked by ``load_strokes``."""
    from ..core.errors import IbrushError, check_format, read_user_json
    from ..geometry.scene import SCENES_DIR, load_scene
    from ..strokes import FORMAT, VERSION

    path = Path(path)
    d = read_user_json(path, "stroke")
    check_format(d, FORMAT, VERSION, "stroke", path)
    sd = d.get("scene") if isinstance(d.get("scene"), dict) else {}
    ref, name = sd.get("file"), sd.get("name")
    if isinstance(ref, str) and ref:
        if ref.startswith("builtin:"):
            return load_scene(ref)
        cand = path.parent / ref
        if cand.exists() or Path(ref).suffix:
            if not cand.exists():
                raise IbrushError(f"the scene file {cand} it names does not exist; give the scene: "
                                  "ibrush solve SCENE STROKES.json", file=path, field="scene.file")
            return load_scene(cand)
        return load_scene(ref)  # a name in scenes/
    if isinstance(name, str) and name and (SCENES_DIR / f"{name}.toml").exists():
        return load_scene(name)
    raise IbrushError("the stroke file names no scene file; give the scene: ibrush solve SCENE STROKES.json",
                      file=path, field="scene.file")


def register(sub):
    from ..solver.paper import DIFFUSE_EXPONENT

    p = sub.add_parser("solve", help="solve the lighting from a stroke file and write env map, render, Mitsuba scene")
    p.add_argument("scene", metavar="[SCENE] STROKES", help="scene .toml, mesh file, built-in scene name, or a saved "
                   "session (a session made by 'ibrush import-env': the strokes edit the imported map's groups); "
                   "or just the stroke file: the scene is the one it names (scene.file, relative to it)")
    p.add_argument("strokes", nargs="?", default=None, help="stroke file (.json, format 'ibrush-strokes'), "
                   "or a saved session on SCENE (one whose scene came from a folder of 'ibrush serve'); optional "
                   "after a session (its own strokes)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--l-srbfs", type=int, default=None, choices=(162, 642, 2562),
                   help="base L-SRBFs (default: the grid the stroke file was solved on, else 162)")
    p.add_argument("--solver", default=None, choices=("paper", "multiscale"),
                   help="'paper' (the paper's uniform grid + a lobe per specular stroke) or 'multiscale' (lobes from "
                        "32 to 4 degrees chosen sparsely on exact per-stroke transfer; lobes finer than the PRT's "
                        "become a sharp light); default: the stroke file's or session's solver, else paper")
    p.add_argument("--diffuse-exponent", type=float, default=None,
                   help=f"exponent p of the diffuse brush's weights w = (t'/max t')^p (default: the stroke file's, "
                        f"else {DIFFUSE_EXPONENT}; 1 is the paper's rule exactly)")
    p.add_argument("--env-height", type=int, default=512, help="lat-long env map height (width = 2 x height)")
    p.add_argument("--spp", type=int, default=256, help="samples per pixel in the exported Mitsuba scene")
    p.add_argument("--memory-budget", metavar="SIZE", default=None,
                   help="stop with an error before a solve or view build needs more memory than this: bytes with "
                        "a unit (3G, 512M) or a fraction of the machine's memory (0.5, 50%%); default "
                        "$IBRUSH_MEMORY_BUDGET or half the machine's memory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_solve)
