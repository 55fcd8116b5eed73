"""The page draws the model before its session is ready (issue 26): while the scene's visibility is
held back (a gate on the loader's coarse cast, the server in this process), the page shows the mesh under
its unshadowed preview radiance with the progress bar moved to a corner; released, the session gets ready
on the same page. Screenshots in results/web/preview_*.png."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from conftest import require_browser
from pagetools import RESULTS, patch, shot

from ibrush.web import runtime

pytestmark = pytest.mark.browser

require_browser()


@pytest.fixture()
def gated(tmp_path, monkeypatch):
    """``(url, gate)``: the app on ``builtin:sphere`` served by uvicorn in a thread; its loader finds no
    stored visibility and waits for ``gate`` before the coarse cast."""
    import uvicorn

    from ibrush.web.bench import free_port
    from ibrush.web.catalog import SceneCatalog
    from ibrush.web.server import create_app

    gate = threading.Event()
    coarse, full = runtime.coarse_visibility, runtime.compute_visibility

    def held(*a, **k):
        assert gate.wait(60)
        return coarse(*a, **k)

    monkeypatch.setattr(runtime, "coarse_visibility", held)
    monkeypatch.setattr(runtime, "compute_visibility",
                        lambda *a, cached_only=False, **k: None if cached_only else full(*a, **k))
    port = free_port()
    srv = uvicorn.Server(uvicorn.Config(create_app(SceneCatalog(), tmp_path / "sessions", "builtin:sphere"),
                                       host="127.0.0.1", port=port, log_level="warning"))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    t0 = time.monotonic()
    while not srv.started and time.monotonic() - t0 < 30:
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}", gate
    gate.set()
    srv.should_exit = True
    th.join(10)


def test_the_model_is_drawn_before_the_session_is_ready(context, gated):
    url, gate = gated
    RESULTS.mkdir(parents=True, exist_ok=True)
    pg = context.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(url + "/")
    pg.wait_for_function("document.body.dataset.preview === '1'", timeout=60_000)
    assert not pg.evaluate("window.ibrushApp.st.ready") and not pg.evaluate("window.ibrushStats.ready")
    assert "corner" in pg.get_attribute("#loading", "class")  # the bar no longer covers the view
    assert "visibility" in pg.inner_text("#loading-text")
    img = shot(pg, "preview_unshadowed")
    box = pg.locator("#view3d").bounding_box()
    centre = patch(img, box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    background = patch(img, box["x"] + 30, box["y"] + 60)
    assert np.abs(centre - background).sum() > 60, (centre, background)  # the sphere is drawn, lit
    gate.set()
    pg.wait_for_function("window.ibrushStats.ready", timeout=60_000)
    pg.wait_for_function("document.getElementById('loading').hidden", timeout=60_000)
    shot(pg, "preview_then_ready")
    # the preview's mesh had no BRDFs; the ready session's payload brings them (the sphere: one Lambertian part,
    # so its suns are shaded at the pixel, slot -1, not left per vertex)
    pg.wait_for_function("window.ibrushViewer.partRows.length > 0", timeout=30_000)
    rows = pg.evaluate("Array.from(window.ibrushViewer.partRows)")
    assert len(rows) == 4 and rows[3] == -1 and min(rows[:3]) > 0, rows
    assert errors == []
    pg.close()
