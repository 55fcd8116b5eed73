"""The Key light button in a real browser (headless Chromium via Playwright, ``ibrush serve statue``)."""
from __future__ import annotations

from pathlib import Path

import pytest

pytestmark = pytest.mark.browser
ROOT = Path(__file__).resolve().parents[1]

if not Path("/usr/bin/chromium").exists():
    pytest.skip("/usr/bin/chromium is not installed (make setup installs Debian's chromium)", allow_module_level=True)
pytest.importorskip("playwright.sync_api", reason="the PyPI 'playwright' package is not installed")
if not (ROOT / "ibrush" / "web" / "node_modules" / "three" / "build" / "three.module.js").exists():
    pytest.skip("three.js is not installed in ibrush/web/node_modules", allow_module_level=True)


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
    # the sixth stroke (mid-grey, on the lit side by brightness) marked as shadow in the stroke list:
    # its button cycles automatic -> lit -> shadow, and the page posts the explicit marks
    assert r["roles"] == ["lit/false", "lit/true", "shadow/true"]
    assert r["marked"] in r["request"]["shadow"] and r["marked"] not in r["request"]["lit"]
    assert len(r["request"]["lit"]) == 3 and len(r["request"]["shadow"]) == 3
