"""``ibrush export [SCENE | SOLVE_DIR] --out DIR``: one lighting for the tools it renders in.

Writes into ``DIR``:

* ``scene.blend`` (``--blender``): meshes, Principled BSDFs, camera, world = the env map in
  Blender's frame, sun discs as Sun lights (:mod:`ibrush.io.blender`; needs ``bpy``, ``make blender``);
* ``model.glb`` + ``env.exr`` (``--gltf``): the PRT radiance baked to vertex colours, unlit, and the
  env map in the standard equirectangular layout of glTF viewers (:mod:`ibrush.engine.bake`);
* ``mitsuba/`` (``--mitsuba``): ``scene.xml`` + meshes + env map (:mod:`ibrush.io.mitsuba_scene`).

Without a format option all three are written (Blender only where ``bpy`` is installed; otherwise a
warning says how to get it). ``SOLVE_DIR`` is an ``ibrush solve`` output folder: its
``report.json`` names the scene and camera and ``lighting.json`` holds the lighting. Otherwise the
lighting is ``--lighting`` (a preset or a lighting JSON; default the scene's preset). Everything is
assembled in a temporary folder and moved into place only when all of it succeeded.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path


def _from_solve_dir(folder: Path):
    from ..core.errors import IbrushError, read_user_json
    from ..geometry.camera import Camera
    from ..geometry.scene import load_scene
    from ..lighting.model import Lighting

    rep_path = folder / "report.json"
    rep = read_user_json(rep_path, "solve report")
    ref = rep.get("scene_file") if isinstance(rep, dict) else None
    if not isinstance(ref, str) or not ref:
        raise IbrushError("names no scene ('scene_file')", file=rep_path, field="scene_file")
    sc = load_scene(ref)
    if rep.get("mesh_hash") not in (None, sc.mesh_hash):
        raise IbrushError(f"was solved on another mesh than {ref} has now", file=rep_path, field="mesh_hash")
    cam = sc.camera
    if isinstance(rep.get("camera"), dict):
        try:
            cam = Camera.from_dict(rep["camera"])
        except (TypeError, ValueError) as exc:
            raise IbrushError(f"bad camera ({exc})", file=rep_path, field="camera") from None
    return sc, Lighting.load(folder / "lighting.json"), cam


def cmd_export(args):
    from ..core.errors import IbrushError
    from ..geometry.scene import load_scene
    from ..io import blender
    from ..lighting.model import load_lighting

    src = Path(args.scene)
    if src.is_dir() and (src / "report.json").exists() and (src / "lighting.json").exists():
        if args.lighting:
            raise IbrushError("a solve folder brings its own lighting; leave --lighting out", field="--lighting")
        sc, L, cam = _from_solve_dir(src)
    else:
        sc = load_scene(args.scene)
        L = load_lighting(args.lighting or sc.default_lighting)
        cam = sc.camera
    if not 2 <= args.env_height <= 8192:
        raise IbrushError("must be an integer in [2, 8192]", field="--env-height")
    if args.samples < 1:
        raise IbrushError("must be a positive integer", field="--samples")
    if args.bounces is not None and args.bounces < -1:
        raise IbrushError("must be -1 (Blender's default: full global illumination) or >= 0", field="--bounces")
    want = {k for k in ("blender", "gltf", "mitsuba") if getattr(args, k)}
    if not want:
        want = {"gltf", "mitsuba"}
        if blender.has_blender():
            want.add("blender")
        else:
            print("warning: Blender export skipped: " + blender._FIX, file=sys.stderr)
    elif "blender" in want:
        blender.blender_python()  # a clear error before anything is computed
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise IbrushError("exists and is not a folder", file=out, field="--out")
    bounces = None if args.bounces == -1 else args.bounces
    names = write_exports(sc, L, cam, out, want, env_height=args.env_height, spp=args.spp, samples=args.samples,
                          bounces=bounces, suns=not args.no_suns)
    print(f"wrote {', '.join(names)} to {out}")
    return 0


def write_exports(sc, L, cam, out: Path, want, *, env_height: int = 512, spp: int = 256, samples: int = 128,
                  bounces: int | None = 0, suns: bool = True, engine=None) -> list:
    """Write the formats of ``want`` (a subset of ``{"blender", "gltf", "mitsuba"}``) of scene ``sc``
    under lighting ``L`` seen from camera ``cam`` into folder ``out``, plus ``export.json``; all is
    assembled in a temporary sibling folder and moved into place only when every file was written.
    ``bounces`` None keeps Blender's default transport; ``engine`` (the scene's PRT engine, optional)
    bakes the glTF vertex colours without building another. Returns the names written into ``out``."""
    from ..engine import bake
    from ..io import blender
    from ..io.export import export_mitsuba

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent)).resolve()
    names, summary = [], {"scene": sc.name, "scene_file": sc.spec, "camera": cam.to_dict()}
    try:
        if "mitsuba" in want:
            export_mitsuba(sc, L, tmp / "mitsuba", camera=cam, env_height=env_height, spp=spp)
            names.append("mitsuba")
        if "gltf" in want:
            info = bake.export_gltf(sc, L, tmp, camera=cam, env_height=env_height, engine=engine)
            summary["gltf"] = {"glb": "model.glb", "env": "env.exr", "tonemap": info["tonemap"]}
            names += ["model.glb", "env.exr"]
        if "blender" in want:
            info = blender.export_blend(sc.with_camera(cam), L, tmp / "scene.blend", env_height=env_height,
                                        samples=samples, max_bounces=bounces, sun_lights=suns)
            summary["blender"] = {"suns": info["suns"], "notes": info["notes"], "max_bounces": bounces}
            for n in info["notes"]:
                print(f"note: {n}", file=sys.stderr)
            names.append("scene.blend")
        (tmp / "export.json").write_text(json.dumps(summary, indent=2, default=str))
        names.append("export.json")
        out.mkdir(parents=True, exist_ok=True)
        for name in names:
            dst = out / name
            if dst.is_dir() and not dst.is_symlink():
                shutil.rmtree(dst)
            os.replace(tmp / name, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return names


def register(sub):
    p = sub.add_parser("export", help="write the scene under a lighting for Blender (.blend), glTF viewers (.glb + "
                                      "env.exr) and Mitsuba (scene.xml)")
    p.add_argument("scene", help="scene (.toml, mesh, built-in name) or an 'ibrush solve' output folder")
    p.add_argument("--lighting", help="lighting preset or lighting JSON (default: the scene's preset)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--blender", action="store_true", help="write scene.blend (needs bpy: make blender)")
    p.add_argument("--gltf", action="store_true", help="write model.glb and env.exr")
    p.add_argument("--mitsuba", action="store_true", help="write mitsuba/scene.xml")
    p.add_argument("--env-height", type=int, default=512, help="env map height in pixels (width = 2 x height)")
    p.add_argument("--samples", type=int, default=128, help="Cycles samples stored in the .blend (default 128)")
    p.add_argument("--bounces", type=int, default=0,
                   help="Cycles max bounces stored in the .blend: 0 = direct light only, like the Mitsuba export "
                        "(default); -1 = Blender's default (full global illumination)")
    p.add_argument("--no-suns", action="store_true", help="keep sun discs in the world texture instead of Sun lights")
    p.add_argument("--spp", type=int, default=256, help="samples per pixel in the Mitsuba scene")
    p.set_defaults(func=cmd_export)
