"""The page's shadow maps in a real browser (headless Chromium via Playwright, ``ibrush serve statue``):
two suns handed to the viewer, each with its own map (validation/page_shadows.py); an imported lamp
wider than 2 degrees shadow-mapped (validation/lamp_screenshot.py)."""
from __future__ import annotations

import pytest
from conftest import require_browser

pytestmark = pytest.mark.browser

require_browser()


def test_each_sun_casts_its_own_shadow_without_acne():
    from validation.page_shadows import run

    r = run(timings=False)
    assert r["errors"] == []
    small, wide = r["cast"]
    assert small > 0.003 and wide > 0.003, r  # each sun alone casts the statue's shadow on the ground
    # with both on, what either darkens alone is darkened (two maps, not one): within 15 % of the union
    assert r["both"] > 0.85 * r["union"], r
    # the 1.5 deg sun's penumbra is wider than the 0.27 deg one's (the filter follows the angular radius)
    assert r["penumbra_px"][1] > 1.5 * r["penumbra_px"][0], r
    assert max(r["acne"]) < 0.005, r  # nothing darkened far from a cast shadow (see test_web_browser_keylight)


def test_a_lamp_wider_than_two_degrees_casts_a_per_pixel_shadow(tmp_path):
    """An imported map whose lamp comes out as a 4.2-degree disc (validation/lamp_screenshot.py): before,
    only lights up to 2 degrees were shadow-mapped and its shadow was per vertex; now it is one shadow map
    filtered over its own radius."""
    import numpy as np

    from validation.lamp_screenshot import run

    r = run(tmp_path / "lamp.png")
    assert r["errors"] == []
    (kind, radius), = r["sharp"]
    assert radius > 2.0, r
    (d, mapped), = r["shadow_mapped"]
    assert mapped == pytest.approx(radius, rel=1e-4), r
    assert np.linalg.norm(d) == pytest.approx(1.0, abs=1e-5)
    assert r["shadow"]["cast"] > 0.01, r  # the statue's shadow on the ground, darkened per pixel by the map
    # a lit surface is not darkened far from the cast shadow; the bound is twice the sun's (the acne
    # measure also counts the faint end of this light's wide penumbra beyond 8 px: 0.46 % measured)
    assert r["shadow"]["acne"] < 0.01, r
