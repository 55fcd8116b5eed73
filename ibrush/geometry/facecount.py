"""How many faces a mesh file holds, read before it is parsed, and the limit a mesh may have.

:func:`check_face_count` is what every loader calls first (``ibrush serve FILE`` or ``--scenes
FOLDER``, a session opening a catalog scene, the command line): a mesh over :data:`MAX_MESH_FACES`
is refused with the limit named before any parsing, decimation or visibility work. The count comes
from the file's header where the format has one (PLY ``element face N``, OFF's counts line, a
binary STL's triangle count, a GLB / glTF's index or position accessors) and from one streamed scan
of its lines otherwise (OBJ ``f`` lines, ASCII STL ``facet`` lines); polygons count as one face
each (their triangles are checked again after parsing, :func:`check_parsed`).
"""
from __future__ import annotations

import json
import re
import struct
from pathlib import Path

from ..core.errors import IbrushError

#: the most triangles a mesh may have (every part of a scene together): twice the largest mesh the
#: tests open (2,000,000 faces, decimated while the scene loads: tests/test_hostile_meshes.py); parsing
#: and decimating grow with it (trimesh holds the faces as int64 and the vertices as float64)
MAX_MESH_FACES = 4_000_000

_CHUNK = 1 << 22
_PLY_FACE = re.compile(rb"^element\s+face\s+(\d+)\s*$", re.M)


def _scan_count(path: Path, starts: tuple[bytes, ...]) -> int:
    """Lines of ``path`` that begin with one of ``starts`` (bytes), counted in 4 MiB blocks."""
    n = 0
    carry = b"\n"  # the file's first line starts after a virtual newline
    with open(path, "rb") as fh:
        while block := fh.read(_CHUNK):
            data = carry + block
            cut = data.rfind(b"\n")
            n += sum(data[:cut].count(b"\n" + s) for s in starts)
            carry = data[cut:]  # from the last newline on: its line is counted with the next block
    return n + sum(carry.startswith(b"\n" + s) for s in starts)


def _gltf_faces(doc: dict) -> int:
    acc = doc.get("accessors") or []
    n = 0
    for mesh in doc.get("meshes") or []:
        for prim in mesh.get("primitives") or []:
            if prim.get("mode", 4) != 4:  # points and lines have no faces
                continue
            i = prim.get("indices")
            if i is None:
                i = (prim.get("attributes") or {}).get("POSITION")
            if isinstance(i, int) and 0 <= i < len(acc):
                n += int(acc[i].get("count", 0)) // 3
    return n


def face_count(path) -> int | None:
    """The faces the mesh file ``path`` holds, from its header (or one scan of its lines); ``None``
    when the file does not say (a damaged header: the parser's own error says what is wrong)."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".obj":
            return _scan_count(path, (b"f ", b"f\t"))
        with open(path, "rb") as fh:
            head = fh.read(65536)
        if suffix == ".ply":
            end = head.find(b"end_header")
            m = _PLY_FACE.search(head[:end if end >= 0 else len(head)])
            return int(m.group(1)) if m else None
        if suffix == ".off":
            words = re.sub(rb"#[^\n]*", b"", head).split()
            if words and words[0].endswith(b"OFF"):
                return int(words[2])
            return None
        if suffix == ".stl":
            size = path.stat().st_size
            if size >= 84:
                (n,) = struct.unpack("<I", head[80:84])
                if 84 + 50 * n == size:
                    return n
            return _scan_count(path, (b"facet",))
        if suffix == ".glb":
            if head[:4] != b"glTF" or len(head) < 20:
                return None
            (length,) = struct.unpack("<I", head[12:16])
            with open(path, "rb") as fh:
                fh.seek(20)
                return _gltf_faces(json.loads(fh.read(min(length, 64 << 20))))
        if suffix == ".gltf":
            if path.stat().st_size > (64 << 20):
                return None
            return _gltf_faces(json.loads(path.read_bytes()))
    except (OSError, ValueError, IndexError, struct.error, AttributeError):
        return None
    return None


def check_face_count(path, *, file=None, field: str = "mesh", limit: int | None = None) -> int | None:
    """:func:`face_count` of ``path``; an :class:`IbrushError` naming the limit when it is over ``limit``
    (default :data:`MAX_MESH_FACES`)."""
    limit = MAX_MESH_FACES if limit is None else limit
    n = face_count(path)
    if n is not None and n > limit:
        raise IbrushError(f"the mesh {Path(path).name} has {n:,} faces, over the limit of {limit:,} "
                          "(decimate it first, e.g. in Blender or MeshLab)", file=file or path, field=field)
    return n


def check_parsed(n: int, name: str, *, file=None, field: str = "mesh", limit: int | None = None) -> None:
    """The triangles of a parsed mesh (its polygons split) against ``limit`` (default :data:`MAX_MESH_FACES`)."""
    limit = MAX_MESH_FACES if limit is None else limit
    if n > limit:
        raise IbrushError(f"the mesh {name} has {n:,} triangles, over the limit of {limit:,} "
                          "(decimate it first, e.g. in Blender or MeshLab)", file=file, field=field)
