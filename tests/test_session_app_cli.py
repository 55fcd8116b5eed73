"""One session model for the web app and the command line (issue 11): what the app saves opens in
the CLI, the app's folders of before (``ibrush-web-session`` version 1) open in both, and
``ibrush solve SESSION`` / ``ibrush validate --lighting SESSION`` give the app's lighting,
per-stroke results and image."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import open_session, paint, serve_app, wait_ready  # noqa: E402
from conftest import scene_of  # noqa: E402
from ibrush.cli import main  # noqa: E402
from ibrush.lighting.model import Lighting  # noqa: E402
from ibrush.session.model import Session  # noqa: E402

SCENE = "builtin:sphere"

#: a folder the app saved before version 2 (made with main at 5e64863 by painting two strokes on
#: builtin:sphere, changing the exposure twice, recolouring stroke 1 and undoing the last exposure)
LEGACY = Path(__file__).parent / "data" / "web_session_v1"
LEGACY_ID = "cD_5ITy0t9s0leaD"


def _legacy_json():
    d = json.loads((LEGACY / LEGACY_ID / "session.json").read_text())
    h = json.loads((LEGACY / LEGACY_ID / "history.json").read_text())
    return d, h


def test_legacy_app_folder_opens_in_the_cli():
    d, h = _legacy_json()
    s = Session.load(LEGACY / LEGACY_ID)  # the scene from the app's catalog id builtin:sphere
    assert s.scene.mesh_hash == d["mesh_hash"]
    assert s.history_labels() == ["start"] + [label for label, _ in h["undo"]] + [label for label, _ in h["redo"]]
    assert s.history_position == len(h["undo"]) and s.can_redo and not s.dirty
    doc = d["document"]
    np.testing.assert_array_equal(s.lighting.coeffs, np.array(doc["lighting"]["coeffs"]))
    assert [x.id for x in s.strokes] == [x["id"] for x in doc["strokes"]]
    np.testing.assert_array_equal(s.strokes[0].color, doc["strokes"][0]["color"])
    assert s.tonemap.key == doc["tonemap"]["key"] == 1.5
    assert s.camera.fov_axis == "y" and list(s.camera.origin) == d["camera"]["origin"]
    s.redo()  # the undone exposure change comes back
    assert s.tonemap.key == 2.5
    s.undo()
    s.undo()  # before the recolour
    assert list(s.strokes[0].color) == h["undo"][-1][1]["strokes"][0]["color"]
    # validate reads it too (validation/inputs.py -> Session.load)
    from validation.inputs import resolve

    inp = resolve(scene_of("sphere"), str(LEGACY / LEGACY_ID))
    assert inp.kind == "session" and len(inp.strokes) == 2
    np.testing.assert_array_equal(inp.lighting.coeffs, np.array(doc["lighting"]["coeffs"]))


def test_legacy_app_folder_opens_in_the_app_and_is_saved_in_the_new_format(tmp_path):
    d, h = _legacy_json()
    shutil.copytree(LEGACY, tmp_path / "root")
    with serve_app(tmp_path / "root", SCENE) as c:
        st = wait_ready(c, LEGACY_ID)
        assert st["warnings"] == []
        assert [x["id"] for x in st["strokes"]] == ["1", "2"]
        assert st["strokes"][0]["hdr"] == d["document"]["strokes"][0]["color"]
        L = Lighting.from_dict(c.get(f"/api/sessions/{LEGACY_ID}/lighting").json())
        np.testing.assert_array_equal(L.coeffs, np.array(d["document"]["lighting"]["coeffs"]))
        assert st["tonemap"]["key"] == 1.5 and st["can_redo"] and st["redo"] == ["exposure"]
        assert st["undo"] == ["recolor stroke 1"]
        assert c.post(f"/api/sessions/{LEGACY_ID}/redo").json() == {"redone": "exposure", "action": "exposure",
                                                                     "stroke": None, "tab": None, "by": None}
        assert c.get(f"/api/sessions/{LEGACY_ID}").json()["tonemap"]["key"] == 2.5
        for label, stroke in (("exposure", None), ("recolor stroke 1", "1"), ("paint diffuse stroke", None)):
            assert c.post(f"/api/sessions/{LEGACY_ID}/undo").json() == {"undone": label, "action": label,
                                                                        "stroke": stroke, "tab": None, "by": None}
        assert len(c.get(f"/api/sessions/{LEGACY_ID}").json()["strokes"]) == 1
    folder = tmp_path / "root" / LEGACY_ID
    saved = json.loads((folder / "session.json").read_text())
    assert saved["format"] == "ibrush-session" and saved["version"] == 2
    assert not (folder / "history.json").exists()
    t = Session.load(folder)
    assert t.history_position == 2 and len(t.strokes) == 1 and t.app["id"] == LEGACY_ID


def _paint_session(c):
    sid, st = open_session(c, SCENE)
    paint(c, sid, st, color=(1.0, 0.3, 0.1))
    assert c.post(f"/api/sessions/{sid}/lighting/preset", json={"name": "studio", "count": 642}).status_code == 200
    paint(c, sid, st, color=(1.0, 0.3, 0.1))
    assert c.put(f"/api/sessions/{sid}/tonemap", json={"key": 1.4}).status_code == 200
    paint(c, sid, st, color=(0.2, 0.4, 1.0), fracs=((0.3, 0.6), (0.35, 0.62)))
    cth, sth = np.cos(0.6), np.sin(0.6)
    R = [[cth, 0, sth], [0, 1, 0], [-sth, 0, cth]]
    assert c.post(f"/api/sessions/{sid}/lighting/rotate", json={"matrix": R, "gesture": "ls"}).status_code == 200
    paint(c, sid, st, color=(0.9, 0.9, 0.9), brush="specular", fracs=((0.55, 0.35), (0.56, 0.36)))
    return sid


def test_the_cli_gives_the_apps_lighting_results_and_image(tmp_path):
    """Paint through the app's API on a 642-lobe preset, rotate the light sphere, paint again;
    then `ibrush solve SESSION` and `validate --lighting SESSION` agree with the app to 1e-6."""
    from PIL import Image

    from validation.inputs import resolve

    root = tmp_path / "sessions"
    with serve_app(root, SCENE) as c:
        sid = _paint_session(c)
        st = c.get(f"/api/sessions/{sid}").json()
        L_app = Lighting.from_dict(c.get(f"/api/sessions/{sid}/lighting").json())
        png_app = c.get(f"/api/sessions/{sid}/export/render.png").content
        strokes_file = tmp_path / "app.strokes.json"
        strokes_file.write_bytes(c.get(f"/api/sessions/{sid}/export/strokes.json").content)
        zipped = c.get(f"/api/sessions/{sid}/export/session.zip")
        assert zipped.status_code == 200 and zipped.headers["content-type"] == "application/zip"
    assert L_app.n_base == 642 and L_app.n == 643
    folder = root / sid
    # the downloaded session folder opens in the CLI with the same lighting
    import io
    import zipfile

    zipfile.ZipFile(io.BytesIO(zipped.content)).extractall(tmp_path / "unzipped")
    (down,) = list((tmp_path / "unzipped").iterdir())
    np.testing.assert_array_equal(Session.load(down).lighting.coeffs, L_app.coeffs)
    # the saved session: the same lighting
    ses = Session.load(folder)
    np.testing.assert_allclose(ses.lighting.coeffs, L_app.coeffs, rtol=1e-6, atol=1e-12)
    inp = resolve(scene_of("sphere"), str(folder))
    np.testing.assert_allclose(inp.lighting.coeffs, L_app.coeffs, rtol=1e-6, atol=1e-12)
    assert inp.tonemap.key == 1.4 and inp.camera.to_dict() == ses.camera.to_dict()
    # ibrush solve SESSION: re-solved on the session's (rotated, 642-lobe) grid
    out = tmp_path / "out"
    assert main(["solve", str(folder), "--out", str(out), "--env-height", "32", "--spp", "4", "--quiet"]) == 0
    L_cli = Lighting.load(out / "lighting.json")
    np.testing.assert_allclose(L_cli.centres, L_app.centres, rtol=0, atol=1e-12)
    scale = np.abs(L_app.coeffs).max()
    assert np.abs(L_cli.coeffs - L_app.coeffs).max() <= 1e-6 * scale
    rep = json.loads((out / "report.json").read_text())
    by_id = {r["id"]: r for r in rep["strokes"]}
    assert [x["id"] for x in st["strokes"]] == list(by_id)
    for x in st["strokes"]:
        r = by_id[x["id"]]
        assert r["status"] == x["status"]
        np.testing.assert_allclose(r["relative"], x["residual"], rtol=1e-6)
        np.testing.assert_allclose(r["rendered"], x["rendered"], rtol=1e-6, atol=1e-9)
    # the app's exported strokes: `ibrush solve SCENE STROKES` takes the grid they were solved on
    out2 = tmp_path / "out2"
    assert main(["solve", "sphere", str(strokes_file), "--out", str(out2), "--env-height", "32", "--spp", "4",
                 "--quiet"]) == 0
    L_str = Lighting.load(out2 / "lighting.json")
    np.testing.assert_allclose(L_str.centres, L_app.centres, rtol=0, atol=1e-12)
    assert np.abs(L_str.coeffs - L_app.coeffs).max() <= 1e-6 * scale
    rep2 = {r["id"]: r for r in json.loads((out2 / "report.json").read_text())["strokes"]}
    for x in st["strokes"]:
        np.testing.assert_allclose(rep2[x["id"]]["relative"], x["residual"], rtol=1e-6)
        np.testing.assert_allclose(rep2[x["id"]]["rendered"], x["rendered"], rtol=1e-6, atol=1e-9)
    a = np.asarray(Image.open(out / "render.png"), np.int16)
    b = np.asarray(Image.open(__import__("io").BytesIO(png_app)), np.int16)
    assert a.shape == b.shape and np.abs(a - b).max() <= 1
    assert a[..., :3].std() > 5  # an image, not a blank


def test_solve_session_errors_are_clear(tmp_path, capsys):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "session.json").write_text('{"format": "ibrush-session", "version": 7}')
    assert main(["solve", str(tmp_path / "s"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "unknown session version 7" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
