"""The page against Mitsuba (issue 22), in a real browser (headless Chromium via Playwright): the 3-D
view's linear frame read back as floats before the tone map and Mitsuba's render of the scene the page
exports, at the same camera and resolution (validation/page_mitsuba.py). The figures are relRMSE over
the object pixels, noise-corrected; docs/web-app.md ("The page against Mitsuba") gives them at 256 px."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import require_browser

pytestmark = [pytest.mark.browser, pytest.mark.slow]

require_browser()

#: each case's bound at 128 px (4 x 4 samples per pixel in the page, 2 x 256 spp in Mitsuba): about 1.5 x
#: what it measured there (key light 1.67 % since the pedestal rim's rays start above the ground,
#: ibrush.geometry.ray_origins, 4.0 % before; multi-scale 2.5 % since its fine lobes are 6 shadow-mapped
#: parts, per vertex it was bound at 7.5 %; glossy 4.6 %). At 256 px and 2 x 512 spp (docs/web-app.md) they
#: are 1.75 %, 2.7 %, 2.9 % against the 3 % target. With the suns' U per vertex the glossy case was 9.0 % at
#: 256 px (its bound was 13 %). A misregistered camera or a mirrored frame gives tens of percent.
BOUNDS = {"keylight": 0.025, "multiscale": 0.037, "glossy": 0.07}


@pytest.mark.parametrize("case", ["keylight", "multiscale", "glossy"])
def test_page_linear_frame_against_mitsuba(case):
    from validation.page_mitsuba import measure

    r = measure(case, long_side=128, spp=256)
    print(r)
    assert r["errors"] == [], r
    assert r["object_pixels"] > 2000, r  # the two images overlap: same camera, same frame orientation
    # the readback is the linear frame, not the tone-mapped one: the mean over the object within 5 %
    np.testing.assert_allclose(r["mean_ratio_rgb"], 1.0, atol=0.05, err_msg=str(r))
    assert r["rel_rmse_corrected"] < BOUNDS[case], r
