"""The import chooses its L-SRBF count (issue 21, ibrush/lighting/lobe_count.py): the first of 162 / 642 /
2562 whose fit of the smooth remainder meets the shading-error bound, and says which and what it cost."""
import numpy as np

from ibrush.geometry import sphere
from ibrush.lighting.envmap import import_image
from ibrush.lighting.lobe_count import PROXY_BOUND, shading_error

H = 32


def _dirs():
    return sphere.latlong_pixel_directions(H, 2 * H)


def smooth_sky():
    """A sky brightening towards the zenith: smooth enough for 162 lobes."""
    return np.repeat(1.0 + 0.5 * _dirs()[..., 2:3], 3, -1).astype(np.float32)


def glows():
    """Six soft glows (bandwidth 30, about 15 degrees wide) over a flat sky: no sharp light, but a
    smooth part that 162 lobes cannot follow (a glossy surface sees the misfit)."""
    d = _dirs()
    c = np.random.default_rng(3).normal(size=(6, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    g = sum(np.exp(30.0 * (d @ ci - 1.0)) for ci in c)
    return np.repeat(1.0 + 3.0 * g[..., None], 3, -1).astype(np.float32)


def test_a_smooth_map_keeps_162_lobes_and_says_so():
    env, info = import_image(smooth_sky(), split=False, fit_height=H, counts=(162, 642))
    ch = info["count_choice"]
    assert ch["chosen"] == 162 == env.base.n == info["count"]
    assert ch["met"] and [t["count"] for t in ch["tried"]] == [162]
    assert ch["tried"][0]["proxy"] <= PROXY_BOUND and ch["seconds"] > 0
    assert "162 L-SRBFs chosen" in info["summary"]


def test_a_map_whose_smooth_part_needs_more_lobes_gets_more():
    env, info = import_image(glows(), split=False, fit_height=H, counts=(162, 642))
    ch = info["count_choice"]
    assert [t["count"] for t in ch["tried"]] == [162, 642]
    assert ch["tried"][0]["proxy"] > PROXY_BOUND >= ch["tried"][1]["proxy"]
    assert ch["chosen"] == 642 == env.base.n and ch["met"]
    assert "642 L-SRBFs chosen" in info["summary"] and "162: " in info["summary"]


def test_a_named_count_is_kept_without_a_choice():
    env, info = import_image(glows(), split=False, fit_height=H, count=162)
    assert env.base.n == 162 and "count_choice" not in info


def test_the_proxy_is_zero_for_an_exact_fit_and_scales_with_the_misfit():
    img = glows().astype(np.float64)
    assert shading_error(img, img, img, H)["proxy"] == 0.0
    e1 = shading_error(img * 1.01, img, img, H)
    e2 = shading_error(img * 1.02, img, img, H)
    # a uniform 1 % excess is 1 % of the shading under both kernels
    assert abs(e1["diffuse"] - 0.01) < 1e-4 and abs(e1["glossy"] - 0.01) < 1e-4
    assert abs(e2["proxy"] - 2 * e1["proxy"]) < 1e-4
