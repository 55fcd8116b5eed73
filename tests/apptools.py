"""The web app in-process for the tests (FastAPI ``TestClient``, no browser): serving it, opening
sessions, painting through the API as the page does, reading radiance frames, env-map uploads.
The fixtures over these (``session_root``, ``client``, ``session``) are in conftest.py."""
from __future__ import annotations

import contextlib
import io
import struct
import time
import warnings

import numpy as np
import pytest

WEB_SCENE = "builtin:sphere"


def make_app(root, scene: str = WEB_SCENE, *, catalog=None, **app_kwargs):
    """The web app: ``create_app(catalog or SceneCatalog(), root, scene, **app_kwargs)``, sessions
    under ``root`` (nothing runs until a client serves it)."""
    pytest.importorskip("fastapi")
    pytest.importorskip("httpx")
    from ibrush.web.catalog import SceneCatalog
    from ibrush.web.server import create_app

    return create_app(catalog or SceneCatalog(), root, scene, **app_kwargs)


@contextlib.contextmanager
def serving(app, *, raise_server_exceptions: bool = True):
    """``app`` behind a FastAPI ``TestClient`` whose server side (its event loop and portal thread,
    the app's start-up and shut-down) runs for the ``with`` block and stops at its end."""
    with warnings.catch_warnings():  # starlette's notice about httpx vs httpx2
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient

    with TestClient(app, raise_server_exceptions=raise_server_exceptions) as client:
        yield client


@contextlib.contextmanager
def serve_app(root, scene: str = WEB_SCENE, *, catalog=None, raise_server_exceptions: bool = True, **app_kwargs):
    """:func:`make_app` served by :func:`serving` for the ``with`` block."""
    with serving(make_app(root, scene, catalog=catalog, **app_kwargs),
                 raise_server_exceptions=raise_server_exceptions) as client:
        yield client


def wait_ready(client, sid, timeout: float = 240, *, failed_ok: bool = False, refined: bool = True) -> dict:
    """The state of session ``sid`` once its scene has loaded (polled every 0.1 s). A load that
    fails is an ``AssertionError`` naming the error, or with ``failed_ok`` the state saying so.
    With ``refined`` (default) also once the session is on the full visibility: a scene with none
    stored opens first on a coarse cast (``scene.refining``, 1-2 % from the full radiance), and a test
    on a fresh clone's empty cache would otherwise compare that with the full engine."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = client.get(f"/api/sessions/{sid}").json()
        if st.get("ready") and not (refined and (st.get("scene") or {}).get("refining")):
            return st
        error = (st.get("progress") or {}).get("error")
        if error and failed_ok:
            return st
        assert not error, st["progress"]
        time.sleep(0.1)
    raise AssertionError(f"the scene of session {sid} did not load in {timeout:g} s")


def open_session(client, scene: str = WEB_SCENE, timeout: float = 240, *, failed_ok: bool = False) -> tuple[str, dict]:
    """A new session on ``scene``, waited until ready (:func:`wait_ready`): ``(sid, state)``."""
    r = client.post("/api/sessions", json={"scene": scene})
    assert r.status_code == 200, r.text
    sid = r.json()["id"]
    return sid, wait_ready(client, sid, timeout, failed_ok=failed_ok)


#: what a request may change in a session: a refused or rolled-back one must leave all of it as it was
SESSION_FIELDS = ("tonemap", "lighting", "strokes", "camera", "can_undo")


def session_state(client, sid, extra: tuple = ()) -> dict:
    """The session's :data:`SESSION_FIELDS` (and ``extra``) as ``GET /api/sessions/{sid}`` reports them."""
    st = client.get(f"/api/sessions/{sid}").json()
    return {k: st[k] for k in SESSION_FIELDS + tuple(extra)}


def on_model(client, st, fracs):
    """The model's surface under canvas positions ``fracs`` (fractions of the canvas) of the page
    camera in state ``st``: the session's own loaded scene ray cast with ibrush's ray caster;
    ``(points (n, 3), triangles (n,), barycentric (n, 3))``, every ray a hit."""
    from ibrush.geometry.raycast import surface_points
    from ibrush.web.state import camera_from_request

    scene = client.app.state.ibrush.loader.get(st["scene_id"]).scene
    cam = camera_from_request(st["camera"])
    o, d = cam.pixel_rays(np.array([f[0] for f in fracs]) * cam.width, np.array([f[1] for f in fracs]) * cam.height)
    p, prim, bary = surface_points(scene, o, d)
    assert (prim >= 0).all(), "the page's rays miss the model"
    return p, prim, bary


def paint(client, sid, st, color=(1.0, 0.1, 0.05), brush="diffuse", fracs=((0.45, 0.45), (0.5, 0.47), (0.55, 0.5)),
          gesture="paint1"):
    """A stroke painted through the API as the page does (its first point, then one request per
    further point, one gesture: strokes painted one after the other with the same ``gesture`` are one
    history entry), on the model under canvas positions ``fracs``; returns its id."""
    p, _, _ = on_model(client, st, fracs)
    r = client.post(f"/api/sessions/{sid}/strokes", json={
        "brush": brush, "color": {"srgb": list(color)}, "radius": 20, "points": [{"p": p[0].tolist()}],
        "camera": st["camera"], "gesture": gesture})
    assert r.status_code == 200, r.text
    stroke_id = r.json()["stroke"]["id"]
    for q in p[1:]:
        r = client.post(f"/api/sessions/{sid}/strokes/{stroke_id}/points",
                        json={"points": [{"p": q.tolist()}], "gesture": gesture})
        assert r.status_code == 200, r.text
    return stroke_id


def paint_at(client, sid, st, p, srgb, radius=12):
    """A one-point diffuse stroke of sRGB colour ``srgb`` at world point ``p`` seen from the page
    camera of state ``st`` (``radius`` pixels); returns its id."""
    r = client.post(f"/api/sessions/{sid}/strokes", json={
        "brush": "diffuse", "color": {"srgb": list(srgb)}, "radius": radius, "points": [{"p": list(p)}],
        "camera": st["camera"]})
    assert r.status_code == 200, r.text
    return r.json()["stroke"]["id"]


def next_frame(ws, limit=20):
    """The next binary radiance frame (state / progress text messages may come first)."""
    for _ in range(limit):
        m = ws.receive()
        if m.get("bytes"):
            return parse_frame(m["bytes"])
    raise AssertionError("no radiance frame")


def parse_frame(buf: bytes):
    assert buf[:4] == b"IBR1"
    seq, n, code, nl, ph, pw, flags, tag, nbase, _, _ = struct.unpack("<11I", buf[4:48])
    off = 48
    dt = np.float32 if code == 1 else np.float16
    size = n * 3 * np.dtype(dt).itemsize
    rad = np.frombuffer(buf, dt, n * 3, off).reshape(n, 3)
    off += size + (-size) % 4
    lobes = np.frombuffer(buf, np.float32, nl * 7, off).reshape(nl, 7)
    off += nl * 28
    prev = np.frombuffer(buf, np.float16, ph * pw * 3, off).reshape(ph, pw, 3)
    return {"seq": seq, "n": n, "radiance": rad, "lobes": lobes, "preview": prev, "flags": flags, "tag": tag,
            "n_base": nbase}


def sky_exr(tmp_path, H=32, name="sky.exr", fill=None):
    from ibrush.io.images import write_exr

    img = np.full((H, 2 * H, 3), 0.3, np.float32)
    img[: H // 2] = (0.4, 0.6, 1.5)  # a bluish sky over a grey ground
    if fill is not None:
        fill(img)
    write_exr(tmp_path / name, img)
    return (tmp_path / name).read_bytes(), img


def mask_png(w=64, h=32, fmt="PNG"):
    from PIL import Image

    m = np.zeros((h, w, 3), np.uint8)
    m[: h // 2] = (255, 0, 0)  # sky: red, ground: green
    m[h // 2:] = (0, 255, 0)
    buf = io.BytesIO()
    Image.fromarray(m).save(buf, format=fmt)
    return buf.getvalue()
