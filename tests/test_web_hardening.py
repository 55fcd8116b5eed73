"""Web API hardening (issue 16): chunked uploads over the limit answer 413, upload errors read
cleanly, stroke points off the model are refused, white paint is bounded and warned about, and
residuals read as people read them."""
from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import on_model, open_session, serve_app  # noqa: E402
from apptools import session_state as _state  # noqa: E402
from ibrush.web.catalog import SceneCatalog  # noqa: E402
from ibrush.web.models import MAX_ENVMAP_BYTES  # noqa: E402

SCENE = "builtin:sphere"


@pytest.fixture(scope="module")
def client(session_root):
    with serve_app(session_root, SCENE, raise_server_exceptions=False) as c:
        yield c


def test_chunked_upload_over_the_limit_is_413(client, session):
    sid, _ = session
    boundary = b"ibrushboundary"
    head = (b"--" + boundary + b'\r\nContent-Disposition: form-data; name="file"; filename="big.exr"\r\n'
            b"Content-Type: image/x-exr\r\n\r\n")
    chunk = b"\0" * (1 << 20)
    total = MAX_ENVMAP_BYTES + (16 << 20)  # 80 MB: past the 64 MB limit

    def body():  # a generator: sent chunked, with no Content-Length
        yield head
        for _ in range(total // len(chunk)):
            yield chunk
        yield b"\r\n--" + boundary + b"--\r\n"

    r = client.post(f"/api/sessions/{sid}/lighting/envmap", content=body(),
                    headers={"content-type": f"multipart/form-data; boundary={boundary.decode()}"})
    assert r.status_code == 413, r.text
    assert "too large" in r.json()["error"] and "64 MB" in r.json()["error"]


def test_upload_errors_read_cleanly(client, session):
    sid, _ = session
    before = _state(client, sid)
    r = client.post(f"/api/sessions/{sid}/background", files={"file": ("photo.png", b"not an image", "image/png")})
    assert r.status_code == 400
    e = r.json()["error"]
    assert "BytesIO" not in e and "0x" not in e and "not a readable image" in e
    for name, data in [("studio map.exr", b"garbage" * 20), ("studio map.hdr", b"#?RADIANCE\ngarbage")]:
        r = client.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": (name, data, "application/octet-stream")})
        assert r.status_code == 400
        e = r.json()["error"]
        assert e.count(name) == 1, e  # the file name once
        assert "/tmp" not in e and "upload." not in e, e
    assert _state(client, sid) == before


def test_stroke_points_off_the_model_are_refused(client, session):
    sid, st = session
    before = _state(client, sid)
    body = {"brush": "diffuse", "color": {"srgb": [0.8, 0.5, 0.3]}, "radius": 12,
            "points": [{"p": [1e5, 1e5, 1e5]}], "camera": st["camera"]}
    r = client.post(f"/api/sessions/{sid}/strokes", json=body)
    assert r.status_code == 400, r.text
    assert "not on the model's surface" in r.json()["error"] and "100000" in r.json()["error"]
    assert _state(client, sid) == before
    # a real stroke, then a point off the model appended, and a drag to a point off the model
    p = on_model(client, st, [(0.45, 0.45), (0.5, 0.5)])[0]
    body["points"] = [{"p": p[0].tolist()}]
    r = client.post(f"/api/sessions/{sid}/strokes", json=body)
    assert r.status_code == 200, r.text
    k = r.json()["stroke"]["id"]
    mid = _state(client, sid)
    r = client.post(f"/api/sessions/{sid}/strokes/{k}/points", json={"points": [{"p": [0.0, 0.0, 50.0]}]})
    assert r.status_code == 400 and "not on the model's surface" in r.json()["error"]
    r = client.post(f"/api/sessions/{sid}/strokes/{k}/move",
                    json={"grab": p[0].tolist(), "to": [1e5, 1e5, 1e5], "camera": st["camera"]})
    assert r.status_code == 400 and "target 0" in r.json()["error"]
    assert _state(client, sid) == mid
    assert client.delete(f"/api/sessions/{sid}/strokes/{k}").status_code == 200


def test_white_paint_is_bounded_warned_and_its_delta_readable(client):
    from ibrush.core.tonemap import PAINT_MAX_RELATIVE, ToneMap, luminance

    sid, st = open_session(client, SCENE)
    tm = ToneMap.from_dict(st["tonemap"])
    r = client.post(f"/api/sessions/{sid}/color", json={"srgb": [1.0, 1.0, 1.0], "intensity": 2.0})
    white = np.array(r.json()["hdr"])
    assert luminance(white) == pytest.approx(4 * PAINT_MAX_RELATIVE * tm.log_average / tm.key, rel=1e-9)
    p = on_model(client, st, [(0.45, 0.45), (0.5, 0.47)])[0]
    r = client.post(f"/api/sessions/{sid}/strokes", json={
        "brush": "diffuse", "color": {"srgb": [0.55, 0.4, 0.3]}, "radius": 20,
        "points": [{"p": q.tolist()} for q in p], "camera": st["camera"]})
    assert r.status_code == 200 and r.json()["warning"] is None, r.text
    q = on_model(client, st, [(0.6, 0.35)])[0]
    r = client.post(f"/api/sessions/{sid}/strokes", json={
        "brush": "specular", "color": {"srgb": [1.0, 1.0, 1.0], "intensity": 6.0}, "radius": 8,
        "points": [{"p": q[0].tolist()}], "camera": st["camera"]})
    assert r.status_code == 200, r.text
    w = r.json()["warning"]
    assert w and "as bright as the model is there now" in w and "EV" in w
    strokes = client.get(f"/api/sessions/{sid}").json()["strokes"]
    assert len(strokes) == 2
    for s in strokes:
        d = s["delta"]
        assert d.endswith(" %") or "too bright" in d or "too dark" in d, d
        assert "," not in d.split(" ")[0] or "x" in d  # never "112,567 %"


def test_serve_preloads_the_scene_a_restarted_page_reopens(tmp_path):
    """``ibrush serve`` starts loading the most recently saved session's scene (else the default
    scene) at start-up, so a page reopening its session after a crash does not wait for it."""
    from ibrush.web.app import App
    from ibrush.web.state import WebSession, new_session_id

    def started(app):
        ids = []
        app.loader.start = lambda entry: ids.append(entry.id)  # record instead of loading
        app.preload()
        return ids

    assert started(App(SceneCatalog(), tmp_path / "empty", "builtin:sphere")) == ["builtin:sphere"]
    root = tmp_path / "root"
    for scene in ("builtin:teapot", "builtin:statue", "builtin:sphere"):  # the sphere's saved last
        sid = new_session_id()
        WebSession(sid, root / sid, scene).save()
        time.sleep(0.02)
    assert started(App(SceneCatalog(), root, "builtin:glossy_sphere")) == ["builtin:sphere"]


def test_a_specular_strokes_pre_paint_warning_is_its_own(sphere_scene):
    """Issue 23: the same brightness jump painted with the specular brush says so (the highlight's
    light), instead of the diffuse stroke's text again (one toast "(x2)" in the page)."""
    from ibrush import strokes as S
    from ibrush.web.painting import brightness_warning

    sphere = sphere_scene
    ids = np.arange(20)
    radiance = np.full((sphere.n_vertices, 3), 0.01)
    d = brightness_warning(S.from_vertices(sphere, ids, (1.0, 1.0, 1.0), "diffuse"), radiance)
    s = brightness_warning(S.from_vertices(sphere, ids, (1.0, 1.0, 1.0), "specular"), radiance)
    assert d and s and d != s
    assert s.startswith("specular stroke: ") and "highlight" in s and "as bright as the model is there now" in s
    assert brightness_warning(S.from_vertices(sphere, ids, (0.01, 0.01, 0.01), "specular"), radiance) is None
