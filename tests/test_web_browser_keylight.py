"""The Key light button in a real browser (headless Chromium via Playwright, ``ibrush serve statue``)."""
from __future__ import annotations

import pytest
from conftest import require_browser

pytestmark = pytest.mark.browser

require_browser()


def test_key_light_button_puts_a_sun_in_the_lighting(tmp_path):
    from validation.keylight_screenshot import run

    r = run(tmp_path / "keylight.png")
    assert r["errors"] == []
    sharp = r["lighting"].get("sharp", [])
    assert len(sharp) == 1 and sharp[0]["kind"] == "disc"
    assert "Key light" in r["toast"] and "° up" in r["toast"]
    assert (tmp_path / "keylight.png").stat().st_size > 10_000
    # the page shadow-maps the sun per pixel (the frame's sun section reached the viewer)
    import numpy as np

    assert r["viewer_sun"]["on"] == 1
    np.testing.assert_allclose(r["viewer_sun"]["dir"], sharp[0]["direction"], atol=1e-6)
    # the map casts the statue's shadow on the ground, and darkens nothing farther than 8 px from a
    # cast shadow by 3 levels or more over more than 0.5 % of the view (shadow acne: stripes on the
    # lit ground; what remains is the pedestal's attached shadow, 0.13 %)
    assert r["shadow"]["cast"] > 0.005, r["shadow"]
    assert r["shadow"]["acne"] < 0.005, r["shadow"]
    # the sixth stroke (mid-grey, on the lit side by brightness) marked as shadow in the stroke list:
    # its button cycles automatic -> lit -> shadow, and the page posts the explicit marks
    assert r["roles"] == ["lit/false", "lit/true", "shadow/true"]
    assert r["marked"] in r["request"]["shadow"] and r["marked"] not in r["request"]["lit"]
    assert len(r["request"]["lit"]) == 3 and len(r["request"]["shadow"]) == 3
