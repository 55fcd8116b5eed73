"""The smooth part's occlusion corrected at the pixel (ibrush.engine.pixel_shadows, "The smooth part")."""
import numpy as np
import pytest

from ibrush.engine.pipeline import engine_for, render_prt
from ibrush.engine.pixel_lights import smooth_table
from ibrush.geometry.builtin import ground_plane
from ibrush.geometry.camera import Camera
from ibrush.geometry.sphere import cubemap_directions
from ibrush.geometry.scene import build_scene
from ibrush.io.mitsuba_scene import reference_dict, render
from ibrush.lighting.model import SUN_RADIUS, Lighting, SharpLight
from ibrush.core.tonemap import luminance

KEY = np.array([0.5, 1.0, 0.4]) / np.linalg.norm([0.5, 1.0, 0.4])
SUN = np.array([-0.6, 1.0, -0.5]) / np.linalg.norm([-0.6, 1.0, -0.5])


@pytest.fixture(scope="module")
def plate_scene():
    """An 80 cm plate floating 60 cm above a 4 m ground of 1 m cells (32 triangles): the plate's shadow
    under a lobe falls across ground triangles larger than itself, so per vertex it is a faint ramp."""
    g = ground_plane(size=4.0, resolution=4)
    pv = np.array([[-0.4, 0.6, -0.4], [0.4, 0.6, -0.4], [0.4, 0.6, 0.4], [-0.4, 0.6, 0.4]])
    pf = np.array([[0, 2, 1], [0, 3, 2]])
    return build_scene(name="plate", raw_parts=[("ground", *g), ("plate", pv, pf)],
                       camera=Camera(origin=(1.2, 2.2, 2.4), target=(-0.3, 0.2, -0.2), fov=50, resolution=(64, 64)))


def _lighting():
    """A dim sky, one 642-grid lobe of 5 toward ``KEY`` and a weak sun (so the image takes the per-pixel path)."""
    L = Lighting.uniform(642, (0.01,) * 3)
    L.coeffs[np.argmax(L.centres @ KEY)] = (5.0, 5.0, 5.0)
    return L.with_sharp(SharpLight.disc(SUN, SUN_RADIUS, power=(0.2,) * 3))


def test_smooth_table_is_equal_power_and_sums_to_the_lobes():
    L = _lighting()
    t = smooth_table(L)
    y = np.asarray(luminance(t.power), np.float64)
    np.testing.assert_allclose(y, y.mean(), rtol=1e-4)                      # every entry the same luminous power
    np.testing.assert_allclose(t.power.sum(0), L.smooth_power(), rtol=0.01)  # and all of them the lobes' power
    # drawn where the power is: the entries within 25 degrees of the lobe hold the power that cone holds
    d, w = cubemap_directions(128)
    Ld = np.asarray(luminance(np.maximum(L.evaluate_smooth(d), 0.0)), np.float64) * w
    share = Ld[d @ KEY > np.cos(np.radians(25))].sum() / Ld.sum()
    assert 0.3 < share < 0.7
    assert abs(float(np.mean(t.dirs @ KEY > np.cos(np.radians(25)))) - share) < 0.01
    assert smooth_table(Lighting.uniform(162, (0.0,) * 3)) is None


def test_lobe_shadow_on_coarse_ground_matches_mitsuba(plate_scene):
    sc = plate_scene
    eng = engine_for(sc, progress=False)
    L = _lighting()
    on = render_prt(sc, L, engine=eng, spp=16)
    off = render_prt(sc, L, engine=eng, spp=16, pixel_occlusion=False)
    np.testing.assert_array_equal(on.radiance, off.radiance)   # the per-vertex radiance is unchanged
    r1, r2 = (render(reference_dict(sc, L, spp=256, seed=s, env_height=64)) for s in (1, 2))
    ref = 0.5 * (r1[..., :3] + r2[..., :3])
    obj = (r1[..., 3] > 0.999) & (r2[..., 3] > 0.999) & (on.alpha > 0.999)
    shadow = obj & (ref.sum(-1) < 0.5 * np.median(ref[obj].sum(-1)))
    assert shadow.sum() > 30   # the view holds the plate's shadow

    def err(img, m):
        return float(np.linalg.norm((img.rgb - ref)[m]) / np.linalg.norm(ref[m]))

    noise = float(np.linalg.norm((r1 - r2)[..., :3][shadow]) / np.linalg.norm((r1 + r2)[..., :3][shadow]))
    # measured: the shadow 17 % (reference noise there ~8 %) against 58 % per vertex; all pixels 5.8 % vs 8.1 %
    assert err(off, shadow) > 0.4, err(off, shadow)
    assert err(on, shadow) < max(0.3, 3 * noise), (err(on, shadow), noise)
    assert err(on, obj) < err(off, obj), (err(on, obj), err(off, obj))
    # on the plate (nothing above it or its vertices) the correction is 0: the pixels are unchanged
    H, W = sc.camera.height, sc.camera.width
    cols, rows = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    o, d = sc.camera.pixel_rays(cols.ravel(), rows.ravel())
    hit = o + ((0.6 - o[:, 1]) / d[:, 1])[:, None] * d
    plate = ((np.abs(hit[:, 0]) < 0.35) & (np.abs(hit[:, 2]) < 0.35)).reshape(H, W) & obj
    assert plate.sum() > 100
    np.testing.assert_allclose(on.rgb[plate], off.rgb[plate], rtol=1e-4, atol=1e-7)
