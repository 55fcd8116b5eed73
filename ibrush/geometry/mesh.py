"""Mesh preparation: clean-up, area-weighted normals, decimation, and a report of what changed.

Inputs and outputs are plain arrays: vertices ``(n, 3)`` float64 world-space positions
(+Y up, scene units), faces ``(m, 3)`` int64 vertex indices, counter-clockwise = front.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
from dataclasses import dataclass, field

import numpy as np

from ..core.store import cached_arrays, content_key

#: the version of a prepared mesh in the content store (part of its key): bump when :func:`prepare` changes
PREPARE_FORMAT = 1


@dataclass
class PrepReport:
    """What :func:`prepare` changed, counts before and after each step."""

    vertices_in: int = 0
    faces_in: int = 0
    merged_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    unreferenced_vertices: int = 0
    reoriented_faces: int = 0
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
        if self.reoriented_faces:
            out.append(f"flipped {self.reoriented_faces} faces wound against their neighbours or inside out")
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


def orient_consistently(faces, vertices=None):
    """Make the winding of ``faces (m, 3)`` agree across every edge shared by exactly two faces.

    Returns ``(faces, n_flipped)``. Faces are joined through their manifold edges (non-manifold
    edges, with three or more faces, join nothing); in each such patch one face's winding is
    propagated along a breadth-first spanning tree, then the patch keeps the orientation of the
    majority of its area as given (so a well-wound mesh with a few flipped faces is repaired, not
    turned inside out); a closed patch (no boundary or non-manifold edge) whose signed volume
    is negative is then turned outward. A non-orientable patch (a Moebius band) keeps the tree's
    choice.

    Inconsistent winding is common in scans (Stanford's decimated dragon: 58 faces of 46,540);
    each flipped face turns its vertices' area-weighted normals partly inward, which renders as
    dark or black dots.

    Written here rather than with ``trimesh.repair.fix_winding``, which keeps the orientation of an
    arbitrary seed face per patch (not the majority's), leaves closed patches inside out and walks
    the faces one by one in Python: on the decimated dragon it flips 58 faces where this flips 75
    (53 in common; the others lie in small pieces of 1-6 faces, turned outward here) and takes
    ~20 s against ~0.3 s (busy 2-core machine), so prepared scans, and with them their
    ``mesh_hash`` in users' files, would change.
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    F = np.asarray(faces, np.int64).copy()
    m = len(F)
    if m == 0:
        return F, 0
    a = F.ravel()
    b = F[:, [1, 2, 0]].ravel()
    fid = np.repeat(np.arange(m), 3)
    n = int(F.max()) + 1
    key = np.minimum(a, b) * n + np.maximum(a, b)
    fwd = a < b  # the edge's direction in this face, relative to (min, max)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.r_[0, np.nonzero(np.diff(ks))[0] + 1]
    count = np.diff(np.r_[start, len(ks)])
    two = start[count == 2]
    f1, f2 = fid[order[two]], fid[order[two + 1]]
    ok = f1 != f2
    f1, f2 = f1[ok], f2[ok]
    # the same direction in both faces means one of them is wound the other way
    odd = (fwd[order[two]] == fwd[order[two + 1]])[ok].astype(np.int8)
    G = sp.coo_matrix((np.r_[odd, odd] + 1, (np.r_[f1, f2], np.r_[f2, f1])), shape=(m, m)).tocsr()
    n_comp, label = connected_components(G, directed=False)
    # one breadth-first search from a virtual face m joined to one face of every patch
    roots = np.unique(label, return_index=True)[1]
    link = sp.coo_matrix((np.ones(len(roots)), (roots, np.zeros(len(roots), int))), shape=(m, 1))
    H = sp.bmat([[G, link], [link.T, None]]).tocsr()
    _, pred = breadth_first_order(H, m, directed=False, return_predecessors=True)
    pred = pred[:m].copy()
    pred[roots] = np.arange(m)[roots]
    pk = np.minimum(f1, f2) * m + np.maximum(f1, f2)
    po = np.argsort(pk)
    pk, podd = pk[po], odd[po].astype(bool)
    q = np.minimum(np.arange(m), pred) * m + np.maximum(np.arange(m), pred)
    at = np.minimum(np.searchsorted(pk, q), max(len(pk) - 1, 0))
    parity = podd[at] & (pk[at] == q) if len(pk) else np.zeros(m, bool)  # the edge to the predecessor is odd
    parity[roots] = False
    anc = pred
    while True:  # pointer doubling: parity of the path to the patch's root
        nxt = anc[anc]
        if np.array_equal(nxt, anc):
            break
        parity = parity ^ parity[anc]
        anc = nxt
    flip = parity
    if vertices is not None:
        V = np.asarray(vertices, np.float64)
        area = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    else:
        area = np.ones(m)
    flipped_area = np.bincount(label, weights=area * flip, minlength=n_comp)
    total = np.bincount(label, weights=area, minlength=n_comp)
    flip ^= (flipped_area > 0.5 * total)[label]  # keep the majority's orientation
    F[flip] = F[flip][:, ::-1]
    if vertices is not None:  # a closed patch wound inside out (negative volume) is turned outward
        boundary = np.zeros(n_comp, bool)
        boundary[label[fid[order[start[count == 1]]]]] = True
        boundary[label[fid[order[start[count > 2]]]]] = True  # non-manifold: no inside to speak of
        c = V.mean(0)
        vol = np.einsum("ij,ij->i", V[F[:, 0]] - c, np.cross(V[F[:, 1]] - c, V[F[:, 2]] - c))
        inside_out = ~boundary & (np.bincount(label, weights=vol, minlength=n_comp) < 0)
        turn = inside_out[label]
        F[turn] = F[turn][:, ::-1]
        flip ^= turn
    return F, int(flip.sum())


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
    and unreferenced vertices, make the winding consistent (:func:`orient_consistently`),
    optionally decimate. Returns ``(vertices, faces, report)``.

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
    f, rep.reoriented_faces = orient_consistently(f, v)
    if target_vertices:
        v, f = decimate(v, f, int(target_vertices))
        f, _, _ = _drop_bad_faces(v, f)
        v, f, _ = _drop_unreferenced(v, f)
        rep.decimated_to = int(target_vertices)
    rep.vertices_out, rep.faces_out = len(v), len(f)
    edge = float(np.median(np.linalg.norm(v[f[:, 1]] - v[f[:, 0]], axis=1)))
    steps = edge / float(np.spacing(np.float32(np.abs(v).max())))
    if steps < 4096:
        rep.notes.append(f"warning: the mesh lies far from the origin for its size ({np.abs(v).max():.3g} vs "
                         f"edges of {edge:.3g}): float32 positions resolve an edge in only {steps:.0f} steps, "
                         "so shading and shadows can be noisy; move it near the origin")
    return v, f, rep


def prepare_once(vertices, faces, *, target_vertices: int | None = None):
    """:func:`prepare` computed once per content on a machine: the entry ``mesh/<key>.npz`` of
    :func:`ibrush.core.store.derived_store`, keyed by the arrays, the target and the decimator's version
    (a decimated 32k scan is ~0.8 s to prepare, ~20 ms to read). Same ``(vertices, faces, report)``."""
    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int64).reshape(-1, 3)
    try:
        decimator = importlib.metadata.version("fast_simplification")
    except importlib.metadata.PackageNotFoundError:
        decimator = "none"
    key = content_key({"prepare": PREPARE_FORMAT, "target_vertices": target_vertices, "decimator": decimator}, v, f)

    def make():
        v2, f2, rep = prepare(v, f, target_vertices=target_vertices)
        return {"vertices": v2, "faces": f2}, {"report": dataclasses.asdict(rep)}

    arrays, meta, _ = cached_arrays("mesh", key, make)
    return arrays["vertices"], arrays["faces"], PrepReport(**meta["report"])


def mesh_hash(vertices, faces, *extra) -> str:
    """SHA-256 (hex, first 16 chars) of positions (float32), faces (int32) and extra tags."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, np.float32).tobytes())
    h.update(np.ascontiguousarray(faces, np.int32).tobytes())
    for e in extra:
        h.update(repr(e).encode())
    return h.hexdigest()[:16]
