"""The web app's imported env map and mask groups (issue 6 part 1, web): upload an EXR, group it
with a PNG mask, paint (the group scales are solved), the groups overlay, the full-resolution
export, undo, autosave / restore, and bad uploads (400, session unchanged)."""
from __future__ import annotations

import io

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import mask_png, open_session, paint, serve_app, sky_exr, wait_ready  # noqa: E402

SCENE = "builtin:sphere"


def snapshot(client, sid):
    st = client.get(f"/api/sessions/{sid}").json()
    return {k: st.get(k) for k in ("lighting", "strokes", "env", "can_undo")}, client.get(f"/api/sessions/{sid}/lighting").json()


def test_import_mask_paint_export_undo_restore(client, session_root, tmp_path):
    from ibrush.io.images import read_hdr_image
    from ibrush.lighting.model import Lighting

    sid, st = open_session(client, SCENE)
    L0 = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
    # a mask needs an imported map first
    r = client.post(f"/api/sessions/{sid}/lighting/mask", files={"file": ("m.png", mask_png(), "image/png")})
    assert r.status_code == 400 and "import an environment map" in r.json()["error"]

    data, img = sky_exr(tmp_path)
    r = client.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("sky.exr", data, "image/x-exr")})
    assert r.status_code == 200, r.text
    assert r.json()["fit"]["count"] == 642
    st = client.get(f"/api/sessions/{sid}").json()
    assert st["env"]["name"] == "sky" and st["env"]["masked"] is False and st["lighting"]["n"] == 642
    L1 = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
    up, down = L1.evaluate([[0, 1, 0], [0, -1, 0]])
    assert up[2] > 1.0 and down[2] < 0.6 and L1.n != L0.n

    r = client.post(f"/api/sessions/{sid}/lighting/mask", files={"file": ("regions.png", mask_png(32, 16), "image/png")})
    assert r.status_code == 200, r.text
    st = client.get(f"/api/sessions/{sid}").json()
    env = st["env"]
    assert env["masked"] and [g["color"] for g in env["groups"]] == ["#00ff00", "#ff0000"]
    assert all(g["scale"] == [1, 1, 1] and g["lobes"] > 0 for g in env["groups"])
    ov = client.get(f"/api/sessions/{sid}/lighting/groups.png")
    from PIL import Image

    assert ov.status_code == 200 and Image.open(io.BytesIO(ov.content)).size == (256, 128)

    # painting now solves group scales: the lighting is the fit times one scale per group
    paint(client, sid, st, color=(1.0, 0.2, 0.1))
    st = client.get(f"/api/sessions/{sid}").json()
    sc = np.array([g["scale"] for g in st["env"]["groups"]])
    assert np.abs(sc - 1).max() > 0.05, sc
    assert st["last_solve"]["groups"] == 2
    L2 = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
    np.testing.assert_allclose(L2.centres, L1.centres)
    ratio = L2.coeffs / np.maximum(L1.coeffs, 1e-30)
    sky = L1.centres[:, 1] > 0.2
    big = L1.coeffs[:, 0] > 1e-3 * L1.coeffs[:, 0].max()
    assert np.ptp(ratio[sky & big, 0]) < 0.02 * max(ratio[sky & big, 0].max(), 1e-9)  # one scale per group

    # export: the edited original at its own resolution
    r = client.get(f"/api/sessions/{sid}/export/env.exr?height=512")
    assert r.status_code == 200
    (tmp_path / "out.exr").write_bytes(r.content)
    out = read_hdr_image(tmp_path / "out.exr")
    assert out.shape == img.shape
    raw = {tuple(g["scale"]) for g in st["env"]["groups"]}
    assert len(raw) == 2
    got_sky, got_ground = out[2, 5] / img[2, 5], out[-3, 5] / img[-3, 5]
    exp = {g["color"]: np.array(g["scale"]) for g in st["env"]["groups"]}
    np.testing.assert_allclose(got_sky, exp["#ff0000"], rtol=1e-3)
    np.testing.assert_allclose(got_ground, exp["#00ff00"], rtol=1e-3)

    # rotating is refused while groups are edited (clear message, nothing changes)
    before = snapshot(client, sid)
    r = client.post(f"/api/sessions/{sid}/lighting/rotate", json={"matrix": [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]})
    assert r.status_code == 400 and "rotated" in r.json()["error"]
    assert snapshot(client, sid) == before

    # autosave: a fresh server on the same folder restores the environment and its scales
    with serve_app(session_root, SCENE) as c2:
        st2 = wait_ready(c2, sid)
        assert st2["env"]["groups"] == st["env"]["groups"]
        np.testing.assert_allclose(Lighting.from_dict(c2.get(f"/api/sessions/{sid}/lighting").json()).coeffs,
                                   L2.coeffs, rtol=1e-6)
        assert c2.post(f"/api/sessions/{sid}/undo").status_code == 200  # the stroke
        st3 = c2.get(f"/api/sessions/{sid}").json()
        assert all(g["scale"] == [1, 1, 1] for g in st3["env"]["groups"])
        assert c2.post(f"/api/sessions/{sid}/undo").status_code == 200  # the mask
        assert c2.get(f"/api/sessions/{sid}").json()["env"]["masked"] is False
        assert c2.post(f"/api/sessions/{sid}/undo").status_code == 200  # the import
        assert c2.get(f"/api/sessions/{sid}").json()["env"] is None
        assert c2.post(f"/api/sessions/{sid}/redo").status_code == 200
        assert c2.post(f"/api/sessions/{sid}/redo").status_code == 200
        assert c2.get(f"/api/sessions/{sid}").json()["env"]["masked"] is True


BAD_MAPS = [
    ("wide.exr", lambda tmp: _exr(tmp, np.ones((16, 48, 3))), "2:1"),
    ("nan.exr", lambda tmp: _exr(tmp, _with(np.ones((16, 32, 3)), np.nan)), "NaN"),
    ("neg.exr", lambda tmp: _exr(tmp, np.where(np.arange(16)[:, None, None] % 2, 1.0, -1.0) * np.ones((16, 32, 3))),
     "negative"),      # signed data (half the rows negative): refused; compression ringing is clamped
    ("junk.exr", lambda tmp: b"this is not an EXR file", "readable"),
    ("sky.png", lambda tmp: mask_png(), "unsupported"),
]


def _with(a, v):
    a = a.astype(np.float32)
    a[3, 4, 1] = v
    return a


def _exr(tmp, img):
    from ibrush.io.images import write_exr

    write_exr(tmp / "bad.exr", np.asarray(img, np.float32))
    return (tmp / "bad.exr").read_bytes()


@pytest.mark.parametrize("name,make,words", BAD_MAPS, ids=[b[0] for b in BAD_MAPS])
def test_bad_env_maps_are_refused(client, tmp_path, name, make, words):
    sid, _ = open_session(client, SCENE)
    before = snapshot(client, sid)
    r = client.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": (name, make(tmp_path), "application/octet-stream")})
    assert r.status_code == 400, r.text
    assert words.lower() in r.json()["error"].lower(), r.json()
    assert snapshot(client, sid) == before


def test_bad_masks_are_refused(client, tmp_path):
    sid, _ = open_session(client, SCENE)
    data, _ = sky_exr(tmp_path, H=16)
    assert client.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("s.exr", data, "image/x-exr")}).status_code == 200
    before = snapshot(client, sid)
    from PIL import Image

    many = io.BytesIO()
    Image.fromarray(np.arange(32 * 64 * 3, dtype=np.uint32).reshape(32, 64, 3).astype(np.uint8)).save(many, format="PNG")
    for blob, words in ((mask_png(48, 16), "2:1"), (b"garbage", "readable"), (mask_png(fmt="JPEG"), "PNG"),
                        (many.getvalue(), "distinct")):
        r = client.post(f"/api/sessions/{sid}/lighting/mask", files={"file": ("m.png", blob, "image/png")})
        assert r.status_code == 400, r.text
        assert words.lower() in r.json()["error"].lower(), r.json()
        assert snapshot(client, sid) == before
