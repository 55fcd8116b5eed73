"""Blender export: a ``.blend`` with the scene's meshes, one Principled BSDF per part matched to its
Mitsuba BSDF, the camera, the world set to the lighting's env map (orientation converted), and the
lighting's sun discs as Sun lights.

Frames and the equirectangular convention are :mod:`ibrush.io.equirect` (ibrush +Y up -> Blender +Z
up; the world texture is the *standard* equirectangular image Cycles expects, evaluated from the
lighting at Blender's pixel centres, so the map lights the model from the same side as in Mitsuba).

Blender's Python module (``bpy`` 4.5 LTS) needs numpy < 2 while ibrush pins numpy 2, so it lives in
its own virtual environment (``.venv-blender``, made by ``make blender``, which ``make test`` and
``make demo`` run). This module prepares everything in ibrush's process (geometry in Blender's
frame, material inputs, camera matrix, the world EXR) and runs :mod:`ibrush.io.blender_build` in
that interpreter. Where no ``bpy`` is found, :func:`blender_python` raises an :class:`IbrushError`
saying how to get it.

Materials: one node setup per part that renders as Mitsuba's BSDF (:mod:`ibrush.io.blender_materials`:
the diffuse part with Mitsuba's own albedo tables baked in, a dielectric lobe with the exact Fresnel, a
physical conductor with Mitsuba's RGB eta and k; docs/exports.md "Materials" has the recipe and the
measured agreement).
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..core.errors import IbrushError
from .blender_materials import conductor_f0, material_job, principled_inputs
from .equirect import BLENDER_FROM_IBRUSH, standard_latlong, to_blender
from .images import write_exr

ENV_VAR = "IBRUSH_BLENDER_PYTHON"
BPY_VERSION = "4.5.17"
REPO_VENV = Path(__file__).resolve().parents[2] / ".venv-blender" / "bin" / "python"
BUILD_SCRIPT = Path(__file__).resolve().with_name("blender_build.py")
_FIX = (f"the Blender export needs Blender as a Python module (bpy {BPY_VERSION}, which needs numpy < 2 and so "
        f"has its own virtual environment): run `make blender` (make test does), or set {ENV_VAR} to a "
        "Python 3.11 that has bpy")


def blender_python() -> str:
    """The interpreter that has ``bpy``: ``$IBRUSH_BLENDER_PYTHON``, the repository's ``.venv-blender``,
    or this interpreter if it has bpy. Raises :class:`IbrushError` (with the fix) if there is none."""
    explicit = os.environ.get(ENV_VAR)
    if explicit:
        if not Path(explicit).exists():
            raise IbrushError(f"{ENV_VAR}={explicit} does not exist; {_FIX}")
        return explicit
    if REPO_VENV.exists():
        return str(REPO_VENV)
    if importlib.util.find_spec("bpy") is not None:
        return sys.executable
    raise IbrushError(_FIX)


def has_blender() -> bool:
    try:
        blender_python()
        return True
    except IbrushError:
        return False


def _run(args, what, timeout=900):
    py = blender_python()
    try:
        r = subprocess.run([py, str(BUILD_SCRIPT), *map(str, args)], capture_output=True, text=True,
                           timeout=timeout)
    except subprocess.TimeoutExpired:
        raise IbrushError(f"Blender did not finish {what} within {timeout} s") from None
    if r.returncode != 0:
        if "No module named 'bpy'" in r.stderr:
            raise IbrushError(f"{py} has no bpy; {_FIX}")
        tail = " | ".join(line for line in r.stderr.strip().splitlines()[-3:])
        raise IbrushError(f"Blender failed while {what}: {tail}")
    return r


# --------------------------------------------------------------------------- camera and lights
def camera_job(camera, scale: float = 1.0) -> dict:
    """The Blender camera for an ibrush :class:`~ibrush.geometry.camera.Camera`: ``matrix_world`` (columns: right,
    up, back, location in Blender's frame), the field of view along ``fov_axis``, clip range."""
    left, up, fwd = camera.frame()
    M = np.eye(4)
    M[:3, 0] = to_blender(-left)
    M[:3, 1] = to_blender(up)
    M[:3, 2] = to_blender(-fwd)
    M[:3, 3] = to_blender(np.array(camera.origin))
    return {"matrix_world": M.tolist(), "sensor_fit": "VERTICAL" if camera.fov_axis == "y" else "HORIZONTAL",
            "angle": math.radians(camera.fov), "resolution": list(camera.resolution),
            "clip_start": max(1e-4, 1e-3 * scale), "clip_end": 1e4 * scale}


def sun_jobs(lighting) -> list[dict]:
    """Sun lights for the lighting's ``disc`` sharp lights: direction toward the light (Blender frame),
    angular diameter, colour and strength = irradiance on a surface facing it (``L pi sin^2 r``, W/m^2)."""
    out = []
    for i, s in enumerate(getattr(lighting, "sharp", [])):
        if s.kind != "disc":
            continue
        L = np.asarray(s.radiance, np.float64)
        peak = float(L.max())
        if peak <= 0:
            continue
        out.append({"name": s.name or f"sun_{i}", "direction": to_blender(s.direction).tolist(),
                    "angle": 2.0 * float(s.radius), "color": (L / peak).tolist(),
                    "strength": peak * math.pi * math.sin(s.radius) ** 2})
    return out


# --------------------------------------------------------------------------- export
def export_blend(scene, lighting, path, *, camera=None, env_height: int = 512, samples: int = 128,
                 max_bounces: int | None = 0, sun_lights: bool = True) -> dict:
    """Write ``path`` (a ``.blend``). ``max_bounces`` 0 (the default) is direct lighting only, the
    transport of the Mitsuba export and of the PRT engine; ``None`` keeps Blender's default (full
    global illumination). Returns a summary ``{"path", "suns", "notes"}``. Atomic: a failure leaves
    nothing at ``path``."""
    path = Path(path)
    if path.suffix.lower() != ".blend":
        raise IbrushError("must end in .blend", file=path, field="--blender")
    blender_python()  # fail before writing anything
    cam = camera or scene.camera
    suns = sun_jobs(lighting) if sun_lights else []
    world_light = lighting
    if suns:
        world_light = lighting.copy()
        world_light.sharp = [s for s in world_light.sharp if s.kind != "disc"]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent)).resolve()
    notes = []
    try:
        meshes = []
        for p in scene.parts:
            vs = slice(p.vertex_start, p.vertex_start + p.vertex_count)
            fs = slice(p.face_start, p.face_start + p.face_count)
            npz = tmp / f"part_{len(meshes)}.npz"
            np.savez(npz, vertices=to_blender(scene.vertices[vs]), faces=scene.faces[fs] - p.vertex_start,
                     normals=to_blender(scene.normals[vs]))
            inputs, n = material_job(p.bsdf, max_bounces)
            notes += [f"part '{p.name}': {x}" for x in n]
            meshes.append({"name": p.name, "npz": str(npz), "material": inputs})
        write_exr(tmp / "env.exr", standard_latlong(world_light, env_height))
        job = {"name": scene.name, "output": str(tmp / "scene.blend"), "meshes": meshes, "env": str(tmp / "env.exr"),
               "suns": suns, "camera": camera_job(cam, scene.bbox_diagonal()),
               "render": {"samples": int(samples), "max_bounces": max_bounces}}
        (tmp / "job.json").write_text(json.dumps(job))
        _run(["build", tmp / "job.json"], f"writing {path}")
        os.replace(tmp / "scene.blend", path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"path": str(path), "suns": len(suns), "notes": notes}


def render_blend(path, *, samples: int | None = None, transparent: bool = True) -> np.ndarray:
    """Render a ``.blend`` with Cycles on the CPU: linear RGBA ``(H, W, 4)`` float32, top row first.
    ``transparent``: no background (alpha = coverage by geometry); else the world is seen behind."""
    path = Path(path).resolve()
    tmp = Path(tempfile.mkdtemp(prefix=".render.")).resolve()
    try:
        out = tmp / "render.npy"
        _run(["render", path, out, int(samples or 0), int(bool(transparent))], f"rendering {path}")
        return np.load(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _inspect(mode: str, path, what: str):
    """What ``blender_build.py MODE PATH OUT.json`` writes about ``path``, read back."""
    path = Path(path).resolve()
    tmp = Path(tempfile.mkdtemp(prefix=f".{mode}.")).resolve()
    try:
        _run([mode, path, tmp / "out.json"], f"{what} {path}")
        return json.loads((tmp / "out.json").read_text())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def inspect_blend(path) -> dict:
    """What a ``.blend`` holds, read back by Blender: ``{"lights": [{"name", "type", "direction"
    (toward the light, Blender frame), "energy", "angle", "color"}], "world_images": [{"name", "size"}]}``."""
    return _inspect("inspect-blend", path, "reading")


def inspect_gltf(path) -> list[dict]:
    """Open a glTF with Blender's own importer: per mesh object ``name``, ``vertices``, ``attributes``,
    ``color_attributes``, ``unlit`` (per material), ``mean_color`` (of its first colour attribute)."""
    return _inspect("inspect-gltf", path, "importing")


__all__ = ["inspect_blend",
           "inspect_gltf", "BLENDER_FROM_IBRUSH", "blender_python", "has_blender", "principled_inputs", "conductor_f0", "material_job",
           "camera_job", "sun_jobs", "export_blend", "render_blend"]
