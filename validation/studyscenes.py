"""Scenes and lightings of a study file, their content descriptions, and the shared precomputation task.

A study names scenes (validation scenes, scene files, meshes, ``builtin:NAME``) and lightings
(``"scene"``, presets, lighting JSON, env maps); the functions here build them in whichever
process runs a task (cached per process) and describe their *content* for the store keys:
a scene by its mesh hash, BSDF dicts and camera, a lighting by its L-SRBF arrays. Two studies
that render the same thing share the store objects.

:func:`visibility_task` is the engine precomputation every cell of a scene and visibility
resolution needs: the Mitsuba visibility cast (``ibrush.engine.visibility``), stored as its bits and
the seconds it took.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from ibrush.core.cache import memoize
from ibrush.engine.visibility import Visibility, cache_key, compute_visibility
from ibrush.geometry.scene import load_scene
from ibrush.lighting.envmap import split_sharp
from ibrush.lighting.model import Lighting, preset

from .inputs import envmap_inputs
from .reference import read_envmap
from .scenes import SCENES, scene_lighting, small_scene
from .scenes import is_rough as small_is_rough
from .store import content_key
from .sunsky import sunsky_latlong

#: the studio map of the shared test data (studio_small_03, 1k); studies fall back to generated maps without it
HDR_MAP = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "envmaps" / "studio_small_03_1k.hdr"


def scene_spec(name: str, *, roughness=None, resolution=None) -> dict:
    return {"scene": name, "roughness": roughness, "resolution": list(resolution) if resolution else None}


@memoize(32)
def _scene(name: str, roughness, resolution):
    if name in SCENES:
        kw = {"resolution": resolution} if resolution else {}
        return small_scene(name, roughness=roughness, **kw)

    sc = load_scene(name)
    if roughness is not None and is_rough(name):
        for p in sc.parts:
            p.bsdf = _with_alpha(p.bsdf, roughness)
    if resolution:
        sc.camera = dataclasses.replace(sc.camera, resolution=tuple(resolution))
    return sc


def _with_alpha(bsdf: dict, alpha: float) -> dict:
    b = copy.deepcopy(bsdf)
    if "alpha" in b:
        b["alpha"] = float(alpha)
    if isinstance(b.get("bsdf"), dict):
        b["bsdf"] = _with_alpha(b["bsdf"], alpha)
    return b


def build_scene(spec: dict):
    """The scene of a :func:`scene_spec` (cached per process)."""
    res = tuple(spec["resolution"]) if spec.get("resolution") else None
    return _scene(spec["scene"], spec.get("roughness"), res)


@memoize(64)
def is_rough(name: str) -> bool:
    """Does the scene have a GGX material (so the roughness setting applies)?"""
    if name in SCENES:
        return small_is_rough(name)
    sc = _scene(name, None, None)

    def rough(b):
        return "alpha" in b or (isinstance(b.get("bsdf"), dict) and rough(b["bsdf"]))

    return any(rough(p.bsdf) for p in sc.parts)


def scene_description(sc) -> dict:
    """What a render of ``sc`` depends on (mesh content, BSDFs, camera)."""
    return {"mesh": sc.mesh_hash, "materials": [[p.name, p.bsdf] for p in sc.parts], "camera": sc.camera.to_dict()}


def build_lighting(spec: str, scene_name: str, count: int):
    """The lighting ``spec`` (``"scene"``, preset, JSON file, env map) on ``count`` L-SRBFs."""
    return _lighting(spec, scene_name, int(count))


@memoize(64)
def _lighting(spec, scene_name, count):
    if spec == "scene":
        if scene_name in SCENES:
            return scene_lighting(scene_name, count)
        return preset(_scene(scene_name, None, None).default_lighting, count)
    if spec.lower().endswith(".json"):
        return Lighting.load(spec)
    img = original_image(spec)
    if img is not None:  # an env map, imported as ibrush does: sharp regions split off, the rest on the L-SRBFs

        return envmap_inputs(img, count, name=Path(spec).stem).lighting
    return preset(spec, count)


def original_image(spec: str):
    """The env-map image ``(H, 2H, 3)`` of a lighting spec (an ``.exr``/``.hdr`` file or ``"sunsky"``),
    else None (cached per process)."""
    return _image(spec)


@memoize(8)
def _image(spec):
    if spec == "sunsky":
        return sunsky_latlong()
    if spec.lower().endswith((".exr", ".hdr")):
        return read_envmap(spec)
    return None


def split_info(spec: str) -> dict:
    """What the import keeps of an env-map lighting spec's map as sharp lights
    (:func:`ibrush.lighting.envmap.split_sharp`'s info: ``n_discs``, ``n_regions``,
    ``sharp_power_share``, ``lights`` ...; cached per process)."""
    return _split_info(spec)


@memoize(16)
def _split_info(spec):
    return split_sharp(original_image(spec))[2]


def split_images(spec: str) -> tuple:
    """``(image, remainder, taken)`` of an env-map lighting spec for pictures of the split: the
    original map and the smooth remainder the L-SRBFs fit, ``(H, W, 3)``, and ``(H, W)`` bool, the
    pixels the sharp lights took something from (a region's pixels, a disc's excess over its fill)."""
    img = original_image(spec)
    _, rem, _ = split_sharp(img)
    d = np.abs(np.asarray(img, np.float64) - rem).sum(-1)
    return img, rem, d > 1e-6 * max(float(np.asarray(img).sum(-1).max()), 1e-30)


def lighting_key(L) -> str:
    """Content key of a lighting: its L-SRBF arrays and its sharp lights (JSON, pixels included)."""
    sharp = [x.to_dict() for x in (getattr(L, "sharp", None) or [])]
    return content_key({"n": int(L.n), "sharp": json.dumps(sharp, sort_keys=True, default=str)},
                       L.centres, L.bandwidths, L.coeffs)


def visibility_key(sc, resolution: int) -> str:
    eps = 1e-4 * sc.bbox_diagonal()
    return content_key({"visibility": cache_key(sc, int(resolution), eps)})


def visibility_task(store, task) -> dict:
    """Cast the visibility of ``task.spec['scene']`` at ``task.spec['resolution']`` (no disk cache:
    the store is the cache, and the time is the cast's)."""
    sc = build_scene(task.spec["scene"])
    t0 = time.perf_counter()
    vis = compute_visibility(sc, int(task.spec["resolution"]), use_cache=False, progress=False)
    seconds = time.perf_counter() - t0
    store.put_npz("visibility", task.key, bits=vis.bits, resolution=np.array(vis.resolution), eps=np.array(vis.eps),
                  seconds=np.array(seconds))
    return {"cast_s": seconds}


def load_visibility(store, key, sc):
    """The :class:`ibrush.engine.visibility.Visibility` stored under ``key`` and its cast seconds."""
    z = store.get_npz("visibility", key)
    res, eps = int(z["resolution"]), float(z["eps"])
    return Visibility(z["bits"], res, eps, cache_key(sc, res, eps), float(z["seconds"]), True), float(z["seconds"])
