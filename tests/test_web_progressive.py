"""A scene opens in steps (issue 26, ibrush.web.runtime): the mesh and an unshadowed preview frame before
the session is ready, then a session on coarse visibility that already paints, then the full engine under
the same session (strokes and history kept). Each step is held open by a gate on the loader's work, so
what the page gets in between is checked, not raced."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from apptools import next_frame, paint, serve_app, wait_ready

from ibrush.web import runtime


def _until(fn, timeout=60.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = fn()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError("timed out")


@pytest.fixture()
def gates(monkeypatch):
    """The loader finds no stored visibility (as on a first open) and two gates: ``coarse`` holds the coarse
    cast (the session cannot be ready), ``full`` the full one (the session stays on coarse visibility)."""
    g = {"coarse": threading.Event(), "full": threading.Event()}
    coarse, full = runtime.coarse_visibility, runtime.compute_visibility

    def held_coarse(*a, **k):
        assert g["coarse"].wait(60)
        return coarse(*a, **k)

    def held_full(*a, cached_only=False, **k):
        if cached_only:
            return None
        assert g["full"].wait(60)
        return full(*a, **k)

    monkeypatch.setattr(runtime, "coarse_visibility", held_coarse)
    monkeypatch.setattr(runtime, "compute_visibility", held_full)
    yield g
    for e in g.values():
        e.set()


def test_preview_then_coarse_then_full(tmp_path, gates):
    with serve_app(tmp_path / "sessions") as c:
        sid = c.post("/api/sessions", json={"scene": "builtin:sphere"}).json()["id"]
        with c.websocket_connect(f"/api/sessions/{sid}/ws") as ws:
            st = _until(lambda: (lambda s: s if (s.get("progress") or {}).get("mesh_hash") else None)(
                c.get(f"/api/sessions/{sid}").json()))
            assert not st["ready"] and st["progress"]["camera"]["fov"] > 0
            r = c.get(f"/api/sessions/{sid}/mesh")  # served before the session is ready
            assert r.status_code == 200 and r.headers["x-mesh-hash"] == st["progress"]["mesh_hash"]
            pre = next_frame(ws, limit=10_000)  # after the progress messages (one per 0.1 s)
            assert pre["flags"] & 2 and pre["n"] == int.from_bytes(r.content[4:8], "little")
            assert (pre["radiance"] > 0).any() and np.isfinite(pre["radiance"]).all()
            assert c.post(f"/api/sessions/{sid}/undo").status_code == 409  # still not ready: refused
            gates["coarse"].set()
            st = wait_ready(c, sid, 60, refined=False)
            assert st["scene"]["refining"] and st["progress"]["refining"]
            s = c.app.state.ibrush.sessions[sid]
            assert s.loaded.engine.visibility.factor == 4
            stroke = paint(c, sid, st)  # the coarse session paints
            coarse_rad = s.radiance().copy()
            full_mesh = c.get(f"/api/sessions/{sid}/mesh").content  # the same mesh, the parts' BRDFs after it
            assert full_mesh.startswith(r.content) and len(full_mesh) > len(r.content)
            gates["full"].set()
            st = _until(lambda: (lambda s: s if not s["scene"]["refining"] else None)(
                c.get(f"/api/sessions/{sid}").json()))
        assert s.loaded.engine.visibility.factor == 1 and not s.loaded.refining
        assert [x["id"] for x in st["strokes"]] == [stroke] and st["can_undo"]
        full_rad = s.radiance()
        assert not np.array_equal(full_rad, coarse_rad)  # rebuilt from the new engine, not the cached frame
        assert np.linalg.norm(full_rad - coarse_rad) < 0.1 * np.linalg.norm(full_rad)
        # a session opened now starts on the full engine directly
        sid2 = c.post("/api/sessions", json={"scene": "builtin:sphere"}).json()["id"]
        assert not wait_ready(c, sid2, 60)["scene"]["refining"]
