"""The web app's "Env map…" upload keeps a lamp sharp: the lighting gets a region light, the
mask cuts it by group, the session saves and restores it."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import mask_png, next_frame, open_session, serve_app, sky_exr, wait_ready  # noqa: E402

SCENE = "builtin:sphere"


def test_env_upload_splits_a_lamp_and_the_mask_cuts_it(tmp_path):
    from ibrush.lighting.model import Lighting

    def lamp(img):
        img[6:8, 8:16] = 200.0  # a strip lamp in the sky half (a region: a small round one would be a disc)

    def both(img):
        img[14:18, 30:34] = 150.0  # a lamp straddling the mask's sky / ground border (row 16)

    with serve_app(tmp_path / "sessions", SCENE) as client:
        sid, _ = open_session(client, SCENE)
        blob, img = sky_exr(tmp_path, fill=lambda im: (lamp(im), both(im)))
        r = client.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("sky.exr", blob, "image/x-exr")})
        assert r.status_code == 200, r.text
        L = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
        assert len(L.sharp) == 2 and all(x.kind == "region" for x in L.sharp)
        from ibrush.geometry import sphere

        om = sphere.latlong_pixel_solid_angles(32, 64)
        np.testing.assert_allclose(L.total_power(), np.einsum("hwc,hw->c", img.astype(np.float64), om), rtol=0.03)
        r = client.post(f"/api/sessions/{sid}/lighting/mask", files={"file": ("m.png", mask_png(), "image/png")})
        assert r.status_code == 200, r.text
        M = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
        assert len(M.sharp) == 3  # the border lamp is cut in two
        np.testing.assert_allclose(M.total_power(), L.total_power(), rtol=1e-6)
    # a new app on the same folder restores the sharp lights
    with serve_app(tmp_path / "sessions", SCENE) as client:
        wait_ready(client, sid)
        N = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
        assert len(N.sharp) == 3
        np.testing.assert_allclose(N.total_power(), M.total_power(), rtol=1e-6)


def _sun_sections(buf: bytes, n: int, code: int) -> list:
    """The shadow-mapped suns after the preview (docs/web-app.md "Wire formats"): ``[(d (20,), U, I)]``
    (``d``: direction xyz, angular radius, power RGB, 0, then per channel its cosine vector xyz, 0)."""
    import struct

    seq, n_, code_, nl, ph, pw, flags, tag, nbase, nsun, _ = struct.unpack("<11I", buf[4:48])
    dt = np.float32 if code == 1 else np.float16
    size = n * 3 * np.dtype(dt).itemsize
    pad = lambda k: k + (-k) % 4  # noqa: E731
    off = 48 + pad(size) + nl * 28 + pad(ph * pw * 6)
    out = []
    for _ in range(nsun):
        d = np.frombuffer(buf, np.float32, 20, off)
        off += 80
        U = np.frombuffer(buf, dt, n * 3, off).reshape(n, 3)
        off += pad(size)
        I = np.frombuffer(buf, dt, n * 3, off).reshape(n, 3)
        off += pad(size)
        out.append((d, U, I))
    assert len(buf) == off
    return out


def _sun_section(buf: bytes, n: int, code: int):
    """The one shadow-mapped sun of a frame, or None."""
    got = _sun_sections(buf, n, code)
    assert len(got) <= 1
    return got[0] if got else None


def test_frame_carries_the_shadow_mapped_sun(tmp_path):
    """With a sun the frame adds its direction, radius, unshadowed and per-vertex radiance; the
    radiance section is unchanged (it includes the per-vertex shadowed sun)."""
    from ibrush.engine.sharp_radiance import for_engine
    from ibrush.lighting.model import SUN_RADIUS, SharpLight

    with serve_app(tmp_path / "sessions", SCENE) as client:
        sid, _ = open_session(client, SCENE)
        ws = client.app.state.ibrush.sessions[sid]
        assert _sun_section(ws.frame("f32"), ws.loaded.scene.n_vertices, 1) is None  # no sharp light: no section
        d = np.array([0.3, 0.9, 0.3]) / np.linalg.norm([0.3, 0.9, 0.3])
        sun = SharpLight.disc(d, SUN_RADIUS, power=(3, 3, 3), name="sun")
        wide = SharpLight.disc([0, 1, 0], np.deg2rad(10), power=(1, 1, 1), name="wide")  # stays per vertex
        ws.session.set_lighting(ws.session.lighting.with_sharp(wide).with_sharp(sun), "sun")
        n = ws.loaded.scene.n_vertices
        for dtype, code, tol in (("f32", 1, 1e-6), ("f16", 2, 2e-3)):
            buf = ws.frame(dtype)
            got = _sun_section(buf, n, code)
            assert got is not None
            dd, U, I = got
            np.testing.assert_allclose(dd[:3], d, atol=1e-6)
            assert dd[3] == pytest.approx(SUN_RADIUS, rel=1e-6)
            np.testing.assert_allclose(dd[4:7], sun.power(), rtol=1e-6)  # the page shades it at the pixel from this
            assert dd[7] == 0
            se = for_engine(ws.loaded.engine)
            (U0,) = se.unshadowed(ws.eye(), [sun])
            I0 = se.radiance(ws.eye(), [sun])
            np.testing.assert_allclose(U.astype(np.float64), U0, rtol=tol, atol=tol * float(U0.max()))
            np.testing.assert_allclose(I.astype(np.float64), I0, rtol=tol, atol=tol * float(U0.max()))
            assert np.all(U0 >= I0 - 1e-6) and float(U0.max()) > 0
        # the streamed radiance still holds every light per vertex
        with client.websocket_connect(f"/api/sessions/{sid}/ws") as sock:
            fr = next_frame(sock)
        np.testing.assert_allclose(fr["radiance"], ws.radiance(), rtol=1e-6, atol=1e-7)


def test_every_visible_sun_gets_a_shadow_map(tmp_path):
    """Two suns: both shadow-mapped, brightest first, each with its own U and I; a third one at 1 % of
    the brightest's power (its shadow would not show) and a wide disc stay per vertex."""
    from ibrush.engine.sharp_radiance import for_engine
    from ibrush.lighting.model import SUN_RADIUS, SharpLight

    with serve_app(tmp_path / "sessions", SCENE) as client:
        sid, _ = open_session(client, SCENE)
        ws = client.app.state.ibrush.sessions[sid]
        a = SharpLight.disc([0.3, 0.9, 0.3], SUN_RADIUS, power=(3, 3, 3), name="a")
        b = SharpLight.disc([-0.6, 0.6, 0.2], np.deg2rad(1.0), power=(2, 2, 2), name="b")
        faint = SharpLight.disc([0.0, 0.8, -0.6], SUN_RADIUS, power=(0.03, 0.03, 0.03), name="faint")
        wide = SharpLight.disc([0, 1, 0], np.deg2rad(10), power=(5, 5, 5), name="wide")
        ws.session.set_lighting(ws.session.lighting.with_sharp(faint).with_sharp(b).with_sharp(wide).with_sharp(a), "suns")
        n = ws.loaded.scene.n_vertices
        got = _sun_sections(ws.frame("f32"), n, 1)
        assert len(got) == 2
        se = for_engine(ws.loaded.engine)
        for (d, U, I), light in zip(got, (a, b)):
            np.testing.assert_allclose(d[:3], light.direction, atol=1e-6)
            assert d[3] == pytest.approx(light.radius, rel=1e-6)
            np.testing.assert_allclose(d[4:7], light.power(), rtol=1e-6)
            # a disc's cosine vectors: its power along its direction (the mean of w over the cap)
            cv = d[8:20].reshape(3, 4)
            np.testing.assert_allclose(cv[:, :3], np.outer(light.power(), light.direction), rtol=1e-3, atol=1e-6)
            assert not cv[:, 3].any()
            (U0,) = se.unshadowed(ws.eye(), [light])
            np.testing.assert_allclose(U, U0, rtol=1e-6, atol=1e-6 * float(U0.max()))
            np.testing.assert_allclose(I, se.radiance(ws.eye(), [light]), rtol=1e-6, atol=1e-6 * float(U0.max()))


def test_a_wide_region_is_shadow_mapped_in_compact_parts(tmp_path):
    """A lamp region of two strips 90 degrees apart: two parts (one per strip, each a region of the same
    map), each along its own strip with its own U and I; together they carry the region's radiance."""
    from ibrush.engine.sharp_radiance import for_engine
    from ibrush.lighting.model import SharpLight

    with serve_app(tmp_path / "sessions", SCENE) as client:
        sid, _ = open_session(client, SCENE)
        ws = client.app.state.ibrush.sessions[sid]
        img = np.zeros((64, 128, 3))
        mask = np.zeros((64, 128), bool)
        mask[14:17, 10:13] = True   # about 45 degrees up, two small lamps a quarter turn apart
        mask[14:17, 42:45] = True
        img[mask] = (40.0, 30.0, 20.0)
        lamp = SharpLight.region_from_mask(img, mask, name="lamps")
        assert lamp.radius > np.deg2rad(2)   # too wide for one shadow map before
        ws.session.set_lighting(ws.session.lighting.with_sharp(lamp), "lamps")
        n = ws.loaded.scene.n_vertices
        got = _sun_sections(ws.frame("f32"), n, 1)
        assert len(got) == 2
        d = lamp.pixel_directions()
        strips = [d[np.isin(lamp.pixels, np.flatnonzero(m.ravel()))] for m in
                  (np.pad(mask[:, :32], ((0, 0), (0, 96))), np.pad(mask[:, 32:], ((0, 0), (32, 0))))]
        centres = [s.mean(0) / np.linalg.norm(s.mean(0)) for s in strips]
        se = for_engine(ws.loaded.engine)
        Usum = np.zeros((n, 3))
        Isum = np.zeros((n, 3))
        Psum = np.zeros(3)
        Csum = np.zeros((3, 3))
        hit = set()
        for dd, U, I in got:
            near = [float(dd[:3] @ c) for c in centres]
            assert max(near) > np.cos(np.deg2rad(1.5)), dd   # each part points at one strip
            hit.add(int(np.argmax(near)))
            assert np.deg2rad(0.5) < dd[3] < np.deg2rad(6), dd   # filtered over a strip's extent
            Usum += U
            Isum += I
            Psum += dd[4:7]
            Csum += dd[8:20].reshape(3, 4)[:, :3]
        assert hit == {0, 1}   # the two strips, not one twice
        np.testing.assert_allclose(Psum, lamp.power(), rtol=1e-4)   # the parts' powers: the page's per-pixel U
        # and their cosine vectors (the page's Lambertian U per channel): the lamp's, int L w dw
        C = (lamp.radiance * lamp.pixel_solid_angles()[:, None]).T @ lamp.pixel_directions()
        np.testing.assert_allclose(Csum, C, rtol=1e-4, atol=1e-6 * np.abs(C).max())
        (U0,) = se.unshadowed(ws.eye(), [lamp])
        np.testing.assert_allclose(Usum, U0, rtol=1e-4, atol=1e-5 * float(U0.max()))
        np.testing.assert_allclose(Isum, se.radiance(ws.eye(), [lamp]), rtol=1e-3, atol=1e-4 * float(U0.max()))
