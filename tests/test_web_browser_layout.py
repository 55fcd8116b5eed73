"""Issue 23's small page items in a real browser (headless Chromium): the "Start from preset…"
drop-down shows its text at 1280 and 1600 px wide windows (it was squeezed to 32 px by the buttons
beside it). Screenshots in results/web/."""
from __future__ import annotations

import pytest
from conftest import require_browser
from pagetools import RESULTS, shot

pytestmark = pytest.mark.browser

require_browser()


@pytest.mark.parametrize("width", [1280, 1600])
def test_the_preset_drop_down_shows_its_text(page, width):
    page.set_viewport_size({"width": width, "height": 800})
    page.wait_for_timeout(200)
    box = page.evaluate("""(() => { const s = document.getElementById('preset');
        const r = s.getBoundingClientRect(); const m = document.createElement('span');
        m.style.font = getComputedStyle(s).font; m.style.position = 'absolute'; m.style.visibility = 'hidden';
        m.textContent = s.options[0].textContent; document.body.appendChild(m);
        const w = m.getBoundingClientRect().width; m.remove();
        return {width: r.width, text: w, right: r.right,
                group: document.getElementById('lighting-group').getBoundingClientRect().right}; })()""")
    RESULTS.mkdir(parents=True, exist_ok=True)
    shot(page, f"issue23-preset-{width}")
    assert box["width"] >= box["text"] + 12, box  # the text and the arrow fit
    assert box["right"] <= box["group"] + 1, box  # and it stays inside its panel


def test_the_pre_paint_warning_leaves_the_colour_swatch_alone(page):
    """The warning under the colour row takes its own line: the swatch keeps its size (it was squashed
    beside a long warning)."""
    page.set_viewport_size({"width": 1280, "height": 800})
    size = "(() => { const r = document.getElementById('swatch').getBoundingClientRect(); return [r.width, r.height]; })()"
    before = page.evaluate(size)
    page.evaluate("""(() => { const w = document.getElementById('hdr-warning'); w.hidden = false;
        w.textContent = 'Warning: this color is 40x as bright as the model is there now (+5.3 EV): the lighting will '
                      + 'brighten by about that much'; })()""")
    page.wait_for_timeout(100)
    shot(page, "issue23-warning-swatch")
    after = page.evaluate(size)
    page.evaluate("document.getElementById('hdr-warning').hidden = true")
    assert after == before and before[0] >= 20, (before, after)
