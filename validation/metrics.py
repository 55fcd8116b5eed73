"""Error metrics between a PRT image (or vertex radiance) and its Mitsuba reference.

All errors are on linear HDR RGB (DESIGN.md):

* relative RMSE ``||a - b||_2 / ||b||_2`` over a set of pixels (or vertices), all three
  channels together (:func:`rel_rmse`);
* per-pixel relative error ``e_p = ||a_p - b_p|| / max(||b_p||, 0.01 mean ||b||)`` (RGB norms;
  the floor keeps near-black pixels from dominating) and its percentiles
  (:func:`pixel_errors`);
* masks defined from the reference (:func:`object_mask`, :func:`shadow_mask`,
  :func:`highlight_mask`).

**Object pixels** are the pixels fully covered by the object in both images (``alpha >= 0.999``
in the reference and in the PRT image): silhouette pixels mix object and env map and are left out.

**Shadow region**: object pixels whose surface point has at least 30 % of the light it would
receive without occluders blocked. For the surface point seen through each pixel centre (Mitsuba
ray cast), ``blocked(p) = sum_d (1 - V(p, d)) Y(d) max(0, n.d) dw / sum_d Y(d) max(0, n.d) dw`` with
``Y`` the luminance of the env map, on the 6 x 16 x 16 cube-map directions, ``V`` from Mitsuba
``ray_test``. Shadow = ``blocked > 0.3``: a diffuse surface there is at least 30 % darker than it
would be without occluders.

**Highlight region**: the brightest 5 % of the object pixels (reference luminance at or above
its 95th percentile over the object).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibrush.core.tonemap import luminance
from ibrush.engine.sharp_radiance import quadrature
from ibrush.engine.visibility import cast
from ibrush.geometry import sphere
from ibrush.geometry.raycast import scene_for, surface_points

from . import refcache

SHADOW_THRESHOLD = 0.3
#: Grazing view: cos(shading normal, direction to the camera) below this. Mitsuba's BSDFs return
#: black where the interpolated normal faces away (MITSUBA.md, "Shading normals at silhouettes")
#: and the per-vertex PRT does not model that, so these points are reported on their own and
#: left out of the ``*_without_grazing`` numbers.
GRAZING_COS = 0.2
HIGHLIGHT_PERCENTILE = 95
PERCENTILES = (50, 95, 99)


def object_mask(alpha_ref, alpha_prt=None, threshold: float = 0.999) -> np.ndarray:
    """Pixels fully covered by the object in the reference (and the PRT image), ``(H, W) bool``."""
    m = np.asarray(alpha_ref) >= threshold
    if alpha_prt is not None:
        m &= np.asarray(alpha_prt) >= threshold
    return m


def rel_rmse(a, b, mask=None) -> float:
    """``||a - b|| / ||b||`` over ``mask`` (all channels); NaN if ``b`` is 0 there.

    >>> rel_rmse(np.array([[1.1, 1.0, 1.0]]), np.ones((1, 3)))
    0.0577...
    """
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if mask is not None:
        a, b = a[mask], b[mask]
    den = np.linalg.norm(b)
    return float(np.linalg.norm(a - b) / den) if den > 0 else float("nan")


def noise_corrected(measured: float, noise: float) -> float:
    """The PRT error with the reference's own noise taken out in quadrature,
    ``sqrt(max(measured^2 - noise^2, 0))`` (the two are independent)."""
    return float(np.sqrt(max(measured**2 - noise**2, 0.0)))


def pixel_errors(a, b, mask) -> np.ndarray:
    """Per-pixel relative error over ``mask`` (module docstring), ``(n_mask,)`` float64."""
    a = np.asarray(a, np.float64)[mask]
    b = np.asarray(b, np.float64)[mask]
    nb = np.linalg.norm(b, axis=-1)
    floor = 0.01 * nb.mean() if len(nb) else 1.0
    return np.linalg.norm(a - b, axis=-1) / np.maximum(nb, max(floor, 1e-30))


def pixel_error_map(a, b, mask) -> np.ndarray:
    """:func:`pixel_errors` as an ``(H, W)`` image, NaN outside ``mask``."""
    out = np.full(np.asarray(mask).shape, np.nan)
    out[mask] = pixel_errors(a, b, mask)
    return out


def percentiles(errors, q=PERCENTILES) -> dict:
    e = np.asarray(errors)
    if len(e) == 0:
        return {f"p{k}": float("nan") for k in q}
    return {f"p{k}": float(np.percentile(e, k)) for k in q}


@dataclass
class PixelGeometry:
    """What each pixel centre sees (Mitsuba ray cast): ``hit (H, W) bool``, ``points (H, W, 3)``,
    shading ``normals (H, W, 3)``, ``part (H, W) int`` (-1 = background), ``face (H, W) int``."""

    hit: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    part: np.ndarray
    face: np.ndarray


def pixel_geometry(scene, camera) -> PixelGeometry:
    """Ray-cast the pixel centres of ``camera`` against the scene (see :class:`PixelGeometry`)."""
    H, W = camera.height, camera.width
    cols, rows = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    o, d = camera.pixel_rays(cols.ravel(), rows.ravel())
    p, prim, bary = surface_points(scene, np.ascontiguousarray(o), d)
    hit = prim >= 0
    n = np.zeros_like(p)
    f = scene.faces[prim[hit]]
    nn = np.einsum("ij,ijk->ik", bary[hit], scene.normals[f].astype(np.float64))
    n[hit] = nn / np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), 1e-30)
    part = np.full(len(p), -1)
    starts = np.array([pt.face_start for pt in scene.parts])
    part[hit] = np.searchsorted(starts, prim[hit], side="right") - 1
    return PixelGeometry(hit.reshape(H, W), p.reshape(H, W, 3), n.reshape(H, W, 3), part.reshape(H, W),
                         prim.reshape(H, W))


def blocked_light(scene, lighting_or_image, geometry: PixelGeometry, resolution: int = 16) -> np.ndarray:
    """Fraction of the (luminance-, cosine-weighted) env light blocked at each pixel's surface
    point, ``(H, W)`` float64 (NaN on background pixels). See the module docstring.

    Inside ``validation.refcache.use(cache)`` the result is looked up in / stored into ``cache``."""
    cache = refcache.active()
    if cache is not None:
        key = refcache.blocked_light_key(scene, lighting_or_image, geometry, resolution)
        hit = cache.get_array(key)
        if hit is not None and hit.shape == geometry.hit.shape:
            return hit
        out = _blocked_light(scene, lighting_or_image, geometry, resolution)
        cache.put_array(key, out, {"kind": "blocked_light"})
        return out
    return _blocked_light(scene, lighting_or_image, geometry, resolution)


def _blocked_light(scene, lighting_or_image, geometry: PixelGeometry, resolution: int = 16) -> np.ndarray:
    dirs, dw = sphere.cubemap_directions(resolution)
    if hasattr(lighting_or_image, "evaluate"):
        L = lighting_or_image
        Y = luminance(L.evaluate_smooth(dirs) if hasattr(L, "evaluate_smooth") else L.evaluate(dirs))
        if getattr(L, "sharp", None):  # sharp lights by their own quadrature (point samples miss a sun)

            qs = [quadrature(x) for x in L.sharp]
            Y = np.concatenate([Y * dw] + [luminance(p) for _, p in qs])
            dirs = np.concatenate([dirs] + [d for d, _ in qs])
            dw = np.ones(len(dirs))
    else:  # an env-map image: nearest texel along each direction
        img = np.asarray(lighting_or_image)
        u, v = sphere.direction_to_latlong(dirs)
        H, W = img.shape[:2]
        Y = luminance(img[np.clip(np.rint(v * (H - 1)).astype(int), 0, H - 1),
                          np.clip((u * W).astype(int), 0, W - 1)].astype(np.float64))
    Y = np.maximum(Y, 0) * dw
    hit = geometry.hit
    P = geometry.points[hit]
    N = geometry.normals[hit]
    eps = 1e-4 * scene.bbox_diagonal()
    bits = cast(P, N, scene_for(scene), dirs, eps, progress=False)
    blocked = np.unpackbits(bits, axis=1, count=len(dirs)).astype(np.float64)
    cos = np.maximum(N @ dirs.T, 0.0) * Y[None, :]
    tot = cos.sum(1)
    out = np.full(hit.shape, np.nan)
    out[hit] = np.where(tot > 0, (blocked * cos).sum(1) / np.maximum(tot, 1e-300), 0.0)
    return out


def shadow_mask(blocked, obj_mask, threshold: float = SHADOW_THRESHOLD) -> np.ndarray:
    """Object pixels with more than ``threshold`` of their light blocked."""
    return obj_mask & (np.nan_to_num(blocked, nan=0.0) > threshold)


def highlight_mask(ref_rgb, obj_mask, q: float = HIGHLIGHT_PERCENTILE) -> np.ndarray:
    """Object pixels with reference luminance at or above its ``q``-th percentile over the object."""
    Y = luminance(np.asarray(ref_rgb, np.float64))
    if not obj_mask.any():
        return obj_mask.copy()
    return obj_mask & (Y >= np.percentile(Y[obj_mask], q))


def grazing_mask(geometry: PixelGeometry, camera, obj_mask, cos_max: float = GRAZING_COS) -> np.ndarray:
    """Object pixels whose surface point is seen at ``cos(n, v) < cos_max`` (interpolated shading
    normal ``n`` of :func:`pixel_geometry`, ``v`` toward the camera), ``(H, W) bool``."""
    v = np.asarray(camera.origin, np.float64) - geometry.points
    v /= np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-30)
    cos = np.einsum("...i,...i->...", geometry.normals, v)
    return obj_mask & geometry.hit & (cos < cos_max)


def grazing_vertices(scene, camera, visible, cos_max: float = GRAZING_COS) -> np.ndarray:
    """Visible vertices seen at ``cos(n, v) < cos_max``, ``(n,) bool``."""
    P = scene.vertices.astype(np.float64)
    v = np.asarray(camera.origin, np.float64) - P
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-30)
    return np.asarray(visible, bool) & (np.einsum("ij,ij->i", scene.normals.astype(np.float64), v) < cos_max)


def image_metrics(prt_rgb, ref_rgb, obj, *, shadow=None, highlight=None, noise=0.0, grazing=None) -> dict:
    """The image numbers of a report: relRMSE (measured and noise-corrected), per-pixel
    percentiles, and relRMSE inside the shadow and highlight masks; with a ``grazing`` mask also
    relRMSE inside it and ``rel_rmse_without_grazing`` (the object pixels outside it)."""
    e = rel_rmse(prt_rgb, ref_rgb, obj)
    out = {"n_pixels": int(obj.sum()), "rel_rmse": e, "rel_rmse_noise_corrected": noise_corrected(e, noise),
           "pixel_rel_error": percentiles(pixel_errors(prt_rgb, ref_rgb, obj)),
           "mean_ratio": float(np.asarray(prt_rgb, np.float64)[obj].sum() / max(np.asarray(ref_rgb, np.float64)[obj].sum(), 1e-30))}
    for name, m in (("shadow", shadow), ("highlight", highlight), ("grazing", grazing)):
        if m is None:
            continue
        out[name] = {"n_pixels": int(m.sum()), "fraction": float(m.sum() / max(obj.sum(), 1)),
                     "rel_rmse": rel_rmse(prt_rgb, ref_rgb, m) if m.any() else float("nan")}
    if grazing is not None:
        rest = obj & ~grazing
        out["rel_rmse_without_grazing"] = rel_rmse(prt_rgb, ref_rgb, rest) if rest.any() else float("nan")
    return out


def frechet(a, b) -> float:
    """The discrete Fréchet distance between polylines ``a (m, 3)`` and ``b (n, 3)`` (Eiter & Mannila's
    coupling recurrence: O(m n) time and memory)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    row = np.maximum.accumulate(d[0])
    for i in range(1, len(a)):
        new = np.empty_like(row)
        new[0] = max(row[0], d[i, 0])
        for j in range(1, len(b)):
            new[j] = max(min(row[j], row[j - 1], new[j - 1]), d[i, j])
        row = new
    return float(row[-1])
