"""The key-light tool through the web API: POST /api/sessions/{sid}/lighting/keylight."""
from __future__ import annotations

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import open_session, paint_at, serve_app  # noqa: E402

SCENE = "builtin:statue"


@pytest.fixture(scope="module")
def client(session_root):
    with serve_app(session_root, SCENE) as c:
        yield c


def test_key_light_endpoint_sets_an_undoable_sun(client):
    sid, st = open_session(client, SCENE)
    shadow = paint_at(client, sid, st, (0.35, 0.0, -0.35), (0.05, 0.05, 0.05))     # next to the statue base
    lit = [paint_at(client, sid, st, p, (0.9, 0.85, 0.8)) for p in ((1.6, 0.0, 1.2), (-1.5, 0.0, 1.4))]
    r = client.post(f"/api/sessions/{sid}/lighting/keylight", json={"lit": lit, "shadow": [shadow]})
    assert r.status_code == 200, r.text
    out = r.json()
    d = out["direction"]
    assert abs(sum(x * x for x in d) - 1) < 1e-6
    assert d[1] > 0.0                       # above the horizon: it lights the ground strokes
    assert out["score"] == 1.0
    L = client.get(f"/api/sessions/{sid}/lighting").json()
    assert len(L["sharp"]) == 1 and L["sharp"][0]["kind"] == "disc"
    assert client.post(f"/api/sessions/{sid}/undo").status_code == 200
    assert len(client.get(f"/api/sessions/{sid}/lighting").json().get("sharp", [])) == 0
    bad = client.post(f"/api/sessions/{sid}/lighting/keylight", json={"lit": ["nope"], "shadow": [shadow]})
    assert bad.status_code in (400, 404, 422) and "no stroke with id 'nope'" in bad.text
    both = client.post(f"/api/sessions/{sid}/lighting/keylight", json={"lit": [shadow], "shadow": [shadow]})
    assert both.status_code in (400, 422) and "both lit and shadow" in both.text
    # fit_size false keeps the given size exactly; the reply says whether the size was fitted
    fixed = client.post(f"/api/sessions/{sid}/lighting/keylight",
                        json={"lit": lit, "shadow": [shadow], "radius_deg": 1.5, "fit_size": False})
    assert fixed.status_code == 200, fixed.text
    assert fixed.json()["radius_fitted"] is False and fixed.json()["radius_deg"] == pytest.approx(1.5)
    L = client.get(f"/api/sessions/{sid}/lighting").json()
    assert L["sharp"][0]["radius"] == pytest.approx(1.5 * 3.141592653589793 / 180)


def _as_saved(session_root, sid):
    """The lighting and per-stroke results ``ibrush solve SESSION`` derives from the saved session
    (:func:`ibrush.commands.solve.solve_saved_session`'s path: load, solve, stroke results)."""
    from ibrush.session.model import Session

    ses = Session.load(session_root / sid)
    ses.solve(commit=False)
    return ses.lighting, {k: r.rendered for k, r in ses.stroke_results().items()}


def test_key_light_stays_through_a_toggle_and_on_the_command_line(client, session_root):
    """Issue 23: key light, then one stroke toggled off and on: the lighting and the stroke list are
    what they were (the lobes are solved around the fixed sun both times; they used to become a full
    sky over the sun, the shadow stroke 100 x too bright), and the saved session solves to it."""
    import numpy as np

    sid, st = open_session(client, SCENE)
    shadow = paint_at(client, sid, st, (0.35, 0.0, -0.35), (0.05, 0.05, 0.05))
    lit = [paint_at(client, sid, st, p, (0.9, 0.85, 0.8)) for p in ((1.6, 0.0, 1.2), (-1.5, 0.0, 1.4))]
    assert client.post(f"/api/sessions/{sid}/lighting/keylight", json={"lit": lit, "shadow": [shadow]}).status_code == 200

    def state():
        L = client.get(f"/api/sessions/{sid}/lighting").json()
        rows = {s["id"]: s for s in client.get(f"/api/sessions/{sid}").json()["strokes"]}
        return L, rows

    L0, rows0 = state()
    for on in (False, True):
        r = client.patch(f"/api/sessions/{sid}/strokes/{lit[0]}", json={"enabled": on})
        assert r.status_code == 200, r.text
    L1, rows1 = state()
    assert len(L1["sharp"]) == 1 and L1["sharp"][0] == L0["sharp"][0]
    c0, c1 = np.array(L0["coeffs"]), np.array(L1["coeffs"])
    np.testing.assert_allclose(c1, c0, rtol=1e-6, atol=1e-9 * c0.max())
    for k, row in rows0.items():
        np.testing.assert_allclose(rows1[k]["rendered"], row["rendered"], rtol=1e-6, atol=1e-9)
    for k in lit:  # the sun alone lights them (calibrated to the engine's rendering of it)
        assert rows1[k]["residual"] < 0.01, (k, rows1[k]["delta"])
    # the lobes do not light the shadow stroke: what it gets is the sun's penumbra at its edge (the
    # search's visibility samples vs. the engine's ray casts), not 100 x its colour
    assert np.mean(rows1[shadow]["rendered"]) < 5 * np.mean(rows1[shadow]["hdr"]), rows1[shadow]["delta"]
    Lc, rendered = _as_saved(session_root, sid)
    assert len(Lc.sharp) == 1
    np.testing.assert_allclose(Lc.coeffs, c1, rtol=1e-6, atol=1e-9 * c1.max())
    for k, row in rows1.items():
        np.testing.assert_allclose(rendered[k], row["rendered"], rtol=1e-6, atol=1e-9)


def test_the_sun_travels_in_the_stroke_file(client, session_root, tmp_path):
    """Issue 23: the page's "Strokes (JSON)" carries the key light (solver.fixed), and ``ibrush solve``
    of that file solves around it to the page's lighting and prints it."""
    import json

    import numpy as np
    from ibrush.cli import main as cli_main

    sid, st = open_session(client, SCENE)
    shadow = paint_at(client, sid, st, (0.35, 0.0, -0.35), (0.05, 0.05, 0.05))
    lit = [paint_at(client, sid, st, p, (0.9, 0.85, 0.8)) for p in ((1.6, 0.0, 1.2), (-1.5, 0.0, 1.4))]
    assert client.post(f"/api/sessions/{sid}/lighting/keylight", json={"lit": lit, "shadow": [shadow]}).status_code == 200
    d = client.get(f"/api/sessions/{sid}/export/strokes.json").json()
    assert len(d["solver"]["fixed"]) == 1 and d["solver"]["fixed"][0]["kind"] == "disc"
    p = tmp_path / "strokes.json"
    p.write_text(json.dumps(d))
    rc = cli_main(["solve", "statue", str(p), "--out", str(tmp_path / "out"), "--quiet", "--env-height", "16",
                   "--spp", "4"])
    assert rc == 0
    got = json.loads((tmp_path / "out" / "lighting.json").read_text())
    page = client.get(f"/api/sessions/{sid}/lighting").json()
    assert len(got["sharp"]) == 1
    np.testing.assert_allclose(got["sharp"][0]["radiance"], page["sharp"][0]["radiance"], rtol=1e-12)
    c = np.array(page["coeffs"])
    np.testing.assert_allclose(np.array(got["coeffs"]), c, rtol=1e-6, atol=1e-6 * c.max())
