"""The PRT image with the sharp lights shaded and shadowed per pixel (ibrush.engine.pixel_shadows)."""
import numpy as np
import pytest

from ibrush.engine.pipeline import engine_for, render_prt
from ibrush.engine.pixel_shadows import region_table
from ibrush.engine.sharp_radiance import for_engine
from ibrush.geometry.camera import Camera
from ibrush.io.mitsuba_scene import reference_dict, render
from ibrush.lighting.model import SUN_RADIUS, Lighting, SharpLight

SUN_DIR = np.array([0.6, 1.0, 0.3]) / np.linalg.norm([0.6, 1.0, 0.3])


@pytest.fixture(scope="module")
def shadow_scene(sphere_plane):
    """The sphere above the plane seen close to the sphere's cast shadow (12.5 cm ground triangles)."""
    return sphere_plane.with_camera(Camera(origin=(0.6, 3.0, 2.5), target=(-0.6, 0.3, -0.2), fov=45, resolution=(64, 64)))


def _against_mitsuba(sc, L, image, spp):
    """Mitsuba's image of ``sc`` under ``L`` (two seeds averaged), the object mask (both references and
    ``image`` opaque), the references' noise and ``err(r)``: ``r``'s noise-corrected object-pixel relRMSE."""
    r1, r2 = (render(reference_dict(sc, L, spp=spp, seed=s, env_height=16)) for s in (1, 2))
    ref = 0.5 * (r1[..., :3] + r2[..., :3])
    obj = (r1[..., 3] > 0.999) & (r2[..., 3] > 0.999) & (image.alpha > 0.999)
    noise = np.linalg.norm((r1 - r2)[..., :3][obj]) / np.linalg.norm((r1 + r2)[..., :3][obj])

    def err(r):
        e = np.linalg.norm((r.rgb - ref)[obj]) / np.linalg.norm(ref[obj])
        return np.sqrt(max(e * e - noise * noise, 0.0))

    return ref, obj, noise, err


def test_cast_shadow_is_as_sharp_as_mitsubas(shadow_scene):
    sc = shadow_scene
    eng = engine_for(sc, progress=False)
    L = Lighting.uniform(162, (1e-4,) * 3).with_sharp(SharpLight.disc(SUN_DIR, SUN_RADIUS, power=(3, 3, 3)))
    pix = render_prt(sc, L, engine=eng, spp=16)
    vert = render_prt(sc, L, engine=eng, spp=16, pixel_shadows=False)
    np.testing.assert_array_equal(pix.radiance, vert.radiance)  # the per-vertex radiance is unchanged
    ref, obj, noise, err = _against_mitsuba(sc, L, pix, 512)
    shadow = obj & (ref.sum(-1) < 0.5 * np.median(ref[obj].sum(-1)))
    assert shadow.sum() > 200  # the view holds the cast shadow
    assert noise < 0.04
    assert err(pix) < 0.025, (err(pix), noise)       # measured 1.0 % (noise 3.1 %)
    assert err(vert) > 2 * err(pix), (err(vert), err(pix))  # per vertex the edge is a ramp: 4.3 %
    # the umbra gets none of the sun, as in Mitsuba
    med = float(np.median(ref[obj].sum(-1)))
    core = shadow & (ref.sum(-1) < 0.01 * med)
    assert core.sum() > 100 and float(np.percentile(pix.rgb[core].sum(-1), 95)) < 0.01 * med


def test_unshadowed_equals_shadowed_where_nothing_blocks(shadow_scene):
    sc = shadow_scene
    eng = engine_for(sc, progress=False)
    se = for_engine(eng)
    sun = SharpLight.disc(SUN_DIR, SUN_RADIUS, power=(3, 2, 1))
    eye = np.asarray(sc.camera.origin)
    I = se.radiance(eye, [sun])
    (U,) = se.unshadowed(eye, [sun])
    dirs, W = se.weights(sun)
    _, C = se.cosines(sun)
    free = np.all(W == C, axis=1) & ~eng.buried
    assert free.sum() > 0.5 * sc.n_vertices and (~free).sum() > 50
    np.testing.assert_allclose(U[free], I[free], rtol=1e-5, atol=1e-7)
    assert np.all(U >= I - 1e-6)  # visibility only removes light
    assert (U[~free] > I[~free] + 1e-3).mean() > 0.5


def test_region_light_image_and_table(glossy_scene):
    sc = glossy_scene.with_camera(Camera(**{**glossy_scene.camera.__dict__, "resolution": (48, 48)}))
    h = 64
    img = np.zeros((h, 2 * h, 3))
    mask = np.zeros((h, 2 * h), bool)
    mask[8:14, 30:44] = True
    img[mask] = [30.0, 28.0, 25.0]
    img[10, 40] = [300.0, 280.0, 250.0]  # one bright pixel: the table repeats its cluster
    box = SharpLight.region_from_mask(img, mask, name="softbox")
    T = region_table(box, 512)
    assert T.shape == (512, 3)
    np.testing.assert_allclose(np.linalg.norm(T, axis=1), 1.0, atol=1e-5)
    assert np.max(T @ box.direction) > np.cos(box.radius) - 1e-6
    _, counts = np.unique(T.round(5), axis=0, return_counts=True)
    assert counts.max() > 4 * np.median(counts)
    eng = engine_for(sc, progress=False)
    L = Lighting.uniform(162, (1e-3,) * 3).with_sharp(box)
    pix = render_prt(sc, L, engine=eng, spp=16)
    vert = render_prt(sc, L, engine=eng, spp=16, pixel_shadows=False)
    obj = (pix.alpha > 0.999) & (vert.alpha > 0.999)
    # a lone convex sphere casts no shadow on itself: per pixel and per vertex agree
    rel = np.linalg.norm((pix.rgb - vert.rgb)[obj]) / np.linalg.norm(vert.rgb[obj])
    assert rel < 0.01, rel  # measured 0.15 %


def test_no_sharp_lights_keeps_the_vertex_image(shadow_scene):
    sc = shadow_scene
    eng = engine_for(sc, progress=False)
    L = Lighting.uniform(162, (0.5, 0.4, 0.3))
    a = render_prt(sc, L, engine=eng, spp=4)
    b = render_prt(sc, L, engine=eng, spp=4, pixel_shadows=False)
    np.testing.assert_array_equal(a.rgb, b.rgb)


GOLD_SPHERE = """name = "coarse_gold_sphere"
[mesh]
builtin = "sphere"
params = { subdivisions = 2, radius = 1.0 }
[materials.default]
type = "roughconductor"
distribution = "ggx"
alpha = 0.2
material = "Au"
[camera]
origin = [0.0, 0.6, 3.6]
target = [0.0, 0.0, 0.0]
fov = 40
resolution = [48, 48]
"""


def test_glossy_highlight_of_a_small_light_is_shaded_per_pixel(tmp_path):
    """A coarse (162-vertex) gold sphere under a 3 degree disc: the highlight is a peak between
    vertices that interpolated per-vertex radiance flattens; shaded at the pixel it is Mitsuba's."""
    from ibrush.geometry.scene import load_scene

    (tmp_path / "s.toml").write_text(GOLD_SPHERE)
    sc = load_scene(tmp_path / "s.toml")
    eng = engine_for(sc, progress=False)
    key = np.array([0.3, 0.5, 1.0]) / np.linalg.norm([0.3, 0.5, 1.0])
    L = Lighting.uniform(162, (1e-3,) * 3).with_sharp(SharpLight.disc(key, np.radians(3.0), power=(2, 2, 2)))
    pix = render_prt(sc, L, engine=eng, spp=16)
    vert = render_prt(sc, L, engine=eng, spp=16, pixel_shading=False)
    np.testing.assert_array_equal(pix.radiance, vert.radiance)  # the per-vertex radiance is unchanged
    ref, obj, noise, err = _against_mitsuba(sc, L, pix, 256)
    hi = obj & (ref.sum(-1) > 0.5 * ref[obj].sum(-1).max())
    assert hi.sum() >= 4  # the view holds the highlight
    peak = lambda r: float(r.rgb[hi].sum(-1).mean() / ref[hi].sum(-1).mean())  # noqa: E731
    assert err(pix) < 0.04, (err(pix), noise)  # measured 2.8 % (noise 4.3 %)
    assert err(vert) > 2 * err(pix), (err(vert), err(pix))  # 48 %: the peak at half its height
    assert abs(peak(pix) - 1) < 0.05 and abs(peak(vert) - 1) > 2 * abs(peak(pix) - 1), (peak(pix), peak(vert))


def test_pixel_shading_agrees_with_the_numpy_reference(glossy_scene):
    """The integrator's ``U_s`` (Dr.Jit BRDF lookups at the interpolated normal) against
    :func:`ibrush.engine.pixel_lights.unshadowed_at` at the pixel centres: a lone convex sphere, so
    ``v_s = 1`` and the image is ``U_s`` alone (dark lobes)."""
    from ibrush.engine.pixel_lights import part_brdfs, pixel_light, unshadowed_at
    from validation.metrics import pixel_geometry

    sc = glossy_scene.with_camera(Camera(**{**glossy_scene.camera.__dict__, "resolution": (48, 48)}))
    eng = engine_for(sc, progress=False)
    key = np.array([-0.4, 0.6, 1.0]) / np.linalg.norm([-0.4, 0.6, 1.0])
    sun = SharpLight.disc(key, np.radians(2.0), power=(3, 2, 1))
    pix = render_prt(sc, Lighting.uniform(162, (0.0,) * 3).with_sharp(sun), engine=eng, spp=16)
    geo = pixel_geometry(sc, sc.camera)
    want = unshadowed_at(geo.points[geo.hit], geo.normals[geo.hit], sc.camera.origin, geo.part[geo.hit],
                         [pixel_light(sun)], part_brdfs(eng))[:, 0]
    # inside the disc, away from the silhouette (a pixel's footprint there mixes sphere and background)
    inner = geo.hit & (pix.alpha > 0.999)
    inner[1:-1, 1:-1] &= inner[:-2, 1:-1] & inner[2:, 1:-1] & inner[1:-1, :-2] & inner[1:-1, 2:]
    got, w = pix.rgb[inner], want[inner[geo.hit]]
    assert inner.sum() > 500 and w.max() > 5 * np.median(w)  # the view holds the highlight
    rel = np.linalg.norm(got - w) / np.linalg.norm(w)
    assert rel < 0.01, rel  # measured 0.15 %
