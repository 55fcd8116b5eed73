"""The imported env map and its mask groups in a real browser (issue 6, web): a bad map gives a
message in the page, *Env map…* fits the uploaded EXR, *Mask…* groups it, the preview shows the
groups with a legend of their scales, and painting changes the scales. Screenshot:
``results/web/20_env_groups.png`` (copied to docs/img/web-env-groups.png by hand)."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import require_browser
from pagetools import RESULTS, client_xy, drag, front_point, set_color, settle, shot, state

pytestmark = pytest.mark.browser

require_browser()


def make_files(tmp_path):
    from PIL import Image

    from ibrush.io.images import write_exr

    H, W = 64, 128
    v = (np.arange(H) + 0.5) / H
    img = np.zeros((H, W, 3), np.float32)
    img[:] = np.where(v[:, None, None] < 0.5, np.array([0.35, 0.55, 1.2]) * (1.2 - v[:, None, None]),
                      np.array([0.45, 0.35, 0.25]))
    img[10:18, 80:92] = (30.0, 26.0, 20.0)  # a sun
    write_exr(tmp_path / "sky.exr", img)
    m = np.zeros((H, W, 3), np.uint8)
    m[:H // 2] = (60, 120, 255)  # sky
    m[H // 2:] = (200, 140, 60)  # ground
    m[4:24, 72:100] = (255, 220, 0)  # the sun's region
    Image.fromarray(m).save(tmp_path / "regions.png")
    write_exr(tmp_path / "wide.exr", np.ones((16, 48, 3), np.float32))
    return tmp_path / "sky.exr", tmp_path / "regions.png", tmp_path / "wide.exr"


def test_20_import_env_and_mask_then_paint_group_scales(page, server, tmp_path):
    sky, mask, wide = make_files(tmp_path)
    before = state(page)
    # a map that is not 2:1: a clear message under the preview, the session unchanged
    page.set_input_files("#envmap-file", str(wide))
    page.wait_for_function("!document.getElementById('env-msg').hidden", timeout=20_000)
    assert "2:1" in page.inner_text("#env-msg")
    assert state(page)["lighting"] == before["lighting"] and state(page).get("env") is None
    assert page.is_disabled("#mask-button")

    page.set_input_files("#envmap-file", str(sky))
    # the import chooses 162 lobes here (issue 21): the sun holds 43 % of the power, the sky is smooth
    page.wait_for_function("window.ibrushApp.st.env && window.ibrushApp.st.lighting.n === 162", timeout=60_000)
    # the session's new state can reach the page (WebSocket) before the upload's HTTP reply ends the busy
    # indicator: wait for that reply, then the indicator must be gone and no error shown
    page.wait_for_function("document.getElementById('env-busy').hidden", timeout=20_000)
    assert page.is_hidden("#env-msg")
    # what the import kept is said under the preview (issue 21): the sun's region and the fit of the rest
    kept = page.inner_text("#env-kept")
    assert "sky.exr: 1 region(s) and 0 disc(s)" in kept, kept
    assert "162 L-SRBFs chosen (within the 1 % shading-error bound" in kept, kept
    page.set_input_files("#mask-file", str(mask))
    page.wait_for_function("window.ibrushApp.st.env.masked && window.ibrushEnv.overlay", timeout=30_000)
    settle(page)
    assert page.locator("#env-groups .sw").count() == 3
    # the preview shows the groups: hiding them changes the canvas
    grab = "Array.from(document.getElementById('latlong').getContext('2d').getImageData(0, 0, 256, 128).data)"
    with_groups = np.array(page.evaluate(grab))
    page.click("#show-groups")
    page.wait_for_timeout(400)
    without = np.array(page.evaluate(grab))
    assert np.abs(with_groups - without).mean() > 3
    page.click("#show-groups")

    # paint warm light on the front of the sphere: the group scales change
    st = state(page)
    cx, cy = client_xy(page, front_point(st))
    set_color(page, "#ff7a30")
    page.keyboard.press("b")
    drag(page, [(cx - 80 + 6 * i, cy + 5) for i in range(28)])
    page.wait_for_function("window.ibrushApp.st.strokes.length === 1 && "
                           "window.ibrushApp.st.env.groups.some((g) => g.scale.some((x) => Math.abs(x - 1) > 0.05))",
                           timeout=60_000)
    settle(page)
    st = state(page)
    assert st["last_solve"]["groups"] == 3
    assert "group scales" in page.inner_text("#solve-info")
    legend = page.inner_text("#env-groups")
    assert "3 groups" in legend and "×" in legend
    shot(page, "20_env_groups")
    page.locator("#lighting-group").screenshot(path=str(RESULTS / "20_env_groups_panel.png"))
    assert page.errors == []
