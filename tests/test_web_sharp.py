"""The web app's "Env map…" upload keeps a lamp sharp: the lighting gets a region light, the
mask cuts it by group, the session saves and restores it."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient  # noqa: E402

from ibrush.web.catalog import SceneCatalog  # noqa: E402
from ibrush.web.server import create_app  # noqa: E402

from test_web_api import SCENE, wait_ready  # noqa: E402
from test_web_envedit import mask_png, sky_exr  # noqa: E402


def test_env_upload_splits_a_lamp_and_the_mask_cuts_it(tmp_path):
    from ibrush.lighting import Lighting

    def lamp(img):
        img[6:9, 10:14] = 200.0  # a small bright lamp in the sky half

    def both(img):
        img[14:18, 30:34] = 150.0  # a lamp straddling the mask's sky / ground border (row 16)

    app = create_app(SceneCatalog(), tmp_path / "sessions", SCENE)
    with TestClient(app) as client:
        sid = client.post("/api/sessions", json={"scene": SCENE}).json()["id"]
        wait_ready(client, sid)
        blob, img = sky_exr(tmp_path, fill=lambda im: (lamp(im), both(im)))
        r = client.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("sky.exr", blob, "image/x-exr")})
        assert r.status_code == 200, r.text
        L = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
        assert len(L.sharp) == 2 and all(x.kind == "region" for x in L.sharp)
        from ibrush import sphere

        om = sphere.latlong_pixel_solid_angles(32, 64)
        np.testing.assert_allclose(L.total_power(), np.einsum("hwc,hw->c", img.astype(np.float64), om), rtol=0.03)
        r = client.post(f"/api/sessions/{sid}/lighting/mask", files={"file": ("m.png", mask_png(), "image/png")})
        assert r.status_code == 200, r.text
        M = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
        assert len(M.sharp) == 3  # the border lamp is cut in two
        np.testing.assert_allclose(M.total_power(), L.total_power(), rtol=1e-6)
    # a new app on the same folder restores the sharp lights
    app2 = create_app(SceneCatalog(), tmp_path / "sessions", SCENE)
    with TestClient(app2) as client:
        wait_ready(client, sid)
        N = Lighting.from_dict(client.get(f"/api/sessions/{sid}/lighting").json())
        assert len(N.sharp) == 3
        np.testing.assert_allclose(N.total_power(), M.total_power(), rtol=1e-6)
