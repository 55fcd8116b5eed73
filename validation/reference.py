"""Mitsuba 3 reference renders of an ibrush scene: images and per-vertex radiance.

The reference uses the PRT model's own light transport (DESIGN.md, "Light transport and what
error means"): Mitsuba's ``direct`` integrator, the scene's own meshes (in memory, vertex order
kept) and BSDF dicts, the same :class:`~ibrush.geometry.camera.Camera` sensor (``box`` filter, RGBA film)
and the env map written from the same :class:`~ibrush.lighting.model.Lighting` (Mitsuba's lat-long
convention). Optionally ``path`` with unlimited depth shows what interreflection adds.

Every reference is rendered **twice with different, explicit seeds**; the two renders are
averaged and their difference gives the reference's own Monte Carlo noise:

* ``noise_single`` = ``||r1 - r2|| / (sqrt 2 ||r||)``: relative RMSE of one render;
* ``noise`` = ``||r1 - r2|| / (2 ||r||)``: relative RMSE of the average (what a comparison
  against the averaged reference carries).

Both over the object pixels (or the visible vertices). ``direct`` at 128 x 128 gives about
``0.5 / sqrt(spp)`` on the object pixels of a diffuse scene (MITSUBA.md §5 measured
``0.8 / sqrt(spp)`` for one render over a whole 256 x 256 image).

Per-vertex reference radiance toward the camera (MITSUBA.md §6): for each vertex ``P`` visible
from the camera, a ray starts just outside the surface at ``P' + eps w_o`` and points back along
``-w_o`` at ``P' = P + 1e-3 (centroid(adjacent face) - P)`` (a point a hair inside one adjacent
triangle, so the ray cannot slip through the crack between triangles); ``integrator.sample``
returns the radiance leaving ``P'`` toward the camera, averaged over ``spp`` samples.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from ibrush.core.backend import drjit, mitsuba
from ibrush.core.tonemap import luminance
from ibrush.geometry import sphere
from ibrush.geometry.raycast import first_hits
from ibrush.io.images import read_hdr_image
from ibrush.io.mitsuba_scene import reference_dict, render
from ibrush.lighting import srbf
from ibrush.lighting.envmap import check_latlong
from ibrush.lighting.model import Lighting

from . import refcache
from .refimage import ReferenceImage

#: Height of the env map given to Mitsuba (width is twice that).
ENV_HEIGHT = 256

#: Mitsuba renders actually made in this process: ``"image"`` counts single-seed image renders,
#: ``"vertex"`` calls of :func:`vertex_radiance` that traced rays (cache hits count nothing).
RENDER_COUNTS: Counter = Counter()


def render_reference(scene, lighting_or_image, camera=None, *, integrator: str = "direct", spp: int = 1024,
                     seeds=(1, 2), env_height: int = ENV_HEIGHT, max_depth=None) -> ReferenceImage:
    """Render the Mitsuba reference twice (``seeds``) and average; see module docstring.

    Parameters
    ----------
    scene : ibrush.geometry.scene.Scene
    lighting_or_image : Lighting or (H, 2H, 3) array
        The environment (a Lighting is written as a lat-long map of height ``env_height``).
    camera : Camera, optional
        Defaults to the scene's camera.
    integrator : ``"direct"`` | ``"path"``
        ``path`` without ``max_depth`` is full global illumination.
    spp : int
        Samples per pixel of each of the two renders.
    seeds : pair of int
        Sampler seeds of the two renders (explicit, so a report can be reproduced).

    Inside ``validation.refcache.use(cache)`` the result is looked up in / stored into ``cache``.
    """
    if len(seeds) != 2 or seeds[0] == seeds[1]:
        raise ValueError("give two different seeds")

    cache = refcache.active()
    if cache is not None:
        desc = refcache.image_description(scene, lighting_or_image, camera, integrator=integrator, spp=spp,
                                          seeds=seeds, env_height=env_height, max_depth=max_depth)
        key = refcache.key_of(desc)
        hit = cache.get_image(key)
        if hit is not None:
            return hit
    t0 = time.perf_counter()
    imgs = []
    for s in seeds:
        d = reference_dict(scene, lighting_or_image, camera, integrator=integrator, spp=spp, seed=int(s),
                           env_height=env_height, max_depth=max_depth)
        imgs.append(render(d, spp=spp, seed=int(s)))
        RENDER_COUNTS["image"] += 1
    mean = 0.5 * (imgs[0] + imgs[1])
    if mean.shape[-1] != 4:
        raise RuntimeError("the reference film must be RGBA (Camera.mitsuba_dict uses rgba)")
    ref = ReferenceImage(mean[..., :3].astype(np.float32), np.clip(mean[..., 3], 0, 1).astype(np.float32), imgs,
                         integrator, int(spp), tuple(int(s) for s in seeds), time.perf_counter() - t0)
    if cache is not None:
        cache.put_image(key, ref, desc)
    return ref


# --------------------------------------------------------------------------- per vertex
def vertex_aim_points(scene) -> np.ndarray:
    """``P' = P + t (centroid(f) - P)`` for one adjacent face ``f`` of every vertex, ``(n, 3)``:
    ``t = 1e-3``, or more (up to 0.3) where that is under 64 float32 steps of the position.

    Vertices used by no face keep ``P``.
    """
    V = scene.vertices.astype(np.float64)
    F = scene.faces
    face_of = np.full(len(V), -1, np.int64)
    flat = F.ravel()
    # the first face that uses each vertex
    order = np.argsort(flat, kind="stable")
    first = np.unique(flat[order], return_index=True)
    face_of[first[0]] = order[first[1]] // 3
    P = V.copy()
    ok = face_of >= 0
    cen = V[F[face_of[ok]]].mean(1)
    # at least 64 float32 steps of the position, so the point is inside the triangle in Mitsuba too
    # (a mesh far from the origin: 1e-3 of an edge rounds back onto the vertex there)
    d = np.linalg.norm(cen - V[ok], axis=1)
    ulp = np.spacing(np.abs(V[ok]).max(1).astype(np.float32)).astype(np.float64)
    t = np.clip(64 * ulp / np.maximum(d, 1e-300), 1e-3, 0.3)
    P[ok] = V[ok] + t[:, None] * (cen - V[ok])
    return P


def visible_vertices(scene, camera=None, points=None) -> np.ndarray:
    """Vertices seen by the camera: in the image, facing it, and not hidden by other geometry.

    Returns ``(n,) bool``. A vertex is unoccluded when the first hit of the camera ray toward its
    aim point :func:`vertex_aim_points` lies within ``1e-5`` of the scene diagonal of it (so a
    vertex buried just inside another part, as where overlapping closed parts meet, is hidden).
    """
    cam = camera or scene.camera
    P = vertex_aim_points(scene) if points is None else points
    col, row, z = cam.project(P)
    inside = (z > 0) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
    wo = cam.view_directions(P)
    front = np.einsum("ij,ij->i", wo, scene.normals.astype(np.float64)) > 1e-6
    cand = np.nonzero(inside & front)[0]
    out = np.zeros(len(P), bool)
    if len(cand) == 0:
        return out
    o = np.broadcast_to(np.array(cam.origin), (len(cand), 3))
    d = P[cand] - o
    dist = np.linalg.norm(d, axis=1)
    t, _ = first_hits(scene, o, d / dist[:, None])
    out[cand] = np.abs(t - dist) <= 1e-5 * scene.bbox_diagonal()
    return out


@dataclass
class ReferenceVertices:
    """Per-vertex reference radiance toward the camera: ``radiance (n, 3)`` float64 (NaN where
    not visible), ``visible (n,) bool``, two-seed noise like :class:`ReferenceImage`."""

    radiance: np.ndarray
    visible: np.ndarray
    spp: int
    seeds: tuple
    seconds: float
    noise: float
    noise_single: float

    def to_dict(self) -> dict:
        return {"spp": self.spp, "seeds": list(self.seeds), "seconds": round(self.seconds, 3),
                "n_visible": int(self.visible.sum()), "noise": self.noise, "noise_single_render": self.noise_single}


def vertex_radiance(scene, lighting_or_image, camera=None, *, spp: int = 1024, seed: int = 1,
                    vertices=None, integrator: str = "direct", env_height: int = ENV_HEIGHT,
                    chunk_samples: int = 1 << 22) -> np.ndarray:
    """Reference radiance leaving each vertex in ``vertices`` (indices) toward the camera, ``(m, 3)``.

    ``integrator.sample`` on rays aimed at the vertices' aim points (module docstring). Does not
    test visibility: pass the visible vertices (:func:`visible_vertices`). Inside
    ``validation.refcache.use(cache)`` the result is looked up in / stored into ``cache``.
    """
    cam = camera or scene.camera
    ids = np.arange(scene.n_vertices) if vertices is None else np.asarray(vertices)
    if len(ids) == 0:
        return np.zeros((0, 3))

    cache = refcache.active()
    if cache is not None:
        desc = refcache.vertex_description(scene, lighting_or_image, cam, spp=spp, seed=seed, vertices=ids,
                                           integrator=integrator, env_height=env_height,
                                           chunk_samples=chunk_samples)
        key = refcache.key_of(desc)
        hit = cache.get_array(key)
        if hit is not None and hit.shape == (len(ids), 3):
            return hit.astype(np.float64)
    out = _trace_vertex_radiance(scene, lighting_or_image, cam, spp=spp, seed=seed, ids=ids,
                                 integrator=integrator, env_height=env_height, chunk_samples=chunk_samples)
    RENDER_COUNTS["vertex"] += 1
    if cache is not None:
        cache.put_array(key, out, {"description": desc})
    return out


def _trace_vertex_radiance(scene, lighting_or_image, cam, *, spp, seed, ids, integrator, env_height,
                           chunk_samples) -> np.ndarray:
    mi, dr = mitsuba(), drjit()
    P = vertex_aim_points(scene)[ids]
    wo = cam.view_directions(P)
    # off the surface by 1e-4 of the diagonal, and by at least 256 float32 steps of the position
    eps = np.maximum(1e-4 * scene.bbox_diagonal(), 256 * np.spacing(np.abs(P).max(1).astype(np.float32)))[:, None]
    o = (P + eps * wo).astype(np.float32)
    d = (-wo).astype(np.float32)
    ms = mi.load_dict(reference_dict(scene, lighting_or_image, cam, integrator=integrator, spp=spp, seed=seed,
                                     env_height=env_height), optimize=False)
    integ = ms.integrator()
    out = np.zeros((len(ids), 3))
    per = max(1, chunk_samples // spp)
    for k, s in enumerate(range(0, len(ids), per)):
        e = min(len(ids), s + per)
        n = e - s
        idx = dr.arange(mi.UInt32, n * spp) // spp
        O = mi.Point3f(np.ascontiguousarray(o[s:e].T))
        D = mi.Vector3f(np.ascontiguousarray(d[s:e].T))
        ray = mi.RayDifferential3f(dr.gather(mi.Point3f, O, idx), dr.gather(mi.Vector3f, D, idx))
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(int(seed) * 1_000_003 + k, n * spp)
        L, _, _ = integ.sample(ms, sampler, ray)
        out[s:e] = np.array(L, np.float64).T.reshape(n, spp, 3).mean(1)
    return out


def render_vertex_reference(scene, lighting_or_image, camera=None, *, spp: int = 1024, seeds=(1, 2),
                            env_height: int = ENV_HEIGHT) -> ReferenceVertices:
    """Per-vertex reference at the visible vertices, two seeds averaged (module docstring)."""
    t0 = time.perf_counter()
    vis = visible_vertices(scene, camera)
    ids = np.nonzero(vis)[0]
    runs = [vertex_radiance(scene, lighting_or_image, camera, spp=spp, seed=s, vertices=ids,
                            env_height=env_height) for s in seeds]
    rad = np.full((scene.n_vertices, 3), np.nan)
    rad[ids] = 0.5 * (runs[0] + runs[1])
    den = np.linalg.norm(rad[ids])
    dd = np.linalg.norm(runs[0] - runs[1])
    noise = float(dd / (2 * den)) if den > 0 else float("nan")
    return ReferenceVertices(rad, vis, int(spp), tuple(seeds), time.perf_counter() - t0, noise,
                             noise * np.sqrt(2))


# --------------------------------------------------------------------------- env-map files
def check_envmap(img, file=None) -> np.ndarray:
    """Validate an env-map array: ``(H, 2H, 3)``, finite, compression ringing clamped to 0 (the library's
    own loading rule, :func:`ibrush.lighting.envmap.check_latlong`). Raises IbrushError."""
    return check_latlong(img, file=file)


def read_envmap(path) -> np.ndarray:
    """Read and validate a lat-long EXR/HDR env map (Mitsuba convention): ``(H, 2H, 3)`` float32."""
    return check_envmap(read_hdr_image(path), file=path)


def downsample_envmap(img, height: int) -> np.ndarray:
    """Area-average a Mitsuba lat-long map to ``height x 2 height`` (rows at grid vertices)."""
    H, W = img.shape[:2]
    if H <= height:
        return np.asarray(img, np.float64)

    # map every source pixel to its destination pixel and average with solid-angle weights
    v = np.arange(H) / (H - 1)
    u = (np.arange(W) + 0.5) / W
    r = np.clip(np.rint(v * (height - 1)).astype(int), 0, height - 1)
    c = np.clip((u * 2 * height).astype(int), 0, 2 * height - 1)
    w = sphere.latlong_pixel_solid_angles(H, W)
    out = np.zeros((height, 2 * height, 3))
    ws = np.zeros((height, 2 * height))
    R, C = np.meshgrid(r, c, indexing="ij")
    np.add.at(out, (R, C), img * w[..., None])
    np.add.at(ws, (R, C), w)
    return out / np.maximum(ws, 1e-30)[..., None]


def lighting_from_envmap(img, count: int = 162, name: str = "", height: int = 128):
    """Project an env map onto ``count`` uniform L-SRBFs; returns ``(lighting, errors)``.

    The coefficients solve the Gram system ``A c = b`` in the non-negative least-squares sense,
    ``A_jk = int G_j G_k`` (closed form), ``b_k = int L G_k`` (solid-angle quadrature of the map,
    area-averaged to ``height`` rows): the fit keeps each lobe's projection of the map, which is
    what smooth transfer sees. (A pixel-domain NNLS fit of a map with small bright lamps puts
    too much light around them: for ``studio_small_03`` it doubles the power and triples the
    diffuse irradiance error.)

    ``errors``: ``{"l2": relative L2 error of the fitted map on that quadrature,
    "irradiance": relative error of the diffuse irradiance over 642 normals,
    "power": fitted / original total power (luminance)}``.
    """
    from scipy.optimize import nnls

    img = check_envmap(img)
    height = min(int(height), img.shape[0])  # maps smaller than that are used at their own size
    small = downsample_envmap(img, height).reshape(-1, 3)
    d = sphere.latlong_pixel_directions(height, 2 * height).reshape(-1, 3)
    w = sphere.latlong_pixel_solid_angles(height, 2 * height).ravel()
    L = Lighting.uniform(count, name=name)
    G = srbf.evaluate(d, L.centres, L.bandwidths)
    b = G.T @ (small * w[:, None])
    A = srbf.product_integral(L.centres, L.bandwidths, L.centres, L.bandwidths)
    L.coeffs = np.stack([nnls(A, b[:, c], maxiter=20 * count)[0] for c in range(3)], 1)
    fit = G @ L.coeffs
    sw = np.sqrt(w)[:, None]
    l2 = float(np.linalg.norm((fit - small) * sw) / max(np.linalg.norm(small * sw), 1e-30))
    C = np.maximum(sphere.icosphere_directions(642) @ d.T, 0.0) * w[None, :]
    E, Ef = C @ small, C @ fit
    irr = float(np.linalg.norm(Ef - E) / max(np.linalg.norm(E), 1e-30))
    power = float(luminance((fit * w[:, None]).sum(0)) / max(luminance((small * w[:, None]).sum(0)), 1e-30))
    return L, {"l2": l2, "irradiance": irr, "power": power}
