"""The forward pipeline in one call: scene -> engine -> vertex radiance -> image files.

Used by the CLI (``render``, ``demo``), the validation package and the web app, so they all
produce the same PRT image for the same inputs.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.cache import bounded_cache
from ..core.errors import IbrushError
from ..core.tonemap import ToneMap
from ..io.images import write_exr, write_png
from ..lighting.model import Lighting
from .images import environment_background, load_background, render_vertex_colors, to_display
from .pixel_shadows import render_split
from .sharp_radiance import for_engine, sharp_radiance, uses_grid
from .transfer import TransferEngine
from .visibility import compute_visibility

#: engines kept (one per scene and settings; the web app serves this many meshes without rebuilding)
ENGINES_CACHED = 5
_engines = bounded_cache(ENGINES_CACHED)


def engine_for(scene, *, t_count=None, transfer_resolution=None, projection=None, visibility_resolution=None,
               progress=True, visibility=None):
    """The (process-cached) :class:`~ibrush.engine.transfer.TransferEngine` of a scene and settings (built
    once when several threads ask for it at the same time). ``visibility``: the scene's
    :class:`~ibrush.engine.visibility.Visibility` when the caller has it (not read again); a coarse one
    (:func:`~ibrush.engine.visibility.coarse_visibility`) gives an engine of its own, not cached."""
    s = scene.settings
    t_count = t_count or s.get("t_srbfs", 642)
    transfer_resolution = transfer_resolution or s.get("transfer_resolution", 8)
    projection = projection or s.get("projection", "least_squares")
    visibility_resolution = visibility_resolution or s.get("visibility_resolution", 32)
    key = (scene.mesh_hash, tuple(sorted(map(str, (p.bsdf for p in scene.parts)))), t_count, transfer_resolution,
           projection, visibility_resolution)

    def build():
        vis = visibility if visibility is not None else compute_visibility(scene, visibility_resolution,
                                                                           progress=progress)
        return TransferEngine(scene, vis, t_count=t_count, transfer_resolution=transfer_resolution,
                              projection=projection)

    if visibility is not None and visibility.factor > 1:
        return build()
    return _engines.get_or_make(key, build)


@dataclass
class Rendered:
    radiance: np.ndarray  # (n_vertices, 3) float32 linear RGB toward the camera
    front: np.ndarray  # (n_vertices,) bool
    rgb: np.ndarray  # (H, W, 3) float32 linear RGB
    alpha: np.ndarray  # (H, W) float32 coverage
    background: np.ndarray | None  # (H, W, 3) env-map radiance behind the object (HDR)


def prt_radiance(scene, lighting: Lighting, eye, *, engine=None, quality: str = "full"):
    """``(radiance (n, 3) float32, front (n,) bool)`` toward ``eye``: the lobe sum through the
    per-view transfer ``T' L`` plus the sharp lights by direct quadrature (:mod:`ibrush.engine.sharp_radiance`)."""
    eng = engine or engine_for(scene)
    eye = np.asarray(eye, float)
    view = eng.view(eye, lighting.centres, lighting.bandwidths)
    I = view.radiance(lighting.coeffs)
    if lighting.sharp:
        I = I + sharp_radiance(eng, eye, lighting, quality)
    return I, view.front


def render_prt(scene, lighting: Lighting, camera=None, *, engine=None, spp=4, pixel_shadows: bool = True,
               pixel_shading: bool = True, pixel_occlusion: bool = True) -> Rendered:
    """PRT vertex radiance and its image for ``scene`` under ``lighting`` from ``camera`` (sharp
    lights included, :func:`prt_radiance`).

    With sharp lights and ``pixel_shadows`` (the default) the image shades and shadows each sharp light
    at the pixel (:mod:`ibrush.engine.pixel_shadows`): the part's BRDF at the pixel's interpolated normal
    and direction to the eye, times the light's visibility there, so a sun's cast shadow and a small
    light's glossy highlight are as crisp as the pixels, not as the mesh; ``Rendered.radiance`` stays the
    per-vertex PRT radiance. ``pixel_shading=False`` keeps the per-pixel visibility but interpolates each
    light's unshadowed per-vertex radiance instead (the image before issue 22); ``pixel_shadows=False``
    rasterises the per-vertex radiance. With ``pixel_shading`` and ``pixel_occlusion`` (the default) the
    lobes' occlusion is also corrected at the pixel (:mod:`ibrush.engine.pixel_shadows`, "The smooth
    part"): the contact and cast shadows of the smooth lighting on large triangles follow the pixel's own
    shadow rays, not a linear ramp between the vertices."""
    cam = camera or scene.camera
    eng = engine or engine_for(scene)
    if lighting.sharp and pixel_shadows:
        eye = np.asarray(cam.origin, float)
        view = eng.view(eye, lighting.centres, lighting.bandwidths)
        lobes = view.radiance(lighting.coeffs)
        se = for_engine(eng)
        I, front = lobes + se.radiance(eye, lighting.sharp), view.front
        vertex_lights = [lt for lt in lighting.sharp if not pixel_shading or uses_grid(lt)]
        U = iter(se.unshadowed(eye, vertex_lights) if vertex_lights else [])
        unshadowed = [next(U) if not pixel_shading or uses_grid(lt) else None for lt in lighting.sharp]
        rgb, alpha = render_split(scene, lobes, unshadowed, lighting.sharp, cam, engine=eng if pixel_shading else None,
                                  spp=spp, smooth_lighting=lighting if pixel_shading and pixel_occlusion else None)
    else:
        I, front = prt_radiance(scene, lighting, cam.origin, engine=eng)
        rgb, alpha = render_vertex_colors(scene, I, cam, spp=spp)
    bg = environment_background(lighting, cam)
    return Rendered(I, front, rgb, alpha, bg)


def write_image(path, r: Rendered, scene, tm: ToneMap | None = None) -> Path:
    """Write ``.png`` (tone-mapped, composited over the scene's background image or the env
    map) or ``.exr`` (linear HDR, object over the env map). Atomic."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".exr":
        a = r.alpha[..., None]
        img = a * r.rgb + (1 - a) * (r.background if r.background is not None else 0)
        write_exr(path, img)
    elif suffix == ".png":
        bg_ldr = None
        if scene.background:
            bg_ldr = load_background(scene.background, scene.camera)
        write_png(path, to_display(r.rgb, r.alpha, tm or ToneMap(), r.background, bg_ldr))
    else:
        raise IbrushError(f"unsupported output type '{path.suffix}' (use .png or .exr)", field="--out")
    return path
