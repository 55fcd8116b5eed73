"""Scenes: a prepared mesh (one or more named parts), their Mitsuba BSDFs, a camera.

A scene comes from a TOML file (see ``scenes/*.toml`` and ``docs/scene-format.md``), from a bare
mesh file (OBJ, PLY, GLB, STL via trimesh; default material, framing camera, default lighting)
or from a built-in name (``builtin:teapot``). Everything is converted to the world frame
(+Y up, scene units after ``scale``) here; nothing downstream knows the file's up axis.

A scene file holds either one ``[mesh]`` (a file or a built-in, with an up axis and a scale) or
several ``[[parts]]``, each a mesh file or a built-in with its own material and transform
(``up``, ``scale``, ``rotate``, ``translate``; see :func:`part_transform`), plus optionally a
``[ground]`` plane put under the bounding box of everything else, at its lowest point.

Arrays on :class:`Scene`: ``vertices (n, 3)`` float32, ``faces (m, 3)`` int32, ``normals (n, 3)``
float32 unit area-weighted vertex normals, ``vertex_part (n,)`` int32 index into ``parts``.
Parts never share vertices (each is prepared on its own), so every vertex has one material.
"""
from __future__ import annotations

import copy
import importlib.metadata
import logging
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import IbrushError, read_user_toml
from ..core.store import cached_arrays, content_key, derived_store, file_key
from ..materials.bsdf import validate_bsdf
from . import builtin
from . import mesh as meshmod
from .camera import Camera
from .facecount import check_face_count, check_parsed
from .raycast import first_hits

log = logging.getLogger(__name__)

MESH_SUFFIXES = {".obj", ".ply", ".glb", ".gltf", ".stl", ".off"}
#: formats whose geometry is all in the one file (a .gltf may name .bin buffers beside it): their parts are kept
#: in the content store by the file's bytes
SELF_CONTAINED = {".obj", ".ply", ".glb", ".stl", ".off"}
#: the version of a parsed mesh file in the content store (part of its key)
MESH_FILE_FORMAT = 1
DEFAULT_MATERIAL = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.7, 0.7]}}
DEFAULT_LIGHTING = "warm_key_cool_fill"
SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"

#: built-in scenes made of several named parts: name -> list of (part name, builtin mesh, params)
COMPOSITES = {
    "statue_on_plane": [("statue", "statue", {}), ("plane", "plane", {"size": 4.0, "resolution": 48})],
    "sphere_above_plane": [("sphere", "sphere", {"subdivisions": 4, "radius": 0.5, "center": (0.0, 1.5, 0.0)}),
                           ("plane", "plane", {"size": 8.0, "resolution": 64})],
}


@dataclass
class Part:
    name: str
    vertex_start: int
    vertex_count: int
    face_start: int
    face_count: int
    bsdf: dict


@dataclass
class Scene:
    name: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    vertex_part: np.ndarray
    parts: list[Part]
    camera: Camera
    source: str = ""
    background: str | None = None
    default_lighting: str = DEFAULT_LIGHTING
    settings: dict = field(default_factory=dict)
    report: list[str] = field(default_factory=list)
    #: how to load this scene again: the resolved path of its scene or mesh file, or ``builtin:NAME``
    #: (set by :func:`load_scene`; written into stroke files as ``scene.file``)
    spec: str = ""

    @property
    def n_vertices(self) -> int:
        return int(len(self.vertices))

    @property
    def mesh_hash(self) -> str:
        """Content hash of positions, faces and part layout (keys caches, stroke and session files)."""
        return meshmod.mesh_hash(self.vertices, self.faces, [(p.name, p.vertex_count) for p in self.parts])

    def bbox_diagonal(self) -> float:
        return float(np.linalg.norm(self.vertices.max(0) - self.vertices.min(0)))

    def with_camera(self, camera: Camera) -> "Scene":
        s = copy.copy(self)
        s.camera = camera
        return s


# --------------------------------------------------------------------------- loading
def _load_mesh_file(path: Path, field_name: str, scene_file=None):
    """Mesh file -> list of (part name, vertices, faces) in the file's own frame.

    Errors name the scene file (when the mesh comes from one), the field, and the mesh path."""
    where = scene_file or path
    if not path.exists():
        raise IbrushError(f"mesh file {path} does not exist", file=where, field=field_name)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise IbrushError(f"unsupported mesh format '{path.suffix}' (use one of {sorted(MESH_SUFFIXES)})",
                          file=where, field=field_name)
    check_face_count(path, file=where, field=field_name)  # before any parsing
    if path.suffix.lower() in SELF_CONTAINED:  # parsed once per file content (an ASCII scan: ~1 s -> ~20 ms)
        key = content_key({"mesh-file": MESH_FILE_FORMAT, "suffix": path.suffix.lower(),
                           "trimesh": importlib.metadata.version("trimesh")}, file_key(path).encode())
        arrays, meta, _ = cached_arrays("mesh-file", key, lambda: _mesh_file_entry(path, where, field_name))
        return [(name, arrays[f"v{i}"], arrays[f"f{i}"]) for i, name in enumerate(meta["names"])]
    return _read_mesh_file(path, where, field_name)


def _mesh_file_entry(path, where, field_name):
    """A mesh file's parts as a content-store entry: arrays ``v<i>``, ``f<i>`` and ``{"names": [...]}``."""
    parts = _read_mesh_file(path, where, field_name)
    arrays = {k: a for i, (_, v, f) in enumerate(parts) for k, a in ((f"v{i}", v), (f"f{i}", f))}
    return arrays, {"names": [name for name, _, _ in parts]}


def _read_mesh_file(path, where, field_name):
    """Parse a mesh file with trimesh, uncached: ``[(part name, vertices (n, 3) float64, faces (m, 3) int64)]``."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=False, force=None)
    except Exception as exc:  # trimesh raises many types on corrupt files
        raise IbrushError(f"could not read the mesh {path} ({type(exc).__name__}: {exc})", file=where,
                          field=field_name) from None
    parts = []
    if isinstance(loaded, trimesh.Scene):  # one part per geometry, scene-graph transforms applied
        for i, g in enumerate(loaded.dump(concatenate=False)):
            if isinstance(g, trimesh.Trimesh) and len(g.faces):
                parts.append((str(g.metadata.get("name", i)), np.asarray(g.vertices, np.float64),
                              np.asarray(g.faces, np.int64)))
    elif isinstance(loaded, trimesh.Trimesh):
        parts = [("mesh", np.asarray(loaded.vertices, np.float64), np.asarray(loaded.faces, np.int64))]
    if not parts or sum(len(f) for _, _, f in parts) == 0:
        raise IbrushError(f"the mesh {path} is empty (no triangles)", file=where, field=field_name)
    return parts


def _builtin_parts(name: str, params: dict, field_name: str, file):
    try:
        if name in COMPOSITES and not params:
            return [(pn, *builtin.make_builtin(bn, **bp)) for pn, bn, bp in COMPOSITES[name]]
        return [(name, *builtin.make_builtin(name, **params))]
    except (ValueError, TypeError) as exc:
        raise IbrushError(str(exc), file=file, field=field_name) from None


_UP = {
    "y": np.eye(3),
    "z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),   # (x, y, z) -> (x, z, -y)
    "x": np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]]),   # (x, y, z) -> (y, -x, z)
}


def _as_vec(value, n, file, field_name):
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise IbrushError(f"must be a list of {n} numbers, got {value!r}", file=file, field=field_name) from None
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise IbrushError(f"must be a list of {n} finite numbers, got {value!r}", file=file, field=field_name)
    return arr


def _parse_camera(d: dict, file, vertices) -> Camera:
    known = {"origin", "target", "up", "fov", "fov_axis", "resolution"}
    for k in d:
        if k not in known:
            raise IbrushError(f"unknown camera field (known: {sorted(known)})", file=file, field=f"camera.{k}")
    kw = {}
    if "resolution" in d:
        r = d["resolution"]
        if (not isinstance(r, (list, tuple)) or len(r) != 2 or not all(isinstance(x, int) for x in r)
                or not all(8 <= x <= 8192 for x in r)):
            raise IbrushError(f"must be [width, height], integers in [8, 8192], got {r!r}", file=file,
                              field="camera.resolution")
        kw["resolution"] = tuple(r)
    auto = Camera.framing(vertices, resolution=kw.get("resolution", (512, 512)))
    for k in ("origin", "target", "up"):
        if k in d:
            kw[k] = tuple(_as_vec(d[k], 3, file, f"camera.{k}"))
    if "fov" in d:
        fov = d["fov"]
        if not isinstance(fov, (int, float)) or not 1.0 <= float(fov) <= 170.0:
            raise IbrushError(f"must be a number of degrees in [1, 170], got {fov!r}", file=file, field="camera.fov")
        kw["fov"] = float(fov)
    if "fov_axis" in d:
        if d["fov_axis"] not in ("x", "y"):
            raise IbrushError("must be 'x' or 'y'", file=file, field="camera.fov_axis")
        kw["fov_axis"] = d["fov_axis"]
    if "origin" in kw or "target" in kw:
        kw.setdefault("origin", auto.origin)
        kw.setdefault("target", auto.target)
    cam = Camera(**{**auto.__dict__, **kw})
    o, t, u = np.array(cam.origin), np.array(cam.target), np.array(cam.up)
    if np.linalg.norm(t - o) < 1e-9:
        raise IbrushError("camera origin and target coincide", file=file, field="camera.target")
    if np.linalg.norm(np.cross(t - o, u)) < 1e-9 * np.linalg.norm(t - o) * max(np.linalg.norm(u), 1e-30):
        raise IbrushError("camera up is parallel to the viewing direction (or zero)", file=file, field="camera.up")
    return cam


#: the version of a camera-check entry in the content store (part of its key)
CAMERA_CHECK_FORMAT = 1


def check_camera(scene: Scene, file=None) -> None:
    """Raise :class:`IbrushError` if the camera looks away from the mesh or sits inside it.

    The inside test casts rays through Mitsuba; a camera that passed it on the same mesh before is recorded in
    the content store (``camera-check/<key>.json``, keyed by the mesh and the camera), so a warm start neither
    casts them again nor starts Mitsuba for them (issue 26)."""
    cam = scene.camera
    key = content_key({"camera-check": CAMERA_CHECK_FORMAT, "mesh": scene.mesh_hash, "camera": cam.to_dict()})
    try:
        passed = derived_store().exists("camera-check", key, "json")
    except Exception:  # noqa: BLE001 - an unreadable cache folder: check as without one
        passed = False
    if not passed:
        _check_camera_inside(scene, file)
        try:
            derived_store().put_json("camera-check", key, {"inside": False})
        except Exception as exc:  # noqa: BLE001 - a read-only or full cache folder: the check still holds
            log.warning("could not keep the camera check in the cache folder (%s)", exc)
    col, row, z = cam.project(scene.vertices)
    visible = (z > 0) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
    if not visible.any():
        raise IbrushError("the camera looks away from the mesh: no vertex is in its field of view",
                          file=file, field="camera")


def _check_camera_inside(scene: Scene, file=None) -> None:
    """The inside test of :func:`check_camera`: rays from the origin in 26 directions; inside if (nearly) all
    hit back faces."""
    cam = scene.camera
    dirs = np.array([(x, y, z_) for x in (-1, 0, 1) for y in (-1, 0, 1) for z_ in (-1, 0, 1) if (x, y, z_) != (0, 0, 0)],
                    np.float64)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.repeat(np.array(cam.origin)[None], len(dirs), 0)
    t, prim = first_hits(scene, origins, dirs)
    hit = np.isfinite(t)
    if hit.sum() >= 24:
        f = scene.faces[prim[hit]]
        v = scene.vertices
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        back = np.einsum("ij,ij->i", fn, dirs[hit]) > 0
        if back.mean() > 0.9:
            raise IbrushError("the camera is inside the mesh (rays from it hit back faces)", file=file,
                              field="camera.origin")


def _validate_settings(d: dict, file) -> dict:
    known = {"visibility_resolution": int, "transfer_resolution": int, "t_srbfs": int, "l_srbfs": int,
             "projection": str}
    out = {}
    for k, v in d.items():
        if k not in known:
            raise IbrushError(f"unknown setting (known: {sorted(known)})", file=file, field=f"precompute.{k}")
        if not isinstance(v, known[k]) or isinstance(v, bool):
            raise IbrushError(f"must be of type {known[k].__name__}", file=file, field=f"precompute.{k}")
        out[k] = v
    return out


def build_scene(*, name, raw_parts, up="y", scale=1.0, materials=None, camera=None, source="", background=None,
                default_lighting=DEFAULT_LIGHTING, target_vertices=None, settings=None, file=None,
                frame_exclude=(), part_targets=None) -> Scene:
    """Assemble a :class:`Scene` from raw ``(part name, vertices, faces)`` triples.

    ``target_vertices`` decimates the whole mesh (shared out by vertex count), ``part_targets``
    ``{part name: vertices}`` single parts; ``frame_exclude``: part names left out of the automatic
    camera framing (the ground plane)."""
    R, _ = part_transform(up=_check_up(up, file, "mesh.up"), scale=_check_scale(scale, file, "mesh.scale"))
    materials = materials or {}
    part_targets = part_targets or {}
    verts, faces, vpart, parts, report = [], [], [], [], []
    nv = nf = 0
    total_in = sum(len(v) for _, v, _ in raw_parts)
    check_parsed(sum(len(f) for _, _, f in raw_parts), name, file=file)  # every part together, before the work
    for idx, (pname, v, f) in enumerate(raw_parts):
        v = np.asarray(v, np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise IbrushError("the mesh has no vertices", file=file, field="mesh")
        if not np.isfinite(v).all():
            bad = int((~np.isfinite(v)).any(axis=1).sum())
            raise IbrushError(f"{bad} vertex positions are NaN or infinite (part '{pname}')", file=file, field="mesh")
        tv = None
        if pname in part_targets:
            tv = part_targets[pname]
        elif target_vertices:
            tv = max(4, int(round(target_vertices * len(v) / total_in)))
        try:
            v2, f2, rep = meshmod.prepare_once(v @ R.T, f, target_vertices=tv)
        except ValueError as exc:
            raise IbrushError(f"{exc} (part '{pname}')", file=file, field="mesh") from None
        report.append(f"part '{pname}': " + "; ".join(rep.lines()))
        bsdf = materials.get(pname, materials.get("default", DEFAULT_MATERIAL))
        field_name = f"materials.{pname}" if pname in materials else "materials.default"
        validate_bsdf(bsdf, file=file, field=field_name)
        parts.append(Part(pname, nv, len(v2), nf, len(f2), copy.deepcopy(bsdf)))
        verts.append(v2)
        faces.append(f2 + nv)
        vpart.append(np.full(len(v2), idx, np.int32))
        nv += len(v2)
        nf += len(f2)
    unknown = set(materials) - {p.name for p in parts} - {"default"}
    if unknown:
        raise IbrushError(f"no mesh part named {sorted(unknown)} (parts: {[p.name for p in parts]})", file=file,
                          field=f"materials.{sorted(unknown)[0]}")
    V = np.concatenate(verts)
    F = np.concatenate(faces)
    N = meshmod.vertex_normals(V, F)
    cam_dict = camera if isinstance(camera, dict) else {}
    framed = np.isin(np.concatenate(vpart), [i for i, p in enumerate(parts) if p.name not in frame_exclude])
    cam = camera if isinstance(camera, Camera) else _parse_camera(cam_dict, file, V[framed] if framed.any() else V)
    scene = Scene(name=name, vertices=V.astype(np.float32), faces=F.astype(np.int32), normals=N.astype(np.float32),
                  vertex_part=np.concatenate(vpart), parts=parts, camera=cam, source=source, background=background,
                  default_lighting=default_lighting, settings=dict(settings or {}), report=report)
    check_camera(scene, file=file)
    return scene


def load_scene_file(path) -> Scene:
    """Load a TOML scene file. Raises :class:`IbrushError` naming the file and field."""
    path = Path(path)
    d = read_user_toml(path, "scene")
    known = {"name", "mesh", "parts", "ground", "materials", "camera", "background", "lighting", "precompute"}
    for k in d:
        if k not in known:
            raise IbrushError(f"unknown top-level field (known: {sorted(known)})", file=path, field=k)
    if "mesh" in d and "parts" in d:
        raise IbrushError("give either one [mesh] table or [[parts]] tables, not both", file=path, field="parts")
    part_tv = {}
    if "parts" in d:
        raw, source, part_tv, part_mats = _parse_parts(d["parts"], path)
        tv, up, scale = None, "y", 1.0
    else:
        raw, source, tv, up, scale = _parse_mesh_table(d.get("mesh"), path)
        part_mats = {}
    mats = d.get("materials", {})
    if not isinstance(mats, dict) or not all(isinstance(v, dict) for v in mats.values()):
        raise IbrushError("must be a table of Mitsuba BSDF tables, e.g. [materials.default]", file=path,
                          field="materials")
    mats = dict(mats)
    for pname, bsdf in part_mats.items():
        if pname in mats:
            raise IbrushError(f"part '{pname}' has both its own 'material' and a [materials.{pname}] table",
                              file=path, field=f"materials.{pname}")
        mats[pname] = bsdf
    exclude = ()
    if "ground" in d:
        if up != "y" or scale != 1.0:  # the ground is placed in the world frame: convert [mesh] first
            A, _ = part_transform(up=_check_up(up, path, "mesh.up"), scale=_check_scale(scale, path, "mesh.scale"))
            raw = [(n, np.asarray(v, np.float64) @ A.T, f) for n, v, f in raw]
            up, scale = "y", 1.0
        graw, gmat = _ground_part(d["ground"], raw, path)
        if graw[0] in {n for n, _, _ in raw}:
            raise IbrushError(f"a part is already named '{graw[0]}'; give the ground another 'name'", file=path,
                              field="ground.name")
        if gmat is not None:
            if graw[0] in mats:
                raise IbrushError(f"the ground has both its own 'material' and a [materials.{graw[0]}] table",
                                  file=path, field="ground.material")
            mats[graw[0]] = gmat
        raw = raw + [graw]
        exclude = (graw[0],)
    cam = d.get("camera", {})
    if not isinstance(cam, dict):
        raise IbrushError("must be a table", file=path, field="camera")
    bg = d.get("background")
    if bg is not None:
        bgp = (path.parent / str(bg)).resolve()
        if not bgp.exists():
            raise IbrushError("background image does not exist", file=path, field="background")
        bg = str(bgp)
    lighting = d.get("lighting", {})
    preset = lighting.get("preset", DEFAULT_LIGHTING) if isinstance(lighting, dict) else DEFAULT_LIGHTING
    settings = _validate_settings(d.get("precompute", {}), path)
    return build_scene(name=str(d.get("name", path.stem)), raw_parts=raw, up=up, scale=scale, materials=mats,
                       camera=cam, source=source, background=bg, default_lighting=preset, target_vertices=tv,
                       settings=settings, file=path, frame_exclude=exclude, part_targets=part_tv)


def _parse_mesh_table(m, path):
    """The single ``[mesh]`` table -> ``(raw parts, source, target_vertices, up, scale)``."""
    if not isinstance(m, dict):
        raise IbrushError("a [mesh] table with 'file' or 'builtin' (or [[parts]] tables) is required", file=path,
                          field="mesh")
    mesh_known = {"file", "builtin", "params", "up", "scale", "target_vertices"}
    for k in m:
        if k not in mesh_known:
            raise IbrushError(f"unknown mesh field (known: {sorted(mesh_known)})", file=path, field=f"mesh.{k}")
    if ("file" in m) == ("builtin" in m):
        raise IbrushError("give exactly one of 'file' and 'builtin'", file=path, field="mesh")
    if "file" in m:
        mesh_path = (path.parent / str(m["file"])).resolve()
        raw = _load_mesh_file(mesh_path, "mesh.file", scene_file=path)
        source = str(mesh_path)
    else:
        params = m.get("params", {})
        if not isinstance(params, dict):
            raise IbrushError("must be a table", file=path, field="mesh.params")
        raw = _builtin_parts(str(m["builtin"]), params, "mesh.builtin", path)
        source = f"builtin:{m['builtin']}"
    tv = _check_target_vertices(m.get("target_vertices"), path, "mesh.target_vertices")
    return raw, source, tv, m.get("up", "y"), m.get("scale", 1.0)


def _check_target_vertices(tv, path, field_name):
    if tv is not None and (not isinstance(tv, int) or isinstance(tv, bool) or tv < 4):
        raise IbrushError("must be an integer >= 4", file=path, field=field_name)
    return tv


def _check_up(up, path, field_name):
    if up not in _UP:
        raise IbrushError(f"must be 'x', 'y' or 'z', got {up!r}", file=path, field=field_name)
    return up


def _check_scale(scale, path, field_name):
    """A positive number, or a list of 3 positive numbers (per axis) -> float or (3,) array."""
    if isinstance(scale, (list, tuple)):
        arr = _as_vec(scale, 3, path, field_name)
        if (arr <= 0).any():
            raise IbrushError(f"must be positive numbers, got {scale!r}", file=path, field=field_name)
        return arr
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not np.isfinite(scale) or scale <= 0:
        raise IbrushError(f"must be a positive number (or a list of 3), got {scale!r}", file=path, field=field_name)
    return float(scale)


def part_transform(*, up="y", scale=1.0, rotate=(0.0, 0.0, 0.0), translate=(0.0, 0.0, 0.0)):
    """The affine map ``x -> A x + t`` (``A (3, 3)``, ``t (3,)``) that a part's fields describe.

    In this order: the file's ``up`` axis is turned to +Y (as for ``[mesh]``), then the part is
    scaled (a number, or one per world axis), rotated by ``rotate = [rx, ry, rz]`` degrees about the
    fixed world X, then Y, then Z axes (scipy's extrinsic ``"xyz"`` Euler angles; positive = counter-
    clockwise looking down the axis), and finally moved by ``translate`` (scene units). No rotation is the identity
    itself, without scipy (its ``Rotation`` gives exactly ``np.eye(3)`` there; the import is ~0.15 s of a warm
    start's scene read)."""
    S = np.diag(np.broadcast_to(np.asarray(scale, np.float64), (3,)))
    rot = np.asarray(rotate, np.float64)
    if not rot.any():
        R = np.eye(3)
    else:
        from scipy.spatial.transform import Rotation

        R = Rotation.from_euler("xyz", rot, degrees=True).as_matrix()
    return R @ S @ _UP[up], np.asarray(translate, np.float64)


_PART_KNOWN = {"name", "file", "builtin", "params", "up", "scale", "rotate", "translate", "material",
               "target_vertices"}
_NAME_OK = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")


def _check_name(name, path, field_name):
    if not isinstance(name, str) or not name or not set(name) <= _NAME_OK:
        raise IbrushError(f"must be a non-empty name of letters, digits, '_' or '-', got {name!r}", file=path,
                          field=field_name)
    return name


def _parse_parts(parts, path):
    """``[[parts]]`` -> ``(raw parts in the world frame, source, {part: target vertices}, {part: bsdf})``.

    A part whose file holds several geometries (a GLB) becomes several scene parts named
    ``<part>_<geometry>``, all with the part's material."""
    if not isinstance(parts, list) or not parts or not all(isinstance(p, dict) for p in parts):
        raise IbrushError("must be one or more [[parts]] tables", file=path, field="parts")
    raw, sources, mats, names, targets = [], [], {}, set(), {}
    for i, p in enumerate(parts):
        where = f"parts[{i}]"
        for k in p:
            if k not in _PART_KNOWN:
                raise IbrushError(f"unknown part field (known: {sorted(_PART_KNOWN)})", file=path,
                                  field=f"{where}.{k}")
        if ("file" in p) == ("builtin" in p):
            raise IbrushError("give exactly one of 'file' and 'builtin'", file=path, field=where)
        if "file" in p:
            mesh_path = (path.parent / str(p["file"])).resolve()
            sub = _load_mesh_file(mesh_path, f"{where}.file", scene_file=path)
            default_name = Path(str(p["file"])).stem
            sources.append(str(mesh_path))
        else:
            params = p.get("params", {})
            if not isinstance(params, dict):
                raise IbrushError("must be a table", file=path, field=f"{where}.params")
            sub = _builtin_parts(str(p["builtin"]), params, f"{where}.builtin", path)
            default_name = str(p["builtin"])
            sources.append(f"builtin:{p['builtin']}")
        name = p.get("name")
        if name is None:
            name = "".join(c if c in _NAME_OK else "_" for c in default_name) or f"part{i}"
            k = 2
            while name in names:
                name, k = f"{default_name}_{k}", k + 1
        _check_name(name, path, f"{where}.name")
        up = _check_up(p.get("up", "y"), path, f"{where}.up")
        scale = _check_scale(p.get("scale", 1.0), path, f"{where}.scale")
        rot = _as_vec(p.get("rotate", [0, 0, 0]), 3, path, f"{where}.rotate")
        tr = _as_vec(p.get("translate", [0, 0, 0]), 3, path, f"{where}.translate")
        A, t = part_transform(up=up, scale=scale, rotate=rot, translate=tr)
        if "material" in p:
            if not isinstance(p["material"], dict):
                raise IbrushError("must be a Mitsuba BSDF table, e.g. { type = \"diffuse\" }", file=path,
                                  field=f"{where}.material")
            validate_bsdf(p["material"], file=path, field=f"{where}.material")
        tv = _check_target_vertices(p.get("target_vertices"), path, f"{where}.target_vertices")
        total = sum(len(v) for _, v, _ in sub)
        for gname, v, f in sub:
            pname = name if len(sub) == 1 else f"{name}_{''.join(c if c in _NAME_OK else '_' for c in gname)}"
            if pname in names:
                raise IbrushError(f"two parts are named '{pname}'", file=path, field=f"{where}.name")
            names.add(pname)
            raw.append((pname, np.asarray(v, np.float64) @ A.T + t, f))
            if "material" in p:
                mats[pname] = p["material"]
            if tv is not None:
                targets[pname] = max(4, int(round(tv * len(v) / total)))
    return raw, "; ".join(sources), targets, mats


_GROUND_KNOWN = {"name", "size", "resolution", "offset", "material"}


def _ground_part(g, raw, path):
    """The ``[ground]`` short form (or ``ground = true``): a square ``plane`` part, centred under the
    bounding box of ``raw`` (world frame) at its lowest point ``min y - offset``.

    ``size`` (scene units) defaults to 3 x the larger horizontal extent of the bounding box,
    ``resolution`` (cells per side) to 48. Returns ``((name, V, F), material or None)``."""
    if g is True:
        g = {}
    if not isinstance(g, dict):
        raise IbrushError("must be a table ([ground]) or true", file=path, field="ground")
    for k in g:
        if k not in _GROUND_KNOWN:
            raise IbrushError(f"unknown ground field (known: {sorted(_GROUND_KNOWN)})", file=path,
                              field=f"ground.{k}")
    name = _check_name(g.get("name", "ground"), path, "ground.name")
    V = np.concatenate([v for _, v, _ in raw])
    lo, hi = V.min(0), V.max(0)
    size = g.get("size", 3.0 * float(max(hi[0] - lo[0], hi[2] - lo[2], 1e-6)))
    if isinstance(size, bool) or not isinstance(size, (int, float)) or not np.isfinite(size) or size <= 0:
        raise IbrushError(f"must be a positive number of scene units, got {size!r}", file=path, field="ground.size")
    res = g.get("resolution", 48)
    if isinstance(res, bool) or not isinstance(res, int) or not 1 <= res <= 1024:
        raise IbrushError(f"must be an integer in [1, 1024], got {res!r}", file=path, field="ground.resolution")
    off = g.get("offset", 0.0)
    if isinstance(off, bool) or not isinstance(off, (int, float)) or not np.isfinite(off):
        raise IbrushError(f"must be a number of scene units, got {off!r}", file=path, field="ground.offset")
    mat = g.get("material")
    if mat is not None:
        if not isinstance(mat, dict):
            raise IbrushError("must be a Mitsuba BSDF table", file=path, field="ground.material")
        validate_bsdf(mat, file=path, field="ground.material")
    v, f = builtin.ground_plane(size=float(size), resolution=res, y=float(lo[1] - off))
    v = v + np.array([0.5 * (lo[0] + hi[0]), 0.0, 0.5 * (lo[2] + hi[2])])
    return (name, v, f), mat


def load_mesh_as_scene(path, *, target_vertices=None) -> Scene:
    """A bare mesh file as a scene: default material, a camera framing the mesh."""
    path = Path(path)
    raw = _load_mesh_file(path, "mesh")
    return build_scene(name=path.stem, raw_parts=raw, source=str(path.resolve()), target_vertices=target_vertices,
                       file=path)


def is_scene_file(path) -> bool:
    """Whether a TOML file is a scene file (it has a ``[mesh]`` or ``[[parts]]`` table); ``scenes/`` also
    holds other TOML files (``checks.toml``, the CI's error bounds)."""
    try:
        d = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return True  # a broken scene file is still listed, so that loading it says what is wrong
    return "mesh" in d or "parts" in d


def builtin_scene_names() -> list[str]:
    """The scene files of ``scenes/`` by name (other TOML files there are left out)."""
    if not SCENES_DIR.exists():
        return []
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml") if is_scene_file(p))


def load_scene(spec) -> Scene:
    """A scene from a TOML path, a mesh path, ``builtin:NAME`` or the name of a file in ``scenes/``;
    :attr:`Scene.spec` says how to load it again."""
    sc = _load_scene(str(spec))
    if not sc.spec.startswith("builtin:"):
        sc.spec = str(Path(sc.spec).resolve())
    return sc


def _load_scene(spec: str) -> Scene:
    if spec.startswith("builtin:"):
        name = spec.split(":", 1)[1]
        raw = _builtin_parts(name, {}, "mesh.builtin", spec)
        sc = build_scene(name=name, raw_parts=raw, source=spec, file=spec)
        sc.spec = spec
        return sc
    p = Path(spec)
    if not p.suffix and (SCENES_DIR / f"{spec}.toml").exists():
        p = SCENES_DIR / f"{spec}.toml"
    if p.suffix.lower() in MESH_SUFFIXES | {".toml"}:
        sc = load_scene_file(p) if p.suffix.lower() == ".toml" else load_mesh_as_scene(p)
        sc.spec = str(p)
        return sc
    if not p.exists():
        raise IbrushError(f"no such scene file, mesh file or built-in scene (built-ins: {builtin_scene_names()})",
                          file=spec)
    raise IbrushError(f"unsupported file type '{p.suffix}' (a .toml scene or a mesh: {sorted(MESH_SUFFIXES)})",
                      file=spec)


DEFAULT_SCENE = "statue"


def default_scene_path() -> Path:
    return SCENES_DIR / f"{DEFAULT_SCENE}.toml"
