"""Stroke files: versioned JSON (format ``ibrush-strokes``, version 1) validated by the JSON Schema
``ibrush/schemas/strokes.schema.json`` (``jsonschema``, draft 2020-12), holding the scene's
``mesh_hash`` (a file of another mesh is refused). Every bad input raises
:class:`~ibrush.core.errors.IbrushError` naming the stroke and the field.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..core.cache import memoize
from ..core.cache import atomic_write
from ..core.errors import IbrushError, read_user_json
from ..core.tonemap import ToneMap
from ..geometry.camera import Camera
from ..lighting.model import Lighting
from ..lighting.sharp import SharpLight
from .painting import check_vertex_ids, from_screen, from_world_points, recover_on_mesh, recovery_warning
from .record import DEFAULT_RADIUS_PX, Stroke
from .surface import surface_index

FORMAT = "ibrush-strokes"
VERSION = 1
SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "strokes.schema.json"


@memoize(1)
def schema() -> dict:
    """The stroke-file JSON Schema (draft 2020-12)."""
    return json.loads(SCHEMA_PATH.read_text())


def _path_str(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _find_nonfinite(obj, path=()):
    if isinstance(obj, float) and not math.isfinite(obj):
        return path, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            r = _find_nonfinite(v, path + (k,))
            if r:
                return r
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            r = _find_nonfinite(v, path + (i,))
            if r:
                return r
    return None


def _stroke_label(d, path) -> str:
    if len(path) >= 2 and path[0] == "strokes" and isinstance(path[1], int):
        strokes = d.get("strokes") if isinstance(d, dict) else None
        sid = None
        if isinstance(strokes, list) and path[1] < len(strokes) and isinstance(strokes[path[1]], dict):
            sid = strokes[path[1]].get("id")
        return f"stroke '{sid}' (#{path[1]})" if sid is not None else f"stroke #{path[1]}"
    return "stroke file"


def validate_dict(d, file=None) -> None:
    """Check a stroke-file dict against the format, version and JSON Schema; raises
    :class:`IbrushError` naming the stroke and the field."""
    import jsonschema

    if not isinstance(d, dict):
        raise IbrushError("a stroke file must be a JSON object", file=file)
    if d.get("format") != FORMAT:
        raise IbrushError(f"not an ibrush stroke file (expected format '{FORMAT}', got {d.get('format')!r})",
                          file=file, field="format")
    if d.get("version") != VERSION:
        raise IbrushError(f"unknown stroke-file version {d.get('version')!r} (this ibrush reads version {VERSION})",
                          file=file, field="version")
    bad = _find_nonfinite(d)
    if bad:
        path, val = bad
        raise IbrushError(f"{_stroke_label(d, path)}: {val!r} is not a finite number", file=file,
                          field=_path_str(path))
    validator = jsonschema.Draft202012Validator(schema())
    errors = sorted(validator.iter_errors(d), key=lambda e: (len(e.absolute_path), list(map(str, e.absolute_path))))
    if errors:
        e = max(errors, key=lambda e: len(e.absolute_path))  # the most specific
        path = tuple(e.absolute_path)
        raise IbrushError(f"{_stroke_label(d, path)}: {e.message}", file=file, field=_path_str(path) or "(root)")


def strokes_to_dict(strokes, scene, *, tonemap=None, solver=None) -> dict:
    """The stroke-file dict of ``strokes`` painted on ``scene``; ``solver`` (``{"count",
    "diffuse_exponent", "base": {"centres", "bandwidths"}}``, see the schema) records the settings
    they were solved with."""
    d = {"format": FORMAT, "version": VERSION,
         "scene": {"name": scene.name, "mesh_hash": scene.mesh_hash, "n_vertices": scene.n_vertices},
         "strokes": [s.to_dict() for s in strokes]}
    if tonemap is not None:
        d["tonemap"] = tonemap.to_dict()
    if solver is not None:
        d["solver"] = solver
    return d


def strokes_from_dict(d, scene, file=None) -> tuple[list[Stroke], dict]:
    """Validate and build the strokes of a stroke-file dict for ``scene``.

    Returns ``(strokes, meta)`` with ``meta = {"tonemap": ToneMap | None, "scene": {...}, "solver":
    {"count", "diffuse_exponent", "base": Lighting (lobes only) | None} | None}``.
    Raises :class:`IbrushError` for a malformed file, an unknown version, vertex ids outside the
    mesh, non-finite or negative colours, and strokes of another mesh (``mesh_hash`` mismatch) that
    cannot be placed on this one: a file saved on an earlier preparation of the same mesh opens with
    its strokes re-covered from their points and cameras (:func:`~ibrush.strokes.painting.recover_on_mesh`)
    and one warning in ``meta["warnings"]`` (``meta["moves"]``: how far each re-covered stroke moved).
    """
    validate_dict(d, file)
    sd = d["scene"]
    other = sd["mesh_hash"] != scene.mesh_hash  # re-covered from the points (recover_on_mesh), or refused
    out, seen, moved = [], set(), []
    for i, s in enumerate(d["strokes"]):
        sid = str(s["id"])
        label = f"strokes[{i}]"
        if sid in seen:
            raise IbrushError(f"stroke '{sid}' (#{i}): duplicate stroke id", file=file, field=f"{label}.id")
        seen.add(sid)
        try:
            cam = Camera.from_dict(s["camera"]) if "camera" in s else scene.camera
        except (TypeError, ValueError) as exc:
            raise IbrushError(f"stroke '{sid}' (#{i}): bad camera ({exc})", file=file, field=f"{label}.camera") from None
        common = dict(color=s["color"], brush=s.get("brush", "diffuse"), id=sid, enabled=s.get("enabled", True))
        if other and "vertices" in s and "points" not in s:
            raise IbrushError(_other_mesh(sd, scene) + f": stroke '{sid}' (#{i}) has no points to place it on this "
                              "mesh by", file=file, field="scene.mesh_hash")
        try:
            if "vertices" in s and other:  # the ids are another mesh's: placed by the points below
                st = Stroke(sid, np.zeros(0, np.int64), np.zeros(0), s["color"], common["brush"], cam,
                            np.asarray(s["points"], np.float64), s.get("radius", surface_index(scene).mean_edge),
                            s.get("radius_units", "world"), common["enabled"], None, s.get("screen"))
                moved.append(len(out))
            elif "vertices" in s:
                check_vertex_ids(scene, np.asarray(s["vertices"], np.int64), sid, file, f"{label}.vertices")
                w = s.get("weights")
                if w is not None and len(w) != len(s["vertices"]):
                    raise IbrushError(f"stroke '{sid}' (#{i}): {len(w)} weights for {len(s['vertices'])} vertices",
                                      file=file, field=f"{label}.weights")
                ids = np.asarray(s["vertices"], np.int64)
                pts = np.asarray(s["points"], np.float64) if "points" in s else scene.vertices[ids].astype(np.float64)
                faces = s.get("faces")
                if faces is not None:
                    faces = np.asarray(faces, np.int64)
                    if len(faces) != len(pts) or ((faces < -1) | (faces >= len(scene.faces))).any():
                        raise IbrushError(f"stroke '{sid}' (#{i}): faces must be one triangle id (or -1) per point, "
                                          f"below {len(scene.faces)}", file=file, field=f"{label}.faces")
                st = Stroke(sid, ids, np.ones(len(ids)) if w is None else w, s["color"], common["brush"], cam, pts,
                            s.get("radius", surface_index(scene).mean_edge), s.get("radius_units", "world"),
                            common["enabled"], faces, s.get("screen"))
            elif "points" in s:
                st = from_world_points(scene, s["points"], camera=cam, radius=s.get("radius"),
                                       radius_units=s.get("radius_units", "world"), **common)
            else:
                st = from_screen(scene, cam, s["screen"], radius=s.get("radius", DEFAULT_RADIUS_PX),
                                 radius_units=s.get("radius_units", "pixels"), **common)
        except IbrushError as exc:
            raw = exc.message
            for pre in (f"{exc.file}: " if exc.file else None, f"field '{exc.field}': " if exc.field else None):
                if pre and raw.startswith(pre):
                    raw = raw[len(pre):]
            head = f"stroke '{sid}': "
            raw = raw[len(head):] if raw.startswith(head) else raw
            fld = exc.field if (exc.field or "").startswith("strokes[") else f"{label}.{exc.field or 'id'}"
            raise IbrushError(f"stroke '{sid}' (#{i}): {raw}", file=file, field=fld) from None
        out.append(st)
    warnings = []
    if other:
        try:
            placed, moves = recover_on_mesh(scene, [out[i] for i in moved], what="stroke file")
        except IbrushError as exc:
            raise IbrushError(f"{_other_mesh(sd, scene)}: {exc.message}", file=file, field="scene.mesh_hash") from None
        for i, st in zip(moved, placed):
            out[i] = st
        warnings.append(recovery_warning(scene, placed, moves, "stroke file"))
    tm = None
    if "tonemap" in d:
        try:
            tm = ToneMap.from_dict(d["tonemap"])
        except (TypeError, ValueError) as exc:
            raise IbrushError(f"bad tone-map settings ({exc})", file=file, field="tonemap") from None
    solver = None
    if "solver" in d:
        sv = d["solver"]
        base = None
        if "base" in sv:
            c = np.asarray(sv["base"]["centres"], np.float64)
            b = np.asarray(sv["base"]["bandwidths"], np.float64)
            if len(c) != len(b) or not np.isfinite(c).all() or not np.isfinite(b).all() \
                    or np.abs(np.linalg.norm(c, axis=1) - 1).max() > 1e-6:
                raise IbrushError("the base grid needs one unit centre per bandwidth", file=file, field="solver.base")

            base = Lighting(c, b, np.zeros((len(c), 3)), name="base", n_base=len(c))
        fixed = [SharpLight.from_dict(x, file, f"solver.fixed[{i}]") for i, x in enumerate(sv.get("fixed", []))]
        solver = {"count": sv.get("count"), "diffuse_exponent": sv.get("diffuse_exponent"), "base": base,
                  "solver": sv.get("solver"), "fixed": fixed}
    return out, {"tonemap": tm, "scene": dict(sd), "solver": solver, "warnings": warnings, "moves": moves if other else []}


def _other_mesh(sd, scene) -> str:
    return (f"the strokes belong to another scene or mesh (file: '{sd.get('name', '?')}' mesh_hash "
            f"{sd['mesh_hash'][:12]}..., scene '{scene.name}' has {scene.mesh_hash[:12]}...)")


def load_strokes(path, scene) -> tuple[list[Stroke], dict]:
    """Read a stroke file for ``scene`` (see :func:`strokes_from_dict`)."""
    path = Path(path)
    return strokes_from_dict(read_user_json(path, "stroke"), scene, file=path)


def save_strokes(path, strokes, scene, *, tonemap=None) -> None:
    """Write a stroke file (atomically). Where the scene knows how it was loaded (``scene.spec``), the
    file records it as ``scene.file`` (relative to the stroke file), so ``ibrush solve STROKES.json``
    finds the scene by itself."""
    d = strokes_to_dict(strokes, scene, tonemap=tonemap)
    spec = getattr(scene, "spec", "")
    if spec:
        d["scene"]["file"] = spec if spec.startswith("builtin:") else os.path.relpath(
            spec, Path(path).resolve().parent)
    atomic_write(path, json.dumps(d, indent=1))
