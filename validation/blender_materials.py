"""Cycles against Mitsuba, material by material: the table of docs/exports.md "Materials".

``python -m validation.blender_materials [--res 128] [--spp 128] [--mspp 128] [--scenes sphere,bunny]
[--lightings uniform,sun,sunside] [--materials diffuse,plastic,conductor,principled] [--out DIR]``

Each case exports the scene with ``ibrush.io.blender.export_blend`` (direct light only, the material jobs
of :mod:`ibrush.io.blender_materials`), renders it with Cycles (CPU) and renders the same scene with
Mitsuba ``direct`` (:func:`ibrush.io.mitsuba_scene.reference_dict`, box filter, the same camera), and
prints per channel the mean over the pixels fully on the object in both, ``Cycles / Mitsuba - 1`` (%),
plus the 90th percentile of ``|ratio - 1|`` over 8 x 8-pixel block means (lit blocks; it includes the
references' Monte Carlo noise). One JSON line per case (``--out``: also ``results.jsonl`` there).

Scenes: ``sphere`` (the built-in sphere), ``bunny`` (the watertight bunny scan of ``../shared/data``, or
``$IBRUSH_DATA``), ``teapot`` (the built-in teapot under the lighting solved from
``scenes/teapot.strokes.json``, only with ``--lightings solved``). Lightings: ``uniform`` (white
environment), ``sun`` (a 0.25 deg sun from the upper right front), ``sunside`` (the same sun from the side,
a little behind: grazing light), ``solved``. Materials: see :data:`MATERIALS`.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ibrush.cli import main as cli
from ibrush.geometry.camera import Camera
from ibrush.geometry.scene import load_scene
from ibrush.io import blender
from ibrush.io.mitsuba_scene import reference_dict, render
from ibrush.lighting.model import Lighting
from ibrush.lighting.sharp import SUN_RADIUS, SharpLight

ROOT = Path(__file__).resolve().parents[1]


def _rgb(*v):
    return {"type": "rgb", "value": list(v)}


MATERIALS = {
    "diffuse": {"type": "diffuse", "reflectance": _rgb(0.2, 0.4, 0.7)},
    "plastic": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3,
                "diffuse_reflectance": _rgb(0.12, 0.25, 0.6)},
    "plastic_beckmann": {"type": "roughplastic", "alpha": 0.2, "diffuse_reflectance": _rgb(0.5, 0.3, 0.2)},
    "conductor": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3, "material": "Au"},
    "principled": {"type": "principled", "base_color": _rgb(0.2, 0.4, 0.7), "roughness": 0.4},
    "principled_metal": {"type": "principled", "base_color": _rgb(0.9, 0.6, 0.3), "roughness": 0.3,
                         "metallic": 0.5},
}


def data_root() -> Path:
    return Path(os.environ.get("IBRUSH_DATA", ROOT.parent / "shared" / "data"))


def make_scene(name: str, res: int):
    if name == "sphere":
        sc = load_scene("builtin:sphere")
        return sc.with_camera(Camera(origin=(0.0, 0.4, 4.2), target=(0.0, 0.0, 0.0), fov=34, resolution=(res, res)))
    if name == "bunny":
        sc = load_scene(str(data_root() / "meshes" / "bunny_watertight.ply"))
        lo, hi = sc.vertices.min(0), sc.vertices.max(0)
        c, diag = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
        return sc.with_camera(Camera(origin=tuple(c + np.array([0.25, 0.35, 1.6]) * diag), target=tuple(c), fov=30,
                                     resolution=(res, res)))
    if name == "teapot":
        sc = load_scene("teapot")
        return sc.with_camera(Camera(**{**sc.camera.__dict__, "resolution": (res, res)}))
    raise SystemExit(f"unknown scene {name!r}")


def make_lighting(name: str, solved: Path | None = None) -> Lighting:
    if name == "uniform":
        return Lighting.uniform(162, (1.0, 1.0, 1.0))
    if name == "sun":
        return Lighting.uniform(162).with_sharp(SharpLight.disc((0.45, 0.65, 0.6), SUN_RADIUS, power=(3.0, 3.0, 3.0)))
    if name == "sunside":
        return Lighting.uniform(162).with_sharp(SharpLight.disc((1.0, 0.35, -0.25), SUN_RADIUS, power=(3.0, 3.0, 3.0)))
    if name == "solved":
        return Lighting.load(solved / "lighting.json")
    raise SystemExit(f"unknown lighting {name!r}")


def with_material(sc, bsdf):
    sc = copy.copy(sc)
    sc.parts = [copy.copy(p) for p in sc.parts]
    for p in sc.parts:
        p.bsdf = copy.deepcopy(bsdf)
    return sc


def compare(cy: np.ndarray, mi: np.ndarray) -> dict:
    """Cycles / Mitsuba - 1 (%) of the mean over the pixels fully on the object in both, per channel,
    and the 90th percentile of |ratio - 1| (%) of 8 x 8 block means (blocks fully on the object and lit)."""
    m = (cy[..., 3] > 0.999) & (mi[..., 3] > 0.999)
    mc, mm = cy[m, :3].mean(0), mi[m, :3].mean(0)
    h, w = (s // 8 * 8 for s in m.shape)

    def blocks(a):
        return a[:h, :w].reshape(h // 8, 8, w // 8, 8, *a.shape[2:]).mean((1, 3))

    full = blocks(m.astype(float)) > 0.999
    lc, lm = blocks(cy[..., :3].mean(2)), blocks(mi[..., :3].mean(2))
    lit = full & (lm > 0.05 * lm[full].max())
    p90 = float(np.percentile(np.abs(lc[lit] / lm[lit] - 1), 90) * 100) if lit.any() else float("nan")
    return {"err_pct": np.round((mc / mm - 1) * 100, 2).tolist(), "pixels": int(m.sum()), "block_p90_pct": round(p90, 2),
            "cycles_mean": mc.tolist(), "mitsuba_mean": mm.tolist()}


def run_case(scene: str, lighting: str, material: str, res: int, spp: int, mspp: int, solved=None) -> dict:
    sc = make_scene(scene, res)
    if material != "scene":
        sc = with_material(sc, MATERIALS[material])
    L = make_lighting(lighting, solved)
    t0 = time.perf_counter()
    mi = render(reference_dict(sc, L, integrator="direct", spp=mspp))
    t_mi = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="ibrush-blender-materials-") as tmp:
        t0 = time.perf_counter()
        info = blender.export_blend(sc, L, Path(tmp) / "case.blend", env_height=256)
        cy = blender.render_blend(Path(tmp) / "case.blend", samples=spp)
        t_cy = time.perf_counter() - t0
    return {"scene": scene, "lighting": lighting, "material": material, "res": res, "spp": spp, "mspp": mspp,
            **compare(cy, mi), "seconds_mitsuba": round(t_mi, 1), "seconds_cycles": round(t_cy, 1),
            "notes": info["notes"]}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--spp", type=int, default=128, help="Cycles samples per pixel")
    ap.add_argument("--mspp", type=int, default=128, help="Mitsuba samples per pixel")
    ap.add_argument("--scenes", default="sphere,bunny")
    ap.add_argument("--lightings", default="uniform,sun,sunside")
    ap.add_argument("--materials", default="diffuse,plastic,conductor,principled")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    solved = None
    if "solved" in a.lightings.split(","):   # the teapot's strokes, solved once
        solved = Path(tempfile.mkdtemp(prefix="ibrush-teapot-solve-")) / "solve"
        if cli(["solve", str(ROOT / "scenes" / "teapot.strokes.json"), "--out", str(solved)]) != 0:
            raise SystemExit("the teapot's strokes did not solve")
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
    for s in a.scenes.split(","):
        for li in a.lightings.split(","):
            for m in a.materials.split(","):
                rec = run_case(s, li, m, a.res, a.spp, a.mspp, solved)
                line = json.dumps(rec)
                print(line, flush=True)
                if a.out:
                    with open(a.out / "results.jsonl", "a") as fh:
                        fh.write(line + "\n")


if __name__ == "__main__":
    main()
