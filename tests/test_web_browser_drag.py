"""Issue 23: dragging a stroke in the page keeps its shape on a scan. Headless Chromium (Playwright) on
``ibrush serve`` of the Stanford bunny scan (``bun_zipper_res2.ply``: 8k vertices, 94 components,
non-manifold edges); a straight stroke painted with the diffuse brush by a real mouse drag, selected and
dragged down the body with the select tool (:mod:`validation.drag_shape`). It used to come back J-shaped
(the walk re-traced each edge geodesically with the original turning angles: 1.2 brush radii from the
original moved by the offset for this stroke and drag, 6.9 for a stroke twice as long). Screenshots:
``results/web/23_drag_on_a_scan_before.png`` and ``23_drag_on_a_scan.png``."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import require_browser
from pagetools import RESULTS

pytestmark = pytest.mark.browser

require_browser()


def test_a_straight_stroke_dragged_on_a_scan_stays_straight():
    from validation.drag_shape import MESH, run

    if not MESH.exists():
        pytest.skip(f"{MESH} is not here")
    RESULTS.mkdir(parents=True, exist_ok=True)
    r = run(RESULTS / "23_drag_on_a_scan.png")
    assert r["errors"] == []
    assert np.linalg.norm(r["offset"]) > 4 * r["radius"]  # a real drag, several brush radii
    assert len(r["after"]) == len(r["before"]) > 10
    assert r["frechet"] <= r["radius"], r  # the original moved by the drag offset, within the brush radius
    assert (RESULTS / "23_drag_on_a_scan.png").stat().st_size > 10_000
