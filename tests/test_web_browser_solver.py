"""The Solver menu in a real browser (headless Chromium via Playwright, ``ibrush serve statue``)."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import require_browser

pytestmark = pytest.mark.browser

require_browser()


def test_solver_menu_re_solves_with_the_multiscale_solver(tmp_path):
    from validation.solver_screenshot import run

    r = run(tmp_path)
    assert r["errors"] == []
    paper, multi = r["states"]
    assert paper["solver"] == "paper" and multi["solver"] == "multiscale"
    assert multi["lighting"]["n_base"] == 804 and multi["lighting"]["sharp"] == 1
    assert "+ 1 sharp" in r["lobe_count_text"]
    res = [np.median([s["residual"] for s in st["strokes"] if s.get("residual") is not None]) for st in r["states"]]
    assert res[1] < 0.5 * res[0]          # a cast shadow asked for: only the fine lobes can make it
    assert (tmp_path / "web-solver-multiscale.png").stat().st_size > 10_000
