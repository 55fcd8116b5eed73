"""Directions on the unit sphere: icospheres, cube-map texels, lat-long maps, rotations.

Conventions (the one place they are fixed, see ``docs/architecture.md``):

* World space is right-handed with **+Y up**, as in Mitsuba.
* Directions are unit vectors, arrays of shape ``(n, 3)``, float64 unless noted.
* Lat-long maps follow Mitsuba 3.9's ``envmap`` exactly: for an ``H x W`` image,
  pixel (row ``r``, column ``c``) has ``u = (c + 0.5) / W``, ``v = r / (H - 1)``,
  ``phi = 2 pi u``, ``theta = pi v`` and direction
  ``d = (sin(phi) sin(theta), cos(theta), -cos(phi) sin(theta))``.
  Row 0 is the +Y pole, row ``H - 1`` the -Y pole; ``u = 0`` looks down -Z,
  ``u = 0.25`` down +X.
"""
from __future__ import annotations

import importlib.metadata

import numpy as np

from ..core.cache import memoize
from ..core.store import cached_arrays, content_key

#: Number of vertices of an icosahedron subdivided k times: 10 * 4**k + 2.
ICOSPHERE_COUNTS = {10 * 4**k + 2: k for k in range(7)}


@memoize(len(ICOSPHERE_COUNTS))
def _icosphere(subdivisions: int) -> np.ndarray:
    """trimesh's icosphere vertices, normalised, read-only; kept in the content store
    (:func:`ibrush.core.store.derived_store`, keyed by the subdivisions and trimesh's version) so that a
    process needing the SRBF directions does not import trimesh (~0.6 s, seconds on a busy machine)."""
    def make():
        import trimesh  # deferred (tests/test_layering.DEFERRED)

        return {"v": np.asarray(trimesh.creation.icosphere(subdivisions=subdivisions).vertices, dtype=np.float64)}

    try:
        version = importlib.metadata.version("trimesh")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    v = cached_arrays("icosphere", content_key({"icosphere": subdivisions, "trimesh": version}), make)[0]["v"]
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v.setflags(write=False)
    return v


def icosphere_directions(count: int) -> np.ndarray:
    """Unit vectors at the vertices of a subdivided icosahedron.

    Parameters
    ----------
    count : int
        12, 42, 162, 642, 2562, 10242, ... (``10 * 4**k + 2``).

    Returns
    -------
    (count, 3) float64 array of unit directions in world space.

    Examples
    --------
    >>> icosphere_directions(162).shape
    (162, 3)
    """
    if count not in ICOSPHERE_COUNTS:
        raise ValueError(f"icosphere count must be one of {sorted(ICOSPHERE_COUNTS)}, got {count}")
    return _icosphere(ICOSPHERE_COUNTS[count]).copy()


# --------------------------------------------------------------------------- cube maps
# Face order +X, -X, +Y, -Y, +Z, -Z. Each face: (major axis, u axis, v axis), texel (i, j) with
# s = (2 (j + 0.5) / res - 1) along u and t = (2 (i + 0.5) / res - 1) along v.
_CUBE_FACES = np.array(
    [
        [[1, 0, 0], [0, 0, -1], [0, -1, 0]],
        [[-1, 0, 0], [0, 0, 1], [0, -1, 0]],
        [[0, 1, 0], [1, 0, 0], [0, 0, 1]],
        [[0, -1, 0], [1, 0, 0], [0, 0, -1]],
        [[0, 0, 1], [1, 0, 0], [0, -1, 0]],
        [[0, 0, -1], [-1, 0, 0], [0, -1, 0]],
    ],
    dtype=np.float64,
)


def _texel_solid_angle_corner(x, y):
    return np.arctan2(x * y, np.sqrt(x * x + y * y + 1.0))


@memoize(16)
def _cubemap(res: int):
    edges = np.linspace(-1.0, 1.0, res + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    t, s = np.meshgrid(centres, centres, indexing="ij")  # t: rows (v), s: columns (u)
    # exact solid angle of the texel [s0,s1]x[t0,t1] on the face at distance 1
    F = _texel_solid_angle_corner
    x0, x1 = edges[:-1][None, :], edges[1:][None, :]
    y0, y1 = edges[:-1][:, None], edges[1:][:, None]
    omega = F(x1, y1) - F(x0, y1) - F(x1, y0) + F(x0, y0)
    dirs = []
    for major, ua, va in _CUBE_FACES:
        d = major[None, None, :] + s[..., None] * ua + t[..., None] * va
        dirs.append(d.reshape(-1, 3))
    d = np.concatenate(dirs)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    w = np.tile(np.abs(omega).ravel(), 6)
    d.setflags(write=False)
    w.setflags(write=False)
    return d, w


def cubemap_directions(res: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre directions of a cube map and the exact solid angle of each texel.

    Parameters
    ----------
    res : int
        Texels per face side; the map has ``6 * res * res`` texels, faces in the order
        +X, -X, +Y, -Y, +Z, -Z, each stored row-major (row = v, column = u).

    Returns
    -------
    directions : (6 res^2, 3) float64 unit vectors, world space.
    solid_angles : (6 res^2,) float64 steradians, summing to 4 pi exactly.
    """
    if res < 1:
        raise ValueError("cube-map resolution must be >= 1")
    d, w = _cubemap(int(res))
    return d.copy(), w.copy()


def cubemap_texel_of(directions, res: int) -> np.ndarray:
    """Flat index ``(m,)`` int64 of the texel of a ``res`` cube map (the order of
    :func:`cubemap_directions`) that holds each direction ``(m, 3)`` (any length, not zero): the face of
    the largest absolute coordinate (ties to the earlier face), then the texel of the face coordinates.

    >>> d, _ = cubemap_directions(4)
    >>> bool((cubemap_texel_of(d, 4) == np.arange(96)).all())
    True
    """
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    axis = np.argmax(np.abs(d), axis=1)
    face = 2 * axis + (d[np.arange(len(d)), axis] < 0)
    major, ua, va = (_CUBE_FACES[face, k] for k in range(3))
    dm = np.einsum("ij,ij->i", d, major)
    s = np.einsum("ij,ij->i", d, ua) / dm
    t = np.einsum("ij,ij->i", d, va) / dm
    j = np.clip(((s + 1.0) * 0.5 * res).astype(np.int64), 0, res - 1)
    i = np.clip(((t + 1.0) * 0.5 * res).astype(np.int64), 0, res - 1)
    return (face * res + i) * res + j


def cubemap_downsample_index(res: int, factor: int) -> np.ndarray:
    """For each texel of a ``res`` cube map, the index of the coarse texel of a
    ``res // factor`` map that contains it. Shape ``(6 res^2,)`` int64."""
    if res % factor:
        raise ValueError(f"cube-map resolution {res} is not divisible by {factor}")
    cr = res // factor
    f, i, j = np.meshgrid(np.arange(6), np.arange(res), np.arange(res), indexing="ij")
    return (f * cr * cr + (i // factor) * cr + (j // factor)).ravel()


# --------------------------------------------------------------------------- lat-long
def latlong_to_direction(u, v) -> np.ndarray:
    """Mitsuba envmap (u, v) in [0, 1]^2 to unit direction(s), shape ``(..., 3)``."""
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    phi, theta = 2.0 * np.pi * u, np.pi * v
    st = np.sin(theta)
    return np.stack([np.sin(phi) * st, np.cos(theta), -np.cos(phi) * st], axis=-1)


def direction_to_latlong(d) -> tuple[np.ndarray, np.ndarray]:
    """Unit direction(s) ``(..., 3)`` to Mitsuba envmap (u, v), u in [0, 1), v in [0, 1]."""
    d = np.asarray(d, dtype=np.float64)
    u = np.mod(np.arctan2(d[..., 0], -d[..., 2]) / (2.0 * np.pi), 1.0)
    v = np.arccos(np.clip(d[..., 1], -1.0, 1.0)) / np.pi
    return u, v


def latlong_pixel_directions(height: int, width: int) -> np.ndarray:
    """Direction of every pixel of an ``height x width`` Mitsuba lat-long map, ``(H, W, 3)``."""
    if height < 2 or width < 1:
        raise ValueError("a lat-long map needs at least 2 rows and 1 column")
    c = (np.arange(width) + 0.5) / width
    r = np.arange(height) / (height - 1)
    return latlong_to_direction(c[None, :], r[:, None])


def latlong_pixel_solid_angles(height: int, width: int) -> np.ndarray:
    """Quadrature weight (steradians) of each pixel of a Mitsuba lat-long map, ``(H, W)``.

    Rows sit at grid vertices (``theta = pi r / (H - 1)``), so each row covers a band of
    height ``pi / (H - 1)`` around it (half bands at the poles). The weights sum to 4 pi.
    """
    theta = np.pi * np.arange(height) / (height - 1)
    half = 0.5 * np.pi / (height - 1)
    lo = np.clip(theta - half, 0.0, np.pi)
    hi = np.clip(theta + half, 0.0, np.pi)
    band = 2.0 * np.pi * (np.cos(lo) - np.cos(hi))
    return np.repeat((band / width)[:, None], width, axis=1)


# --------------------------------------------------------------------------- rotations
def rotation_matrix(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """Rotation ``R = Rz(gamma) @ Ry(beta) @ Rx(alpha)`` (radians), a (3, 3) float64 matrix.

    The three angles are the ``J = (alpha, beta, gamma)`` of the paper's eq. 13; the
    environment is rotated by moving its SRBF centres ``xi -> R xi``.
    """
    ca, sa = np.cos(alpha), np.sin(alpha)
    cb, sb = np.cos(beta), np.sin(beta)
    cg, sg = np.cos(gamma), np.sin(gamma)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cg, -sg, 0], [sg, cg, 0], [0, 0, 1]])
    return rz @ ry @ rx


def rotation_between(a, b) -> np.ndarray:
    """Smallest rotation (3, 3) taking unit vector ``a`` to unit vector ``b``."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-12:  # opposite: rotate pi about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def tangent_frame(n) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents ``(s, t)`` with ``(s, t, n)`` right-handed, for normals ``(..., 3)``.

    Uses the branchless construction of Duff et al. 2017 (the one Mitsuba's ``Frame3f``
    uses), so local frames agree with Mitsuba's shading frame.
    """
    n = np.asarray(n, dtype=np.float64)
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    sign = np.where(z >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    s = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=-1)
    t = np.stack([b, sign + y * y * a, -y], axis=-1)
    return s, t


def reflect(d, n) -> np.ndarray:
    """Mirror direction of ``d`` (pointing away from the surface) about normal ``n``; ``(..., 3)``."""
    d = np.asarray(d, float)
    n = np.asarray(n, float)
    return 2.0 * np.sum(d * n, axis=-1, keepdims=True) * n - d


def ring(d, step, n=8) -> np.ndarray:
    """The directions of a local search on the sphere: ``n`` directions at angle ``step`` around ``d`` plus ``n`` at ``step / 2`` (``(2n, 3)``)."""
    t, b = tangent_frame(np.asarray(d, np.float64))
    t, b = np.asarray(t).reshape(3), np.asarray(b).reshape(3)
    out = []
    for a in (step, step / 2):
        for k in range(n):
            phi = 2 * np.pi * (k + 0.5 * (a != step)) / n
            out.append(np.cos(a) * d + np.sin(a) * (np.cos(phi) * t + np.sin(phi) * b))
    return np.array(out)
