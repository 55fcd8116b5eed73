"""The web app's HTTP / WebSocket API (FastAPI TestClient, no browser): sessions, the radiance
stream, painting through the API, undo, export, autosave, and validation of bad requests."""
from __future__ import annotations

import io
import json
import struct
import zipfile

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import next_frame, on_model, open_session, paint, parse_frame, serve_app, wait_ready  # noqa: E402
from apptools import session_state as _state  # noqa: E402
from ibrush.web.catalog import SceneCatalog  # noqa: E402

SCENE = "builtin:sphere"


def page_camera(st):
    return dict(st["camera"])


# ----------------------------------------------------------------------------- catalog and sessions
def test_catalog_lists_builtins_and_folder_scenes(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "a.toml").write_text('name = "a"\n[mesh]\nbuiltin = "sphere"\n')
    (tmp_path / ".hidden.toml").write_text("x")
    (tmp_path / "notes.txt").write_text("x")
    cat = SceneCatalog([tmp_path])
    ids = [e.id for e in cat.entries()]
    assert "builtin:sphere" in ids and "builtin:statue" in ids
    assert "dir0:sub/a.toml" in ids
    assert not any("hidden" in i or "notes" in i for i in ids)
    with pytest.raises(Exception, match="unknown scene"):
        cat.get("dir0:../../etc/passwd")


def test_scenes_endpoint_and_info(client):
    r = client.get("/api/scenes")
    assert r.status_code == 200
    names = {s["id"] for s in r.json()["scenes"]}
    assert "builtin:sphere" in names
    assert all("spec" not in s for s in r.json()["scenes"])  # no paths leak to the page
    assert client.get("/api/info").json()["limits"]["background_bytes"] > 0
    assert client.get("/openapi.json").status_code == 200


@pytest.mark.parametrize("scene", ["../../etc/passwd", "/etc/passwd", "dir0:../x.toml", "builtin:../../x", ""])
def test_scene_ids_only_from_the_catalog(client, scene):
    r = client.post("/api/sessions", json={"scene": scene})
    assert r.status_code in (400, 422)
    assert "error" in r.json()


def test_unknown_and_malformed_session_ids(client):
    assert client.get("/api/sessions/AAAAAAAAAAAAAAAA").status_code == 404
    r = client.get("/api/sessions/..%2F..%2Fetc")
    assert r.status_code == 404
    assert "error" in r.json()


def test_static_files_and_vendor_whitelist(client):
    r = client.get("/")
    assert r.status_code == 200 and "importmap" in r.text
    assert "https://" not in r.text and "http://" not in r.text  # nothing from the internet
    assert client.get("/static/app.js").status_code == 200
    assert client.get("/gen/tonemap.js").text.count("ibrushToneMap") >= 1
    assert client.get("/vendor/three/../../package.json").status_code == 404
    assert client.get("/vendor/three/package.json").status_code == 404
    r = client.get("/vendor/three/three.module.js")
    assert r.status_code in (200, 503)  # 503 with a clear message when npm ci has not run


# ----------------------------------------------------------------------------- mesh and stream
def test_mesh_payload(client, session):
    sid, st = session
    r = client.get(f"/api/sessions/{sid}/mesh")
    assert r.status_code == 200
    b = r.content
    assert b[:4] == b"IBM1"
    n, m = struct.unpack("<II", b[4:12])
    assert n == st["scene"]["vertices"] and m == st["scene"]["faces"]
    off = 12 + n * 12 * 2 + m * 12 + n * 4
    # then the parts' BRDFs (the page shades the suns at the pixel): the sphere is one Lambertian part
    n_parts, n_tables, *shape = struct.unpack("<5I", b[off:off + 20])
    assert (n_parts, n_tables, shape) == (1, 0, [0, 0, 0])
    rgb_slot = np.frombuffer(b, "<f4", 4, off + 20)
    eng = client.app.state.ibrush.sessions[sid].loaded.engine
    np.testing.assert_allclose(rgb_slot[:3], eng.tables[0].data[0, 0, 0, :3], rtol=1e-7)
    assert rgb_slot[3] == -1 and 0.0 < rgb_slot[0] < 1 / np.pi
    assert len(b) == off + 20 + 16 + 4


def test_material_payload_stacks_the_tables_and_caps_them():
    """Lambertian parts give their RGB (slot -1); tables get slots 0, 1, ... up to PAGE_MAX_TABLES, as
    float16 in the table's own order; past the cap a part gets slot -2 (the page's per-vertex sun)."""
    from ibrush.materials.brdftable import BRDFTable
    from ibrush.web.runtime import PAGE_MAX_TABLES, material_payload

    rng = np.random.default_rng(0)
    lam = BRDFTable(np.full((2, 2, 4, 3), 0.25, np.float32), lambertian=True)
    glossy = [BRDFTable(rng.uniform(0, 5, (2, 3, 4, 3)).astype(np.float32), cell_centred=bool(k % 2))
              for k in range(PAGE_MAX_TABLES + 1)]
    b = material_payload([lam, *glossy])
    n_parts, n_tables, *shape = struct.unpack("<5I", b[:20])
    assert (n_parts, n_tables, shape) == (PAGE_MAX_TABLES + 2, PAGE_MAX_TABLES, [2, 3, 4])
    rows = np.frombuffer(b, "<f4", 4 * n_parts, 20).reshape(n_parts, 4)
    centred = np.frombuffer(b, "<u4", n_parts, 20 + 16 * n_parts)
    assert rows[0].tolist() == [0.25, 0.25, 0.25, -1]
    assert rows[1:, 3].tolist() == [*range(PAGE_MAX_TABLES), -2]
    assert centred.tolist() == [1] + [k % 2 for k in range(PAGE_MAX_TABLES + 1)]
    off = 20 + 20 * n_parts
    for t in glossy[:PAGE_MAX_TABLES]:
        got = np.frombuffer(b, "<f2", t.data.size, off).reshape(t.data.shape)
        np.testing.assert_allclose(got, t.data, rtol=1e-3)
        off += t.data.size * 2 + (-(t.data.size * 2)) % 4
    assert len(b) == off


def test_websocket_streams_radiance_and_validates_messages(client, session):
    sid, st = session
    with client.websocket_connect(f"/api/sessions/{sid}/ws?dtype=f16") as ws:
        first = json.loads(ws.receive_text())
        assert first["type"] == "state" and first["state"]["ready"]
        f = next_frame(ws)
        assert f["n"] == st["scene"]["vertices"]
        assert f["radiance"].dtype == np.float16 and np.isfinite(f["radiance"].astype(float)).all()
        assert f["radiance"].max() > 0 and f["preview"].shape == (64, 128, 3)
        ws.send_text(json.dumps({"type": "ping", "t": 5}))
        while (m := json.loads(ws.receive_text()))["type"] == "state":
            pass
        assert m == {"type": "pong", "t": 5}
        ws.send_text("not json")
        assert json.loads(ws.receive_text())["type"] == "error"
        ws.send_text(json.dumps({"type": "x" * 10}))
        assert "unknown message" in json.loads(ws.receive_text())["error"]
        ws.send_text(json.dumps({"type": "ping", "pad": "y" * 5000}))
        assert "too large" in json.loads(ws.receive_text())["error"]
        ws.send_bytes(b"\0" * 16)
        assert "binary" in json.loads(ws.receive_text())["error"]
        ws.send_text(json.dumps({"type": "dtype", "value": "f64"}))
        assert json.loads(ws.receive_text())["type"] == "error"
        # a camera stop streams a fresh frame tagged with the request's tag
        cam = page_camera(st)
        cam["origin"] = [cam["origin"][0] + 0.3, cam["origin"][1], cam["origin"][2]]
        r = client.put(f"/api/sessions/{sid}/camera", json={"camera": cam, "tag": 77})
        assert r.status_code == 200, r.text
        for _ in range(5):
            m = ws.receive()
            if m.get("bytes"):
                g = parse_frame(m["bytes"])
                assert g["tag"] == 77 and g["flags"] & 1
                break
        else:
            raise AssertionError("no frame after the camera stop")
        r = client.put(f"/api/sessions/{sid}/camera", json={"camera": page_camera(st), "tag": 78})
        assert r.status_code == 200


def test_radiance_matches_the_engine(client, session, shared_engine):
    """The streamed radiance of front-facing vertices is exactly ViewTransfer.radiance."""
    from ibrush.lighting.model import Lighting

    sid, st = session
    with client.websocket_connect(f"/api/sessions/{sid}/ws") as ws:
        f = next_frame(ws)
    L = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
    _, eng = shared_engine(SCENE)
    view = eng.view(np.array(st["camera"]["origin"]), L.centres, L.bandwidths)
    I = view.radiance(L.coeffs)
    np.testing.assert_allclose(f["radiance"][view.front], I[view.front], rtol=2e-4, atol=1e-6)
    assert (f["radiance"][~view.front] > 0).any()  # the diffuse model fills the back


# ----------------------------------------------------------------------------- validation
BAD_BODIES = [
    ("put", "/camera", {"camera": {"origin": [0, 0, 1], "target": [0, 0, 0], "up": [0, 1, 0], "fov": 500,
                                   "width": 100, "height": 100}}),
    ("put", "/camera", {"camera": {"origin": [0, 0], "target": [0, 0, 0], "up": [0, 1, 0], "fov": 40,
                                   "width": 100, "height": 100}}),
    ("put", "/camera", {"camera": {"origin": [0, 0, 1], "target": [0, 0, 0], "up": [0, 1, 0], "fov": 40,
                                   "width": 100, "height": 100, "extra": 1}}),
    ("put", "/camera", {"camera": {"origin": [0, 0, 1], "target": [0, 0, 1], "up": [0, 1, 0], "fov": 40,
                                   "width": 100, "height": 100}}),
    ("put", "/camera", {"camera": {"origin": [0, 0, 1], "target": [0, 0, 0], "up": [0, 0, 3], "fov": 40,
                                   "width": 100, "height": 100}}),
    ("put", "/tonemap", {"key": -1}),
    ("put", "/tonemap", {"key": "bright"}),
    ("put", "/tonemap", {"saturation": 2}),
    ("put", "/tonemap", {"gesture": "../../x"}),
    ("post", "/color", {"srgb": [0.5, 0.5, 2.0]}),
    ("post", "/color", {"srgb": [0.5, 0.5]}),
    ("post", "/lighting/preset", {"name": "disco"}),
    ("post", "/lighting/rotate", {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1.0001], [0, 0, 0]]}),
    ("post", "/lighting/rotate", {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}),
    ("post", "/lighting/rotate", {"matrix": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]}),
    ("post", "/strokes", {"brush": "airbrush", "color": {"srgb": [1, 0, 0]}, "radius": 5,
                          "points": [{"p": [0, 0, 1]}], "camera": None}),
    ("post", "/strokes", {"brush": "diffuse", "color": {"srgb": [1, 0, 0]}, "radius": 5, "points": []}),
    ("post", "/strokes", {"brush": "diffuse", "color": {"srgb": [1, 0, 0], "intensity": 99}, "radius": 5,
                          "points": [{"p": [0, 0, 1]}]}),
    ("post", "/strokes/1/points", {"points": [{"p": [0, 0, 1e9]}]}),
    ("patch", "/strokes/999", {"enabled": False}),
    ("patch", "/strokes/..", {"enabled": False}),
    ("delete", "/strokes/999", None),
    ("post", "/tonemap/roi", {"rect": [0, 0, 1, 1]}),
    ("post", "/rotate", {"grab": {"face": -1, "bary": [1, 0, 0]}, "to": {"face": 0, "bary": [1, 0, 0]},
                         "gesture": "g"}),
    ("post", "/rotate", {"grab": {"face": 10 ** 8, "bary": [1, 0, 0]}, "to": {"face": 0, "bary": [1, 0, 0]},
                         "gesture": "g"}),
    ("post", "/rotate", {"grab": {"face": 0, "bary": [0.2, 0.2, 0.2]}, "to": {"face": 0, "bary": [1, 0, 0]},
                         "gesture": "g"}),
]


@pytest.mark.parametrize("method,path,body", BAD_BODIES)
def test_bad_requests_get_a_clear_error_and_change_nothing(client, session, method, path, body):
    sid, _ = session
    before = _state(client, sid)
    kw = {} if body is None else {"json": body}
    r = getattr(client, method)(f"/api/sessions/{sid}{path}", **kw)
    assert 400 <= r.status_code < 500, (r.status_code, r.text)
    msg = r.json()["error"]
    assert isinstance(msg, str) and 5 < len(msg) < 600
    assert _state(client, sid) == before


def test_non_finite_numbers_are_refused(client, session):
    sid, st = session
    cam = page_camera(st)
    text = json.dumps({"camera": cam}).replace(str(cam["fov"]), "NaN", 1)
    r = client.put(f"/api/sessions/{sid}/camera", content=text, headers={"content-type": "application/json"})
    assert r.status_code == 422
    r = client.put(f"/api/sessions/{sid}/tonemap", content='{"key": Infinity}',
                   headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_request_size_limits(client, session):
    sid, _ = session
    big = b'{"key": 1, "pad": "' + b"x" * (3 * 1024 * 1024) + b'"}'
    r = client.put(f"/api/sessions/{sid}/tonemap", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "too large" in r.json()["error"]
    pts = [{"p": [0.0, 0.0, 1.0]}] * 2001
    r = client.post(f"/api/sessions/{sid}/strokes/1/points", json={"points": pts})
    assert r.status_code == 422


def test_uploads_are_validated(client, session):
    sid, _ = session
    before = _state(client, sid)
    r = client.post(f"/api/sessions/{sid}/background", files={"file": ("x.png", b"not an image", "image/png")})
    assert r.status_code == 400 and "image" in r.json()["error"]
    r = client.post(f"/api/sessions/{sid}/background", files={"file": ("x.png", b"", "image/png")})
    assert r.status_code == 400
    big = b"\0" * (17 * 1024 * 1024)
    r = client.post(f"/api/sessions/{sid}/background", files={"file": ("x.png", big, "image/png")})
    assert r.status_code in (400, 413)
    r = client.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("e.exr", b"garbage", "image/x-exr")})
    assert r.status_code == 400 and "error" in r.json()
    r = client.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("e.txt", b"garbage", "text/plain")})
    assert r.status_code == 400
    assert _state(client, sid) == before


def test_background_photo_roundtrip(client, session):
    from PIL import Image

    sid, _ = session
    buf = io.BytesIO()
    Image.new("RGB", (64, 40), (200, 120, 40)).save(buf, format="JPEG")
    r = client.post(f"/api/sessions/{sid}/background", files={"file": ("photo.jpg", buf.getvalue(), "image/jpeg")})
    assert r.status_code == 200, r.text
    assert client.get(f"/api/sessions/{sid}").json()["background"] is True
    img = Image.open(io.BytesIO(client.get(f"/api/sessions/{sid}/background").content))
    assert img.size == (64, 40) and img.format == "PNG"
    assert client.post(f"/api/sessions/{sid}/undo").status_code == 200
    assert client.get(f"/api/sessions/{sid}").json()["background"] is False


def test_env_map_upload_fits_the_lighting(client, tmp_path):
    from ibrush.io.images import write_exr
    from ibrush.lighting.model import Lighting

    sid, _ = open_session(client, SCENE)
    img = np.full((32, 64, 3), 0.05, np.float32)
    img[:10, :, 2] = 2.0  # a blue sky
    write_exr(tmp_path / "sky.exr", img)
    r = client.post(f"/api/sessions/{sid}/lighting/envmap",
                    files={"file": ("sky.exr", (tmp_path / "sky.exr").read_bytes(), "image/x-exr")})
    assert r.status_code == 200, r.text
    L = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
    up, down = L.evaluate([[0, 1, 0], [0, -1, 0]])
    assert up[2] > 1.0 and down[2] < 0.3


# ----------------------------------------------------------------------------- painting via the API
def test_paint_recolor_move_toggle_delete_undo(client):
    from ibrush.lighting.model import Lighting

    sid, st = open_session(client, SCENE)

    def lighting():
        return Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())

    L0 = lighting()
    s1 = paint(client, sid, st)
    st1 = client.get(f"/api/sessions/{sid}").json()
    assert len(st1["strokes"]) == 1 and st1["strokes"][0]["n_vertices"] > 3
    assert st1["strokes"][0]["residual"] is not None
    L1 = lighting()
    assert L1.coeffs.shape != L0.coeffs.shape or not np.allclose(L1.coeffs, L0.coeffs)
    assert L1.coeffs[:, 0].sum() > 3 * L1.coeffs[:, 2].sum()  # red paint, red light
    assert st1["undo"] == [f"paint diffuse stroke {s1}"]  # one history entry for the whole gesture
    # recolor
    r = client.patch(f"/api/sessions/{sid}/strokes/{s1}", json={"color": {"srgb": [0.1, 0.2, 1.0]}})
    assert r.status_code == 200, r.text
    L2 = lighting()
    assert L2.coeffs[:, 2].sum() > L2.coeffs[:, 0].sum()
    # move along the surface
    pts = np.array(st1["strokes"][0]["points"])
    (target,), _, _ = on_model(client, st, [(0.3, 0.6)])
    r = client.post(f"/api/sessions/{sid}/strokes/{s1}/move",
                    json={"grab": pts[0].tolist(), "to": target.tolist(), "camera": st["camera"], "gesture": "mv"})
    assert r.status_code == 200, r.text
    st3 = client.get(f"/api/sessions/{sid}").json()
    assert np.linalg.norm(np.array(st3["strokes"][0]["points"][0]) - target) < 0.05
    L3 = lighting()
    assert not np.allclose(L3.coeffs, L2.coeffs)
    # toggle off: back to the base lighting
    assert client.patch(f"/api/sessions/{sid}/strokes/{s1}", json={"enabled": False}).status_code == 200
    np.testing.assert_allclose(lighting().coeffs, L0.coeffs)
    # undo toggle, move, recolor; redo one
    for _ in range(3):
        assert client.post(f"/api/sessions/{sid}/undo").status_code == 200
    np.testing.assert_allclose(lighting().coeffs, L1.coeffs)
    assert client.post(f"/api/sessions/{sid}/redo").status_code == 200
    np.testing.assert_allclose(lighting().coeffs, L2.coeffs)
    # delete, then undo brings it back
    assert client.delete(f"/api/sessions/{sid}/strokes/{s1}").status_code == 200
    assert client.get(f"/api/sessions/{sid}").json()["strokes"] == []
    assert client.post(f"/api/sessions/{sid}/undo").status_code == 200
    assert len(client.get(f"/api/sessions/{sid}").json()["strokes"]) == 1
    # redo deletes it again; a new action clears the redo stack
    assert client.post(f"/api/sessions/{sid}/redo").status_code == 200
    assert client.get(f"/api/sessions/{sid}").json()["strokes"] == []
    assert client.post(f"/api/sessions/{sid}/undo").status_code == 200
    assert client.put(f"/api/sessions/{sid}/tonemap", json={"key": 2.5}).status_code == 200
    r = client.post(f"/api/sessions/{sid}/redo")
    assert r.status_code == 400 and r.json()["error"] == "nothing to redo"
    client.post(f"/api/sessions/{sid}/undo")
    # the picked colour went through the inverse tone map of the session
    from ibrush.core.tonemap import ToneMap, display_to_hdr_color

    tm = ToneMap.from_dict(client.get(f"/api/sessions/{sid}").json()["tonemap"])
    hdr = client.post(f"/api/sessions/{sid}/color", json={"srgb": [0.1, 0.2, 1.0]}).json()["hdr"]
    np.testing.assert_allclose(hdr, display_to_hdr_color(tm, [0.1, 0.2, 1.0]))
    np.testing.assert_allclose(client.get(f"/api/sessions/{sid}").json()["strokes"][0]["hdr"], hdr)


def test_specular_stroke_adds_a_lobe(client):
    sid, st = open_session(client, "builtin:glossy_sphere")
    n0 = client.get(f"/api/sessions/{sid}/lighting").json()
    p, prim, _ = on_model(client, st, [(0.5, 0.45)])
    assert prim[0] >= 0
    r = client.post(f"/api/sessions/{sid}/strokes", json={
        "brush": "specular", "color": {"srgb": [1, 1, 1], "intensity": 3}, "radius": 6,
        "points": [{"p": p[0].tolist()}], "camera": st["camera"]})
    assert r.status_code == 200, r.text
    L = client.get(f"/api/sessions/{sid}/lighting").json()
    assert L["n_base"] == 162 and len(L["centres"]) == 163
    assert len(n0["centres"]) >= 162


def test_rotation_tool_and_light_sphere(client, session):
    from ibrush.lighting.model import Lighting

    sid, st = session
    L0 = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
    _, prim, bary = on_model(client, st, [(0.4, 0.4), (0.55, 0.45)])
    g = {"face": int(prim[0]), "bary": bary[0].tolist()}
    for k in range(3):
        r = client.post(f"/api/sessions/{sid}/rotate",
                        json={"grab": g, "to": {"face": int(prim[1]), "bary": bary[1].tolist()}, "gesture": "rot1"})
        assert r.status_code == 200, r.text
    L1 = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
    assert not np.allclose(L1.centres, L0.centres)
    np.testing.assert_allclose(L1.coeffs, L0.coeffs)
    assert client.get(f"/api/sessions/{sid}").json()["undo"] == ["rotate lighting"]
    # the light sphere: an absolute rotation relative to the start of its gesture
    c, s_ = np.cos(0.5), np.sin(0.5)
    R = [[c, 0, s_], [0, 1, 0], [-s_, 0, c]]
    for _ in range(2):  # the same gesture twice: still one rotation by 0.5 rad
        assert client.post(f"/api/sessions/{sid}/lighting/rotate", json={"matrix": R, "gesture": "ls"}).status_code == 200
    L2 = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
    np.testing.assert_allclose(L2.centres, L1.centres @ np.array(R).T, atol=1e-9)
    for _ in range(2):
        assert client.post(f"/api/sessions/{sid}/undo").status_code == 200
    np.testing.assert_allclose(Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json()).centres,
                               L0.centres, atol=1e-12)


def test_roi_sets_the_log_average(client, session):
    sid, st = session
    tm0 = client.get(f"/api/sessions/{sid}").json()["tonemap"]
    w, h = st["camera"]["width"], st["camera"]["height"]
    r = client.post(f"/api/sessions/{sid}/tonemap/roi",
                    json={"camera": st["camera"], "rect": [0.45 * w, 0.2 * h, 0.55 * w, 0.3 * h]})
    assert r.status_code == 200, r.text
    tm1 = r.json()["tonemap"]
    assert tm1["log_average"] != tm0["log_average"] and tm1["key"] == tm0["key"]
    # a region that misses the model is refused and changes nothing
    r = client.post(f"/api/sessions/{sid}/tonemap/roi", json={"camera": st["camera"], "rect": [0, 0, 8, 8]})
    assert r.status_code == 400 and "no part of the model" in r.json()["error"]
    assert client.get(f"/api/sessions/{sid}").json()["tonemap"] == tm1
    # ... also when it comes with another camera: the session keeps its own (found by test_web_fuzz)
    away = {**st["camera"], "origin": [0.0, 40.0, 0.1], "target": [0.0, 41.0, 0.0]}  # looking away from the model
    r = client.post(f"/api/sessions/{sid}/tonemap/roi", json={"camera": away, "rect": [0.4 * w, 0.4 * h, 0.6 * w, 0.6 * h]})
    assert r.status_code == 400 and "no part of the model" in r.json()["error"]
    now = client.get(f"/api/sessions/{sid}").json()
    assert now["camera"] == st["camera"] and now["tonemap"] == tm1
    client.post(f"/api/sessions/{sid}/undo")


# ----------------------------------------------------------------------------- export
def test_export_exr_png_and_mitsuba_zip(client, session, tmp_path):
    from PIL import Image

    from ibrush.io.images import read_hdr_image
    from ibrush.lighting.model import Lighting

    sid, _ = session
    r = client.get(f"/api/sessions/{sid}/export/env.exr?height=64")
    assert r.status_code == 200 and r.headers["content-type"] == "image/x-exr"
    (tmp_path / "env.exr").write_bytes(r.content)
    img = read_hdr_image(tmp_path / "env.exr")
    L = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
    assert img.shape == (64, 128, 3)
    np.testing.assert_allclose(img, L.to_latlong(64), rtol=1e-5, atol=1e-6)
    r = client.get(f"/api/sessions/{sid}/export/env.png?height=32")
    assert Image.open(io.BytesIO(r.content)).size == (64, 32)
    assert client.get(f"/api/sessions/{sid}/export/env.exr?height=100000").status_code == 422
    r = client.get(f"/api/sessions/{sid}/export/mitsuba.zip")
    assert r.status_code == 200, r.text
    names = zipfile.ZipFile(io.BytesIO(r.content)).namelist()
    assert any(n.endswith("/scene.xml") for n in names) and any(n.endswith("/env.exr") for n in names)
    assert any(n.endswith(".ply") for n in names)
    assert all(".." not in n and not n.startswith("/") for n in names)


# ----------------------------------------------------------------------------- autosave
def test_autosave_and_restore_after_restart(session_root):
    """A session comes back, strokes, lighting, history and all, in a new server process state."""
    from ibrush.lighting.model import Lighting

    with serve_app(session_root, SCENE) as c1:
        sid, st = open_session(c1, SCENE)
        paint(c1, sid, st, color=(0.2, 1.0, 0.2))
        saved = c1.get(f"/api/sessions/{sid}").json()
        L = c1.get(f"/api/sessions/{sid}/lighting").json()
    with serve_app(session_root, SCENE) as c2:  # a fresh server on the same folder
        st2 = wait_ready(c2, sid)
        assert [s["id"] for s in st2["strokes"]] == [s["id"] for s in saved["strokes"]]
        assert st2["strokes"][0]["hdr"] == saved["strokes"][0]["hdr"]
        np.testing.assert_allclose(Lighting.from_dict(c2.get(f"/api/sessions/{sid}/lighting").json()).coeffs,
                                   Lighting.from_dict(L).coeffs)
        assert st2["can_undo"]
        assert c2.post(f"/api/sessions/{sid}/undo").status_code == 200
        assert c2.get(f"/api/sessions/{sid}").json()["strokes"] == []
        # the next stroke gets a new id, never one of an undone stroke
        s2 = paint(c2, sid, st2)
        assert s2 not in [s["id"] for s in saved["strokes"]]


def test_sessions_are_separate(client):
    a = client.post("/api/sessions", json={"scene": SCENE}).json()["id"]
    b = client.post("/api/sessions", json={"scene": SCENE}).json()["id"]
    assert a != b
    sta, stb = wait_ready(client, a), wait_ready(client, b)
    assert client.put(f"/api/sessions/{a}/tonemap", json={"key": 5.0}).status_code == 200
    assert client.get(f"/api/sessions/{a}").json()["tonemap"]["key"] == 5.0
    assert client.get(f"/api/sessions/{b}").json()["tonemap"]["key"] == stb["tonemap"]["key"]
    recent = [s["id"] for s in client.get("/api/sessions").json()["sessions"]]
    assert a in recent and b in recent


def test_damaged_session_file_is_reported(session_root):
    sid = "DamagedSession01"
    (session_root / sid).mkdir()
    (session_root / sid / "session.json").write_text("{ not json")
    with serve_app(session_root, SCENE) as c:
        r = c.get(f"/api/sessions/{sid}")
        assert r.status_code == 400 and "damaged" in r.json()["error"]
