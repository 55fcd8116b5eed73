"""Mesh preparation: clean-up, area-weighted normals, decimation, and a report of what changed.

Inputs and outputs are plain arrays: vertices ``(n, 3)`` float64 world-space positions
(+Y up, scene units), faces ``(m, 3)`` int64 vertex indices, counter-clockwise = front.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np


@dataclass
class PrepReport:
    """What :func:`prepare` changed, counts before and after each step."""

    vertices_in: int = 0
    faces_in: int = 0
    merged_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    unreferenced_vertices: int = 0
    decimated_to: int | None = None
    vertices_out: int = 0
    faces_out: int = 0
    notes: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        out = [f"{self.vertices_in} vertices / {self.faces_in} faces in"]
        if self.merged_vertices:
            out.append(f"merged {self.merged_vertices} duplicate vertices")
        if self.unreferenced_vertices:
            out.append(f"dropped {self.unreferenced_vertices} unreferenced vertices")
        if self.degenerate_faces:
            out.append(f"dropped {self.degenerate_faces} degenerate faces")
        if self.duplicate_faces:
            out.append(f"dropped {self.duplicate_faces} duplicate faces")
        if self.decimated_to is not None:
            out.append(f"decimated toward {self.decimated_to} vertices")
        out.append(f"{self.vertices_out} vertices / {self.faces_out} faces out")
        return out + list(self.notes)


def _merge_vertices(v: np.ndarray, f: np.ndarray, tol: float):
    key = np.round(v / tol).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # keep the original order of first occurrences
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return v[first[order]], rank[inverse.ravel()][f]


def _drop_bad_faces(v, f):
    ff = np.asarray(f)
    same = (ff[:, 0] == ff[:, 1]) | (ff[:, 1] == ff[:, 2]) | (ff[:, 0] == ff[:, 2])
    area2 = np.linalg.norm(np.cross(v[ff[:, 1]] - v[ff[:, 0]], v[ff[:, 2]] - v[ff[:, 0]]), axis=1)
    scale = max(float(np.ptp(v, axis=0).max()), 1e-30) if len(v) else 1.0
    degenerate = same | (area2 <= 1e-14 * scale * scale)
    ff = ff[~degenerate]
    _, keep = np.unique(np.sort(ff, axis=1), axis=0, return_index=True)
    keep = np.sort(keep)
    return ff[keep], int(degenerate.sum()), int(len(ff) - len(keep))


def _drop_unreferenced(v, f):
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    remap = np.cumsum(used) - 1
    return v[used], remap[f], int((~used).sum())


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, ``(n, 3)`` float64 unit vectors.

    Each face adds its (unnormalised) cross product, whose length is twice its area, to
    its three vertices. A vertex whose faces cancel gets +Y.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    bad = length[:, 0] < 1e-30
    n[bad] = (0.0, 1.0, 0.0)
    length[bad] = 1.0
    return n / length


def decimate(vertices, faces, target_vertices: int):
    """Quadric decimation toward ``target_vertices`` with ``fast-simplification``."""
    import fast_simplification

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if target_vertices >= len(v):
        return v, f
    reduction = 1.0 - target_vertices / len(v)
    v2, f2 = fast_simplification.simplify(v.astype(np.float32), f.astype(np.int32), target_reduction=reduction)
    return np.asarray(v2, np.float64), np.asarray(f2, np.int64)


def prepare(vertices, faces, *, merge_tolerance: float | None = None, target_vertices: int | None = None):
    """Clean a triangle mesh: merge duplicate vertices, drop degenerate, duplicate faces
    and unreferenced vertices, optionally decimate. Returns ``(vertices, faces, report)``.

    ``merge_tolerance`` defaults to 1e-7 of the bounding-box diagonal.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    rep = PrepReport(vertices_in=len(v), faces_in=len(f))
    if len(v) == 0 or len(f) == 0:
        raise ValueError("the mesh has no vertices or no faces")
    if not np.isfinite(v).all():
        raise ValueError(f"{int((~np.isfinite(v)).any(axis=1).sum())} vertex positions are NaN or infinite")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError("faces reference vertices outside the vertex list")
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    if diag <= 0:
        raise ValueError("the mesh has zero extent")
    tol = merge_tolerance if merge_tolerance is not None else 1e-7 * diag
    n0 = len(v)
    v, f = _merge_vertices(v, f, tol)
    rep.merged_vertices = n0 - len(v)
    f, rep.degenerate_faces, rep.duplicate_faces = _drop_bad_faces(v, f)
    if len(f) == 0:
        raise ValueError("every face of the mesh is degenerate")
    v, f, rep.unreferenced_vertices = _drop_unreferenced(v, f)
    if target_vertices:
        v, f = decimate(v, f, int(target_vertices))
        f, _, _ = _drop_bad_faces(v, f)
        v, f, _ = _drop_unreferenced(v, f)
        rep.decimated_to = int(target_vertices)
    rep.vertices_out, rep.faces_out = len(v), len(f)
    return v, f, rep


def mesh_hash(vertices, faces, *extra) -> str:
    """SHA-256 (hex, first 16 chars) of positions (float32), faces (int32) and extra tags."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, np.float32).tobytes())
    h.update(np.ascontiguousarray(faces, np.int32).tobytes())
    for e in extra:
        h.update(repr(e).encode())
    return h.hexdigest()[:16]
