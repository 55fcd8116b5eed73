"""Bounded work, honest failures (issue 27): a request that cannot be done in bounded work is refused
before it starts, with a 4xx naming the limit; an action stopped past its deadline or at shutdown
changes nothing; a failed save changes nothing and says so."""
from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import on_model, open_session, serve_app  # noqa: E402
from apptools import session_state as _state  # noqa: E402

SCENE = "builtin:sphere"


@pytest.fixture(scope="module")
def client(session_root):
    with serve_app(session_root, SCENE, raise_server_exceptions=False) as c:
        yield c


def _facing_away(cam: dict) -> dict:
    """The page camera turned round: same origin, looking the other way (the model behind it)."""
    o, t = np.array(cam["origin"], float), np.array(cam["target"], float)
    return {**cam, "target": (2 * o - t).tolist()}


@pytest.mark.parametrize("apart", [1.0, 1e-6, 6.1e-5])
def test_a_stroke_behind_its_camera_is_a_quick_400(client, apart):
    """Points behind the camera made a pixel brush ~1e-12 world units wide: the densified polyline
    was endless (MemoryError at 1.0 apart, 31 s with the session locked at 1e-6)."""
    sid, st = open_session(client, SCENE)
    p, _, _ = on_model(client, st, [(0.5, 0.5)])
    from ibrush.strokes.surface import surface_index

    scene = client.app.state.ibrush.loader.get(st["scene_id"]).scene
    q = surface_index(scene).closest_points([p[0] + apart * np.array([1.0, 0.0, 0.0])])[0][0]
    before = _state(client, sid)
    r = client.post(f"/api/sessions/{sid}/strokes", json={
        "brush": "diffuse", "color": {"srgb": [1, 0.2, 0.1]}, "radius": 20,
        "points": [{"p": p[0].tolist()}, {"p": q.tolist()}], "camera": _facing_away(st["camera"])})
    assert r.status_code == 400, r.text  # refused before any brush sample is made (the time: validation/bounded.py)
    assert "behind the camera" in r.json()["error"]
    assert _state(client, sid) == before


def test_a_stroke_over_the_brush_sample_limit_is_a_quick_400_naming_it(client):
    """The smallest brush (0.5 px) on the widest canvas, zig-zagging across the model: every point is
    seen, but the densified polyline would be hundreds of thousands of samples."""
    from ibrush.strokes.painting import MAX_BRUSH_SAMPLES

    sid, st = open_session(client, SCENE)
    cam = {**st["camera"], "width": 8192, "height": 8192}
    p, _, _ = on_model(client, {**st, "camera": cam}, [(0.3, 0.5), (0.7, 0.5)])
    zigzag = [{"p": p[i % 2].tolist()} for i in range(40)]
    before = _state(client, sid)
    r = client.post(f"/api/sessions/{sid}/strokes", json={
        "brush": "diffuse", "color": {"srgb": [1, 0.2, 0.1]}, "radius": 0.5, "points": zigzag, "camera": cam})
    assert r.status_code == 400, r.text
    assert f"{MAX_BRUSH_SAMPLES:,}" in r.json()["error"] and "larger brush" in r.json()["error"]
    assert _state(client, sid) == before


def test_densify_counts_before_it_allocates():
    from ibrush.core.errors import IbrushError
    from ibrush.strokes.painting import densify

    with pytest.raises(IbrushError, match="needs 1,000,000,000,001 brush samples .* over the limit of 50,000"):
        densify(np.array([[0.0, 0, 0], [1.0, 0, 0]]), 1e-12)  # counted, not made (1e12 samples: 24 TB)
    # under the limit it is what it was: consecutive points at most `spacing` apart, ends kept
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 2.0, 0]])
    d, src = densify(pts, [0.1, 0.3, 0.3])
    assert np.allclose(d[0], pts[0]) and np.allclose(d[-1], pts[-1])
    assert np.linalg.norm(np.diff(d, axis=0), axis=1).max() <= 0.3 + 1e-12
    assert len(d) == 1 + 10 + 7 and list(src) == [0] + [0] * 10 + [1] * 7


def test_an_action_past_its_deadline_is_a_503_and_changes_nothing(tmp_path):
    """No request holds a session's lock past the app's ``action_seconds``: here none at all."""
    with serve_app(tmp_path, SCENE, raise_server_exceptions=False, action_seconds=0.0) as c:
        sid, st = open_session(c, SCENE)
        p, _, _ = on_model(c, st, [(0.5, 0.5)])
        before = _state(c, sid)
        r = c.post(f"/api/sessions/{sid}/strokes", json={
            "brush": "diffuse", "color": {"srgb": [1, 0.2, 0.1]}, "radius": 20, "points": [{"p": p[0].tolist()}],
            "camera": st["camera"]})
        assert r.status_code == 503, r.text
        assert "longer than the 0 s an action may take" in r.json()["error"] and r.headers["Retry-After"]
        assert _state(c, sid) == before


def test_an_env_map_import_stopped_by_its_deadline_or_the_shutdown_is_a_503_and_changes_nothing(tmp_path):
    """The import decodes, splits and fits before it takes the session's lock, within the app's
    ``import_seconds`` (here none at all) and until the server shuts down: stopped at a checkpoint,
    it answers 503 with Retry-After and neither the session nor its folder has changed."""
    from apptools import sky_exr

    from ibrush.core import cancel

    exr, _ = sky_exr(tmp_path, H=64)
    for seconds, said in [(0.0, "importing the environment map took longer than the 0 s"), (120.0, "shutting down")]:
        with serve_app(tmp_path / f"sessions-{seconds:g}", SCENE, raise_server_exceptions=False,
                       import_seconds=seconds) as c:
            sid, _ = open_session(c, SCENE)
            folder = tmp_path / f"sessions-{seconds:g}" / sid
            before, files = _state(c, sid), _files(folder)
            if seconds:
                cancel.shutdown()
            try:
                r = c.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("sky.exr", exr)})
            finally:
                cancel.reset_shutdown()
            assert r.status_code == 503 and said in r.json()["error"] and r.headers["Retry-After"], r.text
            assert _state(c, sid) == before and _files(folder) == files
            if seconds:  # the same upload once the flag is down: imported (what stopped it was the flag)
                assert c.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("sky.exr", exr)}).status_code == 200
                assert _state(c, sid) != before


def test_sigterm_stops_the_server_within_5_s_mid_request(tmp_path):
    """An env-map export at the work budget (~25 s on 2 cores) is in flight when SIGTERM comes: the
    server stops long before it would have finished."""
    import signal
    import threading

    import httpx

    from validation.web_soak import Server

    srv = Server(tmp_path / "sessions", SCENE).start()
    try:
        http = httpx.Client(base_url=srv.url, timeout=120)
        sid = http.post("/api/sessions", json={"scene": SCENE}).json()["id"]
        for _ in range(600):
            if http.get(f"/api/sessions/{sid}").json().get("ready"):
                break
            time.sleep(0.1)
        answers = []
        t = threading.Thread(target=lambda: answers.append(
            http.get(f"/api/sessions/{sid}/export/env.exr", params={"height": 2048})), daemon=True)
        t.start()
        time.sleep(2.0)
        assert t.is_alive(), answers and answers[0].text  # the export is still working
        t0 = time.monotonic()
        srv.proc.send_signal(signal.SIGTERM)
        try:
            srv.proc.wait(20)
        except Exception:
            pass
        took = time.monotonic() - t0
        # well before the export would have finished (the 5 s target is measured by validation/bounded.py)
        assert srv.proc.poll() is not None and took < 10.0, took
        t.join(5)
        # answered before the server went: a 503 saying why when the export met a checkpoint; on a machine
        # so loaded that it did not within the server's 3 s wait (encoding the EXR has none), uvicorn's 500
        if answers and answers[0].status_code != 500:
            assert answers[0].status_code == 503 and "shutting down" in answers[0].json()["error"], answers[0].text
    finally:
        srv.kill9()


# ----------------------------------------------------------------------------- a full disk
class FullDisk:
    """ENOSPC injected into every file written under ``root`` while :attr:`full` (no root needed):
    the temporary file of an atomic write is made, writing its bytes fails, as on a full disk."""

    def __init__(self, monkeypatch, root, only=None):
        """``only(path)``: which writes fail (default every one under ``root``)."""
        import errno
        import pathlib

        self.full = False
        self.refused = 0
        write = pathlib.Path.write_bytes
        root = str(root)

        def write_bytes(path, data):
            if self.full and str(path).startswith(root) and (only is None or only(path)):
                self.refused += 1
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
            return write(path, data)
        monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)


def _files(folder):
    return sorted(p.name for p in folder.iterdir())


def _on_disk(folder) -> int:
    from ibrush.web.state import read_session_header

    return read_session_header(folder / "session.json")["strokes"]


def test_a_full_disk_undoes_the_change_says_so_and_leaves_no_orphan(tmp_path, monkeypatch):
    disk = FullDisk(monkeypatch, tmp_path)
    with serve_app(tmp_path, SCENE, raise_server_exceptions=False) as c:
        sid, st = open_session(c, SCENE)
        p, _, _ = on_model(c, st, [(0.4, 0.5), (0.5, 0.5), (0.6, 0.5)])
        folder = tmp_path / sid

        def stroke(i):
            return c.post(f"/api/sessions/{sid}/strokes", json={
                "brush": "diffuse", "color": {"srgb": [1, 0.2, 0.1]}, "radius": 12,
                "points": [{"p": p[i].tolist()}], "camera": st["camera"]})

        assert stroke(0).status_code == 200 and stroke(1).status_code == 200
        before, files = _state(c, sid), _files(folder)
        disk.full = True
        r = stroke(2)
        assert r.status_code == 507, r.text
        e = r.json()["error"]
        assert "disk is full" in e and "undone" in e and "Errno" not in e
        assert _state(c, sid) == before  # memory = disk: 2 strokes, not 3
        assert len(before["strokes"]) == _on_disk(folder) == 2
        assert _files(folder) == files  # no orphan generation
        for method, path, body in [("post", "undo", None), ("put", "tonemap", {"key": 0.3}),
                                   ("put", "camera", {"camera": {**st["camera"], "fov": 30.0}})]:
            r = getattr(c, method)(f"/api/sessions/{sid}/{path}", json=body)
            assert r.status_code == 507, (path, r.text)
            assert _state(c, sid) == before and _files(folder) == files
        assert disk.refused >= 4
        shown = c.get(f"/api/sessions/{sid}").json()
        assert shown["saved"] is False and any("read-only" in w for w in shown["warnings"])
        disk.full = False  # space again: saving resumes
        assert stroke(2).status_code == 200
        assert len(_state(c, sid)["strokes"]) == _on_disk(folder) == 3
        assert c.get(f"/api/sessions/{sid}").json()["saved"] is True

    # a restart on the full disk: the session opens (read-only, saying so) instead of never being ready
    disk.full = True
    with serve_app(tmp_path, SCENE, raise_server_exceptions=False) as c:
        from apptools import wait_ready

        files = _files(folder)
        shown = wait_ready(c, sid, timeout=120)
        assert len(shown["strokes"]) == 3 and shown["saved"] is False
        assert any("disk is full" in w and "read-only" in w and "undone" not in w for w in shown["warnings"])
        r = c.post(f"/api/sessions/{sid}/undo")
        assert r.status_code == 507 and len(_state(c, sid)["strokes"]) == 3
        assert _files(folder) == files
        disk.full = False
        r = c.post(f"/api/sessions/{sid}/undo")
        assert r.status_code == 200, r.text
        assert len(_state(c, sid)["strokes"]) == _on_disk(folder) == 2
        assert c.get(f"/api/sessions/{sid}").json()["saved"] is True


def test_an_upload_whose_save_fails_leaves_no_file_behind(tmp_path, monkeypatch):
    """The background photo and the imported map are written before the session file that names
    them: when that save fails (ENOSPC) they are removed with the change."""
    from apptools import mask_png, sky_exr

    disk = FullDisk(monkeypatch, tmp_path, only=lambda p: p.name.startswith((".session", "session")))
    exr, _ = sky_exr(tmp_path, name="sky.exr")
    with serve_app(tmp_path / "sessions", SCENE, raise_server_exceptions=False) as c:
        sid, _ = open_session(c, SCENE)
        folder = tmp_path / "sessions" / sid
        before, files = _state(c, sid), _files(folder)
        disk.full = True
        for path, name, data in [("background", "photo.png", mask_png()), ("lighting/envmap", "sky.exr", exr)]:
            r = c.post(f"/api/sessions/{sid}/{path}", files={"file": (name, data)})
            assert r.status_code == 507, (path, r.text)
            assert _state(c, sid) == before and _files(folder) == files, path
        assert disk.refused >= 2
        disk.full = False  # the same uploads with space: their files are there and named
        assert c.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("sky.exr", exr)}).status_code == 200
        assert c.post(f"/api/sessions/{sid}/background", files={"file": ("photo.png", mask_png())}).status_code == 200
        added = set(_files(folder)) - set(files)
        assert any(n.startswith("env-") for n in added) and any(n.startswith("background-") for n in added), added


# ----------------------------------------------------------------------------- the WebSocket
def test_websocket_deep_nesting_and_non_finite_numbers_get_an_error_and_the_socket_stays_open(client):
    import json

    sid, _ = open_session(client, SCENE)
    with client.websocket_connect(f"/api/sessions/{sid}/ws") as ws:
        assert json.loads(ws.receive_text())["type"] == "state"
        ws.receive_bytes()

        def reply(text):
            while True:
                m = ws.receive()
                if m.get("text") is not None:
                    return json.loads(m["text"], parse_constant=lambda c: pytest.fail(f"{c} sent"))

        ws.send_text("[" * 1000 + "]" * 1000)
        r = reply(None)
        assert r["type"] == "error" and "nested too deeply" in r["error"]
        for bad in ['{"type": "ping", "t": NaN}', '{"type": "ping", "t": Infinity}', '{"type": "ping", "t": -Infinity}']:
            ws.send_text(bad)
            r = json.loads(ws.receive_text(), parse_constant=lambda c: pytest.fail(f"{c} sent"))
            assert r["type"] == "error" and "finite" in r["error"]
        ws.send_text(json.dumps({"type": "ping", "t": 7}))
        assert reply(None) == {"type": "pong", "t": 7}  # the socket is still open and answering


def test_the_server_never_writes_nan_to_a_socket():
    from ibrush.web.app import to_json
    import json

    text = to_json({"a": float("nan"), "b": [1.0, float("inf"), {"c": -float("inf")}], "d": "NaN"})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(c)) == {"a": None, "b": [1.0, None, {"c": None}],
                                                                         "d": "NaN"}


# ----------------------------------------------------------------------------- undo across tabs
def test_undo_names_what_it_undid_and_the_other_tabs_hear_it(client):
    """One history per session: tab B's undo reverts tab A's stroke, and says so to both."""
    import json

    sid, st = open_session(client, SCENE)
    p, _, _ = on_model(client, st, [(0.5, 0.5)])
    with client.websocket_connect(f"/api/sessions/{sid}/ws") as ws_a:
        assert json.loads(ws_a.receive_text())["type"] == "state"
        r = client.post(f"/api/sessions/{sid}/strokes", headers={"X-Ibrush-Tab": "tabA"}, json={
            "brush": "specular", "color": {"srgb": [1, 0.2, 0.1]}, "radius": 12, "points": [{"p": p[0].tolist()}],
            "camera": st["camera"]})
        assert r.status_code == 200, r.text
        stroke_id = r.json()["stroke"]["id"]
        assert client.get(f"/api/sessions/{sid}").json()["undo"] == [f"paint specular stroke {stroke_id} (tab tabA)"]
        r = client.post(f"/api/sessions/{sid}/undo", headers={"X-Ibrush-Tab": "tabB"})
        assert r.status_code == 200, r.text
        assert r.json() == {"undone": f"paint specular stroke {stroke_id} (tab tabA)",
                            "action": f"paint specular stroke {stroke_id}", "stroke": stroke_id, "tab": "tabA",
                            "by": "tabB"}
        for _ in range(20):  # tab A's socket: frames and states, then the history message
            m = ws_a.receive()
            if m.get("text") and json.loads(m["text"])["type"] == "history":
                assert json.loads(m["text"]) == {"type": "history", **r.json()}
                break
        else:
            raise AssertionError("tab A was not told of the undo")
        r = client.post(f"/api/sessions/{sid}/redo", headers={"X-Ibrush-Tab": "tabA"})
        assert r.json()["stroke"] == stroke_id and r.json()["by"] == "tabA"
    # a header that is not a tab id is ignored, not stored
    r = client.put(f"/api/sessions/{sid}/tonemap", headers={"X-Ibrush-Tab": "a b)"}, json={"key": 0.2})
    assert r.status_code == 200 and client.get(f"/api/sessions/{sid}").json()["undo"] == ["exposure"]


# ----------------------------------------------------------------------------- the schema
@pytest.mark.parametrize("path,body", [
    ("tonemap", {"log_average": True}), ("tonemap", {"key": False}), ("tonemap", {"key": "0.5"}),
    ("camera", {"camera": {"origin": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fov": True,
                           "width": 64, "height": 64}}),
])
def test_booleans_and_strings_are_not_numbers(client, path, body):
    sid, _ = open_session(client, SCENE)
    before = _state(client, sid)
    r = client.put(f"/api/sessions/{sid}/{path}", json=body)
    assert r.status_code == 422, r.text
    assert _state(client, sid) == before


def test_an_integer_written_as_a_whole_float_is_an_integer(client):
    """JSON Schema's "integer" takes 64.0 (schemathesis's positive-data check sent such cameras and the
    strict server refused them with a 422); 64.5 and true are still refused."""
    sid, st = open_session(client, SCENE)
    cam = {**st["camera"], "width": 64.0, "height": 48.0}
    assert client.put(f"/api/sessions/{sid}/camera", json={"camera": cam, "tag": 3.0}).status_code == 200
    assert client.get(f"/api/sessions/{sid}").json()["camera"]["width"] == 64
    for bad in (64.5, True):
        r = client.put(f"/api/sessions/{sid}/camera", json={"camera": {**cam, "width": bad}})
        assert r.status_code == 422 and "camera.width" in r.json()["error"], r.text


# ----------------------------------------------------------------------------- messages a user can act on
def _png_header(w, h) -> bytes:
    """The start of a PNG of ``w x h`` pixels (signature and IHDR: what an image library reads first)."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0" * 16)) + chunk(b"IEND", b""))


def test_upload_messages_have_one_prefix_state_the_limit_and_no_library_text(client, tmp_path):
    from ibrush.io.images import MAX_IMAGE_PIXELS, write_exr

    sid, _ = open_session(client, SCENE)
    before = _state(client, sid)

    def envmap(name, data):
        r = client.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": (name, data, "application/octet-stream")})
        assert r.status_code == 400, r.text
        assert _state(client, sid) == before
        return r.json()["error"]

    write_exr(tmp_path / "tiny.exr", np.ones((1, 2, 3), np.float32))
    e = envmap("tiny_1x2.exr", (tmp_path / "tiny.exr").read_bytes())
    assert e.count("field 'file'") == 1 and e.count("tiny_1x2.exr") == 1, e
    assert "2 x 1 pixels" in e and "at least 8 x 4" in e and "at most" in e, e
    png = _png_header(64, 32)
    for name, data in [("photo.exr", png), ("cut.exr", (tmp_path / "tiny.exr").read_bytes()[:40])]:
        e = envmap(name, data)
        assert "not a readable EXR" in e and e.count("photo.exr") + e.count("cut.exr") == 1, e
        assert "RuntimeError" not in e and "ValueError" not in e and "part" not in e and "Unable" not in e, e
    r = client.post(f"/api/sessions/{sid}/background", files={"file": ("huge.png", _png_header(10000, 10000), "image/png")})
    assert r.status_code == 400, r.text
    e = r.json()["error"]
    assert f"{MAX_IMAGE_PIXELS:,}" in e and "80" not in e.replace(f"{MAX_IMAGE_PIXELS:,}", ""), e


def test_an_env_map_over_the_pixel_limit_is_refused_from_its_header(tmp_path):
    from ibrush.core.errors import IbrushError
    from ibrush.io.images import hdr_image_size, write_exr
    from ibrush.web.envedit import import_map
    from ibrush.web.models import MAX_ENVMAP_PIXELS

    assert MAX_ENVMAP_PIXELS < 8192 * 4096  # the map that took 45 s and +384 MB
    write_exr(tmp_path / "m.exr", np.ones((64, 128, 3), np.float32))
    assert hdr_image_size(tmp_path / "m.exr") == (128, 64)
    (tmp_path / "m.hdr").write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 2048 +X 4096\n")
    assert hdr_image_size(tmp_path / "m.hdr") == (4096, 2048)
    with pytest.raises(IbrushError, match=r"128 x 64 pixels is out of range: at least 8 x 4, at most 4,000 pixels"):
        import_map((tmp_path / "m.exr").read_bytes(), ".exr", "m.exr", 4000)


def test_binary_responses_are_declared_as_such_and_a_405_says_what_is_allowed(client):
    from ibrush.web.openapi_links import BINARY

    paths = client.get("/openapi.json").json()["paths"]
    for path, media in BINARY.items():
        content = paths[path]["get"]["responses"]["200"]["content"]
        assert list(content) == [media], (path, content)
        assert content[media]["schema"] == {"type": "string", "format": "binary"}
    sid, _ = open_session(client, SCENE)
    r = client.delete(f"/api/sessions/{sid}/undo")
    assert r.status_code == 405 and r.headers["Allow"] == "POST", (r.status_code, dict(r.headers))
    assert "error" in r.json()
    # a path of three routes (GET, POST, DELETE): the 405 names all of them, not the first route's
    r = client.put(f"/api/sessions/{sid}/background")
    allowed = {m.strip() for m in r.headers["Allow"].split(",")}
    assert r.status_code == 405 and allowed - {"HEAD"} == {"GET", "POST", "DELETE"}, dict(r.headers)


def test_every_api_operation_declares_its_error_answers(client):
    """What the server answers is what the schema says: ``{"error": string}`` for each 4xx / 5xx it
    sends (FastAPI declares only a 422 body of its own, which this server does not send)."""
    s = client.get("/openapi.json").json()
    assert s["components"]["schemas"]["Error"]["required"] == ["error"]
    for path, item in s["paths"].items():
        for method, op in item.items():
            codes = set(op["responses"])
            assert {"400", "404", "409", "422", "503", "507"} <= codes, (method, path, sorted(codes))
            assert ("413" in codes) == ("requestBody" in op), (method, path)
            assert op["responses"]["422"]["content"]["application/json"]["schema"] == {
                "$ref": "#/components/schemas/Error"}, (method, path)
            assert "Retry-After" in op["responses"]["503"]["headers"]


def test_an_edit_past_the_painted_vertex_limit_is_a_400_naming_it_and_changes_nothing(client, monkeypatch):
    """A cold solve grows with the painted vertices (500 strokes: 633,626 rows, 203 s, past the action's
    30 s deadline); an edit that would pass MAX_PAINTED_VERTICES is refused before the solve, and an edit
    that lowers the count (delete, turn off) still works."""
    import ibrush.web.state as web_state

    sid, st = open_session(client, SCENE)
    p, _, _ = on_model(client, st, [(0.45, 0.5), (0.55, 0.5)])
    stroke = {"brush": "diffuse", "color": {"srgb": [0.8, 0.3, 0.2]}, "radius": 20,
              "points": [{"p": p[0].tolist()}, {"p": p[1].tolist()}], "camera": st["camera"]}
    r = client.post(f"/api/sessions/{sid}/strokes", json=stroke)
    assert r.status_code == 200, r.text
    first = r.json()["stroke"]
    n = client.get(f"/api/sessions/{sid}").json()["strokes"][0]["n_vertices"]
    assert n > 1
    monkeypatch.setattr(web_state, "MAX_PAINTED_VERTICES", n + n // 2)  # room for the first, not for a second
    before = _state(client, sid)
    r = client.post(f"/api/sessions/{sid}/strokes", json=stroke)
    assert r.status_code == 400, r.text
    assert f"at most {n + n // 2:,} painted vertices" in r.json()["error"] and f"{2 * n:,}" in r.json()["error"]
    assert _state(client, sid) == before
    r = client.delete(f"/api/sessions/{sid}/strokes/{first['id']}")
    assert r.status_code == 200, r.text
    assert client.get(f"/api/sessions/{sid}").json()["strokes"] == []
