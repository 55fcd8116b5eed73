"""CHECKS.toml: the list of validation cases ``ibrush check`` runs, read and fully resolved.

A file holds optional ``[defaults]`` and one ``[[case]]`` table per case::

    [defaults]                      # any case key but name/scene/lighting/bounds; cases override
    spp = 512                       # samples per pixel of each of the two reference renders
    seeds = [1, 2]                  # their sampler seeds (the difference is the reference noise)
    max_side = 256                  # longest image side (the camera's resolution, scaled down)

    [[case]]
    name = "statue"                 # letters, digits, - _ . (the case's output folder); default: from scene
    scene = "scenes/statue.toml"    # a scene file, a mesh file, a scene name, builtin:NAME or validation:NAME
    lighting = "sky"                # preset, lighting .json, env map .exr/.hdr, or a session (default: the scene's)
    resolution = [128, 128]         # instead of max_side
    vertex_spp = 0                  # per-vertex reference spp (default: spp when a vertex bound is given, else 0)
    stroke_spp = 512                # spp of the stroke colors of a session (default: spp)
    [case.prt]                      # PRT settings (default: the scene's / the engine's)
    t_srbfs = 642                   # 162 | 642 | 2562
    l_srbfs = 162                   # L-SRBFs a preset or env map is projected on: 162 | 642 | 2562
    projection = "least_squares"    # | "independent" | "direct"
    transfer_resolution = 8         # 4 | 8 | 16 | 32
    visibility_resolution = 32      # 8 | 16 | 32
    [case.bounds]                   # validation.bounds: at least one
    rel_rmse = "6%"
    shadow_ratio = "10%"

Relative paths are relative to the CHECKS.toml's folder. ``validation:NAME`` names one of the
small validation scenes of ibrush's own CI (:mod:`validation.scenes`: 2.5-3.5k vertices,
128 x 128), lit by default as there (:func:`validation.scenes.scene_lighting`).

:func:`load_checks` checks everything (fields, scenes, lightings, sessions, bounds) before
anything is rendered or written; bad input raises :class:`~ibrush.core.errors.IbrushError` naming the
file and the field (cases counted from 1: ``case[2].bounds.rel_rmse``).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from ibrush.core.errors import IbrushError, read_user_toml
from ibrush.engine.transfer import PROJECTIONS
from ibrush.geometry.camera import Camera
from ibrush.geometry.scene import load_scene
from ibrush.lighting.model import preset_names

from .bounds import Bound, parse_bounds
from .inputs import Inputs, resolve
from .report import GROUND_PARTS
from .scenes import SCENES, scene_lighting, small_scene
from .sunsky import parse_spec

T_SRBFS = (162, 642, 2562)
TRANSFER_RESOLUTIONS = (4, 8, 16, 32)
VISIBILITY_RESOLUTIONS = (8, 16, 32)
PRT_KEYS = ("t_srbfs", "l_srbfs", "projection", "transfer_resolution", "visibility_resolution")
RUN_KEYS = ("spp", "seeds", "max_side", "resolution", "vertex_spp", "stroke_spp", "prt")
CASE_KEYS = ("name", "description", "scene", "lighting", "bounds") + RUN_KEYS
DEFAULTS = {"spp": 512, "seeds": [1, 2], "max_side": 256}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass
class Case:
    """One resolved case: the scene, lighting inputs (:class:`validation.inputs.Inputs`), camera
    and settings it runs with, and its bounds."""

    name: str
    scene_spec: str
    lighting_spec: str | None
    scene: object
    inputs: object
    camera: object
    spp: int
    seeds: tuple
    vertex_spp: int
    stroke_spp: int
    prt: dict
    bounds: list[Bound]
    description: str = ""
    index: int = 0
    settings: dict = field(default_factory=dict)


def _int(v, f, file, *, choices=None, minimum=1):
    if isinstance(v, bool) or not isinstance(v, int):
        raise IbrushError(f"must be an integer, got {v!r}", file=file, field=f)
    if choices and v not in choices:
        raise IbrushError(f"must be one of {', '.join(map(str, choices))}, got {v}", file=file, field=f)
    if v < minimum:
        raise IbrushError(f"must be at least {minimum}, got {v}", file=file, field=f)
    return v


def _settings(d: dict, prefix: str, file, allowed) -> dict:
    for k in d:
        if k not in allowed:
            raise IbrushError(f"unknown key (known: {', '.join(allowed)})", file=file, field=f"{prefix}{k}")
    out = {}
    if "spp" in d:
        out["spp"] = _int(d["spp"], f"{prefix}spp", file)
    if "seeds" in d:
        s = d["seeds"]
        if (not isinstance(s, list) or len(s) != 2 or any(isinstance(x, bool) or not isinstance(x, int) for x in s)
                or s[0] == s[1] or min(s) < 0):
            raise IbrushError(f"must be two different non-negative integers, got {s!r}", file=file,
                              field=f"{prefix}seeds")
        out["seeds"] = list(s)
    if "max_side" in d:
        out["max_side"] = _int(d["max_side"], f"{prefix}max_side", file, minimum=8)
    if "resolution" in d:
        r = d["resolution"]
        if not isinstance(r, list) or len(r) != 2:
            raise IbrushError(f"must be [width, height], got {r!r}", file=file, field=f"{prefix}resolution")
        out["resolution"] = [_int(x, f"{prefix}resolution", file, minimum=8) for x in r]
    for k in ("vertex_spp", "stroke_spp"):
        if k in d:
            out[k] = _int(d[k], f"{prefix}{k}", file, minimum=0 if k == "vertex_spp" else 1)
    if "prt" in d:
        p = d["prt"]
        if not isinstance(p, dict):
            raise IbrushError("must be a table", file=file, field=f"{prefix}prt")
        out["prt"] = _prt(p, f"{prefix}prt.", file)
    return out


def _prt(p: dict, prefix: str, file) -> dict:
    for k in p:
        if k not in PRT_KEYS:
            raise IbrushError(f"unknown PRT setting (known: {', '.join(PRT_KEYS)})", file=file, field=f"{prefix}{k}")
    out = {}
    for k, choices in (("t_srbfs", T_SRBFS), ("l_srbfs", T_SRBFS), ("transfer_resolution", TRANSFER_RESOLUTIONS),
                       ("visibility_resolution", VISIBILITY_RESOLUTIONS)):
        if k in p:
            out[k] = _int(p[k], f"{prefix}{k}", file, choices=choices)
    if "projection" in p:
        if p["projection"] not in PROJECTIONS:
            raise IbrushError(f"must be one of {', '.join(PROJECTIONS)}, got {p['projection']!r}", file=file,
                              field=f"{prefix}projection")
        out["projection"] = p["projection"]
    return out


def _local(spec: str, base: Path) -> str:
    """``spec`` resolved against the CHECKS.toml folder when it names a file there."""
    if ":" in spec.split("/")[0] and not Path(spec).exists():
        return spec
    p = Path(spec).expanduser()
    if not p.is_absolute() and (base / p).exists():
        return str(base / p)
    return str(p) if p.is_absolute() or p.exists() else spec


def resolve_scene(spec: str, file=None, f="scene", cache: dict | None = None):
    """The scene of a spec: what :func:`ibrush.geometry.scene.load_scene` takes, or ``validation:NAME``."""
    cache = {} if cache is None else cache
    if spec in cache:
        return cache[spec]
    if spec.startswith("validation:"):
        name = spec.split(":", 1)[1]
        if name not in SCENES:
            raise IbrushError(f"no validation scene {name!r} (known: {', '.join(sorted(SCENES))})", file=file, field=f)
        sc = small_scene(name)
    else:
        p = Path(spec)
        if p.suffix and not spec.startswith("builtin:") and not p.exists():
            raise IbrushError(f"no such scene or mesh file: {spec}", file=file, field=f)
        sc = load_scene(spec)
    cache[spec] = sc
    return sc


def resolve_lighting(sc, scene_spec: str, spec, count: int | None = 162, file=None, f="lighting"):
    """The :class:`validation.inputs.Inputs` of a lighting spec (the validation scenes' own by default;
    ``count``: as :func:`validation.inputs.resolve`'s)."""
    if spec is None and scene_spec.startswith("validation:"):
        name = scene_spec.split(":", 1)[1]
        L = scene_lighting(name, count or 162)
        return Inputs(L, f"validation:{name}", "preset")
    if spec is not None:
        if spec not in preset_names() and not Path(spec).exists() and parse_spec(spec) is None:
            raise IbrushError(f"no such lighting preset, lighting file, env map or session: {spec} (presets: "
                              f"{', '.join(preset_names())})", file=file, field=f)
    return resolve(sc, spec, count)


def _camera(sc, inputs, settings):
    cam = inputs.camera or sc.camera
    if "resolution" in settings:
        res = tuple(settings["resolution"])
    else:
        s = min(1.0, settings["max_side"] / max(cam.width, cam.height))
        res = max(8, int(round(cam.width * s))), max(8, int(round(cam.height * s)))
    return Camera(**{**cam.__dict__, "resolution": res})


def load_checks(path) -> list[Case]:
    """Read, check and resolve a CHECKS.toml (module docstring). Raises IbrushError."""
    path = Path(path)
    if path.is_dir():
        raise IbrushError("is a folder, not a CHECKS.toml file", file=path)
    d = read_user_toml(path, "checks")
    for k in d:
        if k not in ("defaults", "case"):
            raise IbrushError("unknown top-level key (known: defaults, case)", file=path, field=k)
    dflt = d.get("defaults", {})
    if not isinstance(dflt, dict):
        raise IbrushError("must be a table", file=path, field="defaults")
    defaults = {**DEFAULTS, **_settings(dflt, "defaults.", path, RUN_KEYS)}
    cases = d.get("case")
    if not isinstance(cases, list) or not cases or not all(isinstance(c, dict) for c in cases):
        raise IbrushError("give at least one [[case]] table", file=path, field="case")
    base = path.resolve().parent
    scenes: dict = {}
    out: list[Case] = []
    names: set = set()
    for i, c in enumerate(cases, 1):
        pre = f"case[{i}]."
        own = _settings({k: v for k, v in c.items() if k in RUN_KEYS or k not in CASE_KEYS}, pre, path, CASE_KEYS)
        st = {**defaults, **own, "prt": {**defaults.get("prt", {}), **own.get("prt", {})}}
        scene_spec = c.get("scene")
        if not isinstance(scene_spec, str) or not scene_spec.strip():
            raise IbrushError("every case needs scene = \"...\" (a scene file, a mesh, a scene name, builtin:NAME or "
                              "validation:NAME)", file=path, field=f"{pre}scene")
        name = c.get("name", re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(scene_spec.split(":")[-1]).stem) or f"case{i}")
        if not isinstance(name, str) or not _NAME.match(name):
            raise IbrushError(f"must be letters, digits, '-', '_' or '.' (it names the case's folder), got {name!r}",
                              file=path, field=f"{pre}name")
        if name in names:
            raise IbrushError(f"two cases are named {name!r}: give each a unique name", file=path, field=f"{pre}name")
        names.add(name)
        desc = c.get("description", "")
        if not isinstance(desc, str):
            raise IbrushError("must be a string", file=path, field=f"{pre}description")
        light = c.get("lighting")
        if light is not None and (not isinstance(light, str) or not light.strip()):
            raise IbrushError("must be a preset name or a path", file=path, field=f"{pre}lighting")
        bounds = parse_bounds(c.get("bounds"), file=path, prefix=f"{pre}bounds")
        scene_spec = _local(scene_spec, base)
        light = _local(light, base) if light is not None else None
        sc = resolve_scene(scene_spec, path, f"{pre}scene", scenes)
        if any(b.name == "shadow_ratio" for b in bounds):
            parts = [p.name for p in sc.parts]
            if len(parts) < 2 or not any(p in GROUND_PARTS for p in parts):
                raise IbrushError(f"a shadow_ratio bound needs a ground part named {' / '.join(GROUND_PARTS)} "
                                  f"(this scene's parts: {', '.join(parts)})", file=path, field=f"{pre}bounds.shadow_ratio")
        inputs = resolve_lighting(sc, scene_spec, light, st["prt"].get("l_srbfs", 162), path, f"{pre}lighting")
        if any(b.name == "stroke_delta_e" for b in bounds) and not inputs.strokes:
            raise IbrushError("a stroke_delta_e bound needs a session with strokes as the lighting", file=path,
                              field=f"{pre}bounds.stroke_delta_e")
        vspp = st.get("vertex_spp", st["spp"] if any(b.needs_vertices() for b in bounds) else 0)
        if vspp == 0 and any(b.needs_vertices() for b in bounds):
            raise IbrushError("a vertex bound needs vertex_spp > 0", file=path, field=f"{pre}vertex_spp")
        out.append(Case(name=name, scene_spec=scene_spec, lighting_spec=light, scene=sc, inputs=inputs,
                        camera=_camera(sc, inputs, st), spp=st["spp"], seeds=tuple(st["seeds"]), vertex_spp=vspp,
                        stroke_spp=st.get("stroke_spp", st["spp"]), prt=st["prt"], bounds=bounds, description=desc,
                        index=i, settings=st))
    return out
