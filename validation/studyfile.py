"""Study files: what an accuracy or recovery study sweeps, as TOML.

.. code-block:: toml

    [study]
    kind = "accuracy"                  # or "recovery"
    name = "built-in accuracy sweep"
    scenes = ["statue", "teapot"]      # validation scenes (validation/scenes.py) or scene specs:
                                       # scene TOML / mesh paths (relative to this file), builtin:NAME
    lightings = ["scene"]              # "scene" (the scene's own), presets, lighting JSON, env maps
                                       # (.exr/.hdr, fitted to the L-SRBFs); { file = "x.hdr",
                                       # if_present = true } is skipped where the file is missing
    lighting_cases = ["sunsky"]        # accuracy: env maps (or "sunsky") at the default settings,
                                       # imported with their sharp lights, also against the original map;
                                       # { folder = "maps/", if_present = true }: every map in a folder
    seeds = [[1, 2]]                   # accuracy: one row per pair of reference seeds
    spp = 1024                         # per reference render (two per seed pair)
    vertex_spp = 512                   # accuracy: per-vertex reference
    resolution = [128, 128]            # optional: overrides the scenes' cameras

    [settings]                         # accuracy only
    mode = "one_at_a_time"             # or "grid" (every combination)
    defaults = { t_srbfs = 642, projection = "least_squares", visibility_resolution = 32,
                 transfer_resolution = 8, l_srbfs = 162, roughness = 0.3 }
    [settings.sweep]
    t_srbfs = [162, 642, 2562]

    [recovery]                         # recovery only
    n = [5, 20, 100]                   # strokes per solve
    repeats = [0, 1, 2]                # stroke-site draws (their random seeds)
    solved_spp = 256
    stroke_spp = 512
    l_srbfs = 162

    [bounds]                           # bounds of interest: a row over one is flagged
    rel_rmse = 0.10                    # any metric column of the study's CSV, for every scene
    [bounds.statue]                    # per scene, overriding
    rel_rmse = 0.06

:func:`load_study` validates everything and raises :class:`~ibrush.core.errors.IbrushError` with
the file and field (``error: FILE: field 'X': what is wrong``); nothing is rendered before the
whole file has been checked.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ibrush.core.errors import IbrushError, read_user_toml
from ibrush.geometry.scene import SCENES_DIR
from ibrush.lighting.model import PRESETS

from .scenes import SCENES

KINDS = ("accuracy", "recovery")
DEFAULTS = {"t_srbfs": 642, "projection": "least_squares", "visibility_resolution": 32, "transfer_resolution": 8,
            "l_srbfs": 162, "roughness": 0.3}
_CHOICES = {"projection": ("independent", "least_squares", "direct")}
_POSITIVE_INT = ("t_srbfs", "visibility_resolution", "transfer_resolution", "l_srbfs")
STUDIES = Path(__file__).resolve().parent / "studies"


@dataclass(frozen=True)
class LightingSpec:
    """One lighting of a study: ``"scene"``, a preset name, or a file (absolute path)."""

    spec: str
    label: str


@dataclass
class Study:
    """A validated study file (module docstring). ``settings`` is the list of
    ``(parameter, value, settings dict)`` cells per scene, in file order (``parameter`` is
    ``"default"`` for the defaults, ``"grid"`` for grid cells)."""

    kind: str
    name: str
    scenes: list
    lightings: list
    seeds: list
    spp: int
    vertex_spp: int = 512
    resolution: tuple | None = None
    mode: str = "one_at_a_time"
    defaults: dict = field(default_factory=lambda: dict(DEFAULTS))
    sweep: dict = field(default_factory=dict)
    ns: tuple = (5, 20, 100)
    repeats: tuple = (0, 1, 2)
    solved_spp: int = 256
    stroke_spp: int = 512
    l_srbfs: int = 162
    bounds: dict = field(default_factory=dict)  # {"*": {metric: max}, scene: {metric: max}}
    file: str = ""
    #: accuracy: env maps run at the default settings, imported as ibrush does (sharp lights split off),
    #: also compared with Mitsuba under the original map (rows with parameter "lighting")
    lighting_cases: list = field(default_factory=list)

    def settings(self, scene_is_rough: bool = True) -> list:
        """``(parameter, value, settings)`` cells of one scene (roughness is swept only on rough scenes)."""
        sweep = {p: v for p, v in self.sweep.items() if p != "roughness" or scene_is_rough}
        if self.mode == "grid":
            names = list(sweep)
            out = []
            for combo in itertools.product(*(sweep[p] for p in names)):
                st = {**self.defaults, **dict(zip(names, combo))}
                changed = [f"{p}={v}" for p, v in zip(names, combo) if v != self.defaults[p]]
                out.append(("grid", ",".join(changed) if changed else "defaults", st)
                           if changed else ("default", "", st))
            return out
        out = [("default", "", dict(self.defaults))] if (self.sweep or not self.lighting_cases) else []
        for p, values in sweep.items():
            for v in values:
                if v != self.defaults[p]:
                    out.append((p, v, {**self.defaults, p: v}))
        return out

    def bound(self, scene: str) -> dict:
        return {**self.bounds.get("*", {}), **self.bounds.get(scene, {})}


def _err(msg, file, fld):
    return IbrushError(msg, file=file, field=fld)


def _int(v, file, fld, *, minimum=1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise _err(f"expected an integer >= {minimum}, got {v!r}", file, fld)
    return v


def _list(v, file, fld, *, nonempty=True) -> list:
    if not isinstance(v, list) or (nonempty and not v):
        raise _err(f"expected a non-empty list, got {v!r}", file, fld)
    return v


def _setting(p, v, file, fld):
    if p in _POSITIVE_INT:
        return _int(v, file, fld)
    if p in _CHOICES:
        if v not in _CHOICES[p]:
            raise _err(f"expected one of {', '.join(_CHOICES[p])}, got {v!r}", file, fld)
        return v
    if p == "roughness":
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= 1:
            raise _err(f"expected a GGX alpha in (0, 1], got {v!r}", file, fld)
        return float(v)
    raise _err(f"unknown setting (known: {', '.join(DEFAULTS)})", file, fld)


def _scene(v, base: Path, file, fld) -> str:
    if not isinstance(v, str) or not v:
        raise _err(f"expected a scene name or path, got {v!r}", file, fld)
    if v in SCENES or v.startswith("builtin:"):
        return v
    p = Path(v) if Path(v).is_absolute() else base / v
    if p.exists():
        return str(p.resolve())

    if (SCENES_DIR / f"{v}.toml").exists():
        return str((SCENES_DIR / f"{v}.toml").resolve())
    raise _err(f"'{v}' is neither a validation scene ({', '.join(sorted(SCENES))}), builtin:NAME, "
               "nor an existing scene or mesh file", file, fld)


def _lighting(v, base: Path, file, fld) -> LightingSpec | None:
    if_present, name = False, None
    if isinstance(v, dict):
        unknown = set(v) - {"file", "if_present", "name"}
        if unknown or "file" not in v:
            raise _err("a lighting table takes 'file' and optionally 'if_present' and 'name'", file, fld)
        if_present = bool(v.get("if_present", False))
        name = v.get("name")
        v = v["file"]
    if not isinstance(v, str) or not v:
        raise _err(f"expected a lighting (\"scene\", a preset, \"sunsky\", a lighting JSON or an env map), got {v!r}",
                   file, fld)
    if v == "scene":
        return LightingSpec("scene", "scene")
    if v in PRESETS or v in ("constant", "sunsky"):
        return LightingSpec(v, name or v)
    p = Path(v) if Path(v).is_absolute() else base / v
    if not p.exists():
        if if_present:
            return None
        raise _err(f"'{v}' is not a lighting preset ({', '.join(sorted(PRESETS))}), \"sunsky\", nor an existing "
                   "file", file, fld)
    if p.suffix.lower() not in (".json", ".exr", ".hdr"):
        raise _err(f"'{v}': a lighting file is .json (ibrush lighting), .exr or .hdr (env map)", file, fld)
    return LightingSpec(str(p.resolve()), name or p.stem)


def _cases(v, base: Path, file, fld) -> list:
    """The lighting cases of one ``lighting_cases`` entry: a lighting (:func:`_lighting`), or
    ``{ folder = "maps/", if_present = true }``: every .exr / .hdr map in that folder, sorted by name
    (a catalogue of maps; none where an ``if_present`` folder is missing)."""
    if not (isinstance(v, dict) and "folder" in v):
        return [_lighting(v, base, file, fld)]
    if set(v) - {"folder", "if_present"} or not isinstance(v["folder"], str):
        raise _err("a folder of lighting cases takes 'folder' (a path) and optionally 'if_present'", file, fld)
    p = Path(v["folder"]) if Path(v["folder"]).is_absolute() else base / v["folder"]
    if not p.is_dir():
        if v.get("if_present", False):
            return []
        raise _err(f"'{v['folder']}' is not a folder", file, fld)
    maps = sorted(q for q in p.iterdir() if q.suffix.lower() in (".exr", ".hdr"))
    if not maps:
        raise _err(f"'{v['folder']}' holds no .exr or .hdr map", file, fld)
    return [LightingSpec(str(q.resolve()), q.stem) for q in maps]


def parse_study(d: dict, file: str = "<study>", base: Path | None = None) -> Study:
    """A :class:`Study` from the parsed TOML ``d`` (paths relative to ``base``)."""
    base = Path(base) if base is not None else Path.cwd()
    unknown = set(d) - {"study", "settings", "recovery", "bounds"}
    if unknown:
        raise _err(f"unknown table (known: study, settings, recovery, bounds)", file, sorted(unknown)[0])
    s = d.get("study")
    if not isinstance(s, dict):
        raise _err("missing [study] table", file, "study")
    known = {"kind", "name", "scenes", "lightings", "lighting_cases", "seeds", "spp", "vertex_spp", "resolution"}
    for k in s:
        if k not in known:
            raise _err(f"unknown field (known: {', '.join(sorted(known))})", file, f"study.{k}")
    kind = s.get("kind", "accuracy")
    if kind not in KINDS:
        raise _err(f"expected one of {', '.join(KINDS)}, got {kind!r}", file, "study.kind")
    scenes = [_scene(v, base, file, f"study.scenes[{i}]")
              for i, v in enumerate(_list(s.get("scenes"), file, "study.scenes"))]
    lights = [_lighting(v, base, file, f"study.lightings[{i}]")
              for i, v in enumerate(_list(s.get("lightings", ["scene"]), file, "study.lightings"))]
    lights = [x for x in lights if x is not None]
    cases = [c for i, v in enumerate(_list(s.get("lighting_cases", []), file, "study.lighting_cases", nonempty=False))
             for c in _cases(v, base, file, f"study.lighting_cases[{i}]")]
    for i, c in enumerate(cases):
        if c is not None and (c.spec == "scene" or c.spec.lower().endswith(".json") or c.spec in _presets()):
            raise _err("a lighting case is an env map (.exr/.hdr) or \"sunsky\"", file, f"study.lighting_cases[{i}]")
    cases = [c for c in cases if c is not None]
    if not lights:
        raise _err("no lighting left (every entry was if_present and missing)", file, "study.lightings")
    seeds = _list(s.get("seeds", [[1, 2]] if kind == "accuracy" else [[1, 2]]), file, "study.seeds")
    for i, pair in enumerate(seeds):
        if (not isinstance(pair, list) or len(pair) != 2 or any(isinstance(x, bool) or not isinstance(x, int)
                                                                for x in pair) or pair[0] == pair[1]):
            raise _err(f"expected a pair of two different integer seeds, got {pair!r}", file, f"study.seeds[{i}]")
    spp = _int(s.get("spp", 1024), file, "study.spp")
    vspp = _int(s.get("vertex_spp", 512), file, "study.vertex_spp", minimum=0)
    res = s.get("resolution")
    if res is not None:
        if not isinstance(res, list) or len(res) != 2:
            raise _err(f"expected [width, height], got {res!r}", file, "study.resolution")
        res = tuple(_int(x, file, f"study.resolution[{i}]") for i, x in enumerate(res))
    st = Study(kind=kind, name=str(s.get("name", Path(file).stem)), scenes=scenes, lightings=lights,
               seeds=[tuple(p) for p in seeds], spp=spp, vertex_spp=vspp, resolution=res, file=str(file),
               lighting_cases=cases)
    # ----------------------------------------------------------------- settings
    sets = d.get("settings", {})
    if not isinstance(sets, dict):
        raise _err("expected a table", file, "settings")
    for k in sets:
        if k not in ("mode", "defaults", "sweep"):
            raise _err("unknown field (known: mode, defaults, sweep)", file, f"settings.{k}")
    st.mode = sets.get("mode", "one_at_a_time")
    if st.mode not in ("one_at_a_time", "grid"):
        raise _err(f"expected one_at_a_time or grid, got {st.mode!r}", file, "settings.mode")
    for p, v in sets.get("defaults", {}).items():
        st.defaults[p] = _setting(p, v, file, f"settings.defaults.{p}")
    sweep = sets.get("sweep", {})
    if not isinstance(sweep, dict):
        raise _err("expected a table of lists", file, "settings.sweep")
    for p, values in sweep.items():
        if p not in DEFAULTS:
            raise _err(f"unknown setting (known: {', '.join(DEFAULTS)})", file, f"settings.sweep.{p}")
        _list(values, file, f"settings.sweep.{p}")
        st.sweep[p] = [_setting(p, v, file, f"settings.sweep.{p}[{i}]") for i, v in enumerate(values)]
    for _, _, cell in st.settings():
        if cell["visibility_resolution"] % cell["transfer_resolution"]:
            raise _err(f"transfer resolution {cell['transfer_resolution']} must divide visibility resolution "
                       f"{cell['visibility_resolution']} (a cell of the sweep has both)", file, "settings")
    # ----------------------------------------------------------------- recovery
    rec = d.get("recovery", {})
    if not isinstance(rec, dict):
        raise _err("expected a table", file, "recovery")
    for k in rec:
        if k not in ("n", "repeats", "solved_spp", "stroke_spp", "l_srbfs"):
            raise _err("unknown field (known: n, repeats, solved_spp, stroke_spp, l_srbfs)", file, f"recovery.{k}")
    if "n" in rec:
        st.ns = tuple(sorted(_int(v, file, f"recovery.n[{i}]") for i, v in enumerate(_list(rec["n"], file, "recovery.n"))))
    if "repeats" in rec:
        st.repeats = tuple(_int(v, file, f"recovery.repeats[{i}]", minimum=0)
                           for i, v in enumerate(_list(rec["repeats"], file, "recovery.repeats")))
    for k in ("solved_spp", "stroke_spp", "l_srbfs"):
        if k in rec:
            setattr(st, k, _int(rec[k], file, f"recovery.{k}"))
    # ----------------------------------------------------------------- bounds
    b = d.get("bounds", {})
    if not isinstance(b, dict):
        raise _err("expected a table", file, "bounds")
    bounds: dict = {"*": {}}
    for k, v in b.items():
        if isinstance(v, dict):
            bounds[k] = {m: _bound(x, file, f"bounds.{k}.{m}") for m, x in v.items()}
        else:
            bounds["*"][k] = _bound(v, file, f"bounds.{k}")
    st.bounds = bounds
    return st


def _presets():
    return set(PRESETS) | {"constant"}


def _bound(v, file, fld) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
        raise _err(f"expected a non-negative number, got {v!r}", file, fld)
    return float(v)


def load_study(path) -> Study:
    """Read and validate a study file (module docstring)."""
    path = Path(path)
    d = read_user_toml(path, "study")
    return parse_study(d, file=str(path), base=path.resolve().parent)


def builtin(kind: str = "accuracy") -> Path:
    """The study file of the built-in sweep (``validation/studies/{accuracy,recovery}.toml``)."""
    return STUDIES / f"{kind}.toml"


def bounds_status(row: dict, bounds: dict) -> str:
    """``""`` (no bound), ``"ok"`` or ``"over: rel_rmse 0.0712 > 0.06; ..."``."""
    if not bounds:
        return ""
    over = []
    for m, b in sorted(bounds.items()):
        try:
            v = float(row.get(m))
        except (TypeError, ValueError):
            continue
        if np.isfinite(v) and v > b:
            over.append(f"{m} {v:.4g} > {b:g}")
    return "ok" if not over else "over: " + "; ".join(over)
