"""The page's shadow maps in a real browser (headless Chromium via Playwright, ``ibrush serve statue``):
two suns handed to the viewer, each with its own map (validation/page_shadows.py)."""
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
