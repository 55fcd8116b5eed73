"""Sessions and stroke files saved by every format version so far open in the command line and the page
(issue 23: an upgrade must not cost a user their work). The samples are in ``tests/data/corpus/``
(``README.md`` there says how each was made); a format change adds its sample there and here.

A file saved on an earlier preparation of its mesh (``mesh_hash`` differs: the loader now makes a
scan's winding consistent) opens with its strokes re-covered from their points and cameras and one
warning saying how many moved and by how much."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ibrush.cli import main as cli_main
from ibrush.core.errors import IbrushError
from ibrush.geometry.scene import load_scene
from ibrush.session.model import Session
from ibrush import strokes as S

DATA = Path(__file__).parent / "data"
CORPUS = DATA / "corpus"
WEB_V1 = DATA / "web_session_v1" / "cD_5ITy0t9s0leaD"
SCAN_V1 = CORPUS / "web_v1_scan" / "cD_5ITy0t9s0leaD"

#: every saved-session sample: (path, format, version, strokes in its current state)
SESSIONS = [(CORPUS / "session_v1", "ibrush-session", 1, 2), (CORPUS / "session_v2", "ibrush-session", 2, 2),
            (WEB_V1, "ibrush-web-session", 1, 2)]


@pytest.fixture(scope="module")
def scan():
    return load_scene(CORPUS / "scan.obj")


@pytest.mark.parametrize("path,fmt,version,n", SESSIONS, ids=lambda x: getattr(x, "name", str(x)))
def test_every_session_format_opens_and_solves(path, fmt, version, n):
    d = json.loads((path / "session.json").read_text())
    assert (d["format"], d["version"]) == (fmt, version)
    s = Session.load(path)
    assert s.warnings == [] and len(s.strokes) == n and len(s.history) >= 3
    assert all(st.n_vertices > 0 for st in s.strokes)
    s.solve(commit=False)
    assert all(r.status in ("ok", "partial", "disabled") for r in s.stroke_results().values())


def test_the_sessions_of_each_version_say_the_same_thing():
    """session_v2 is session_v1's edit sequence replayed by today's writer: same strokes, tone map and
    history labels (the v1 stroke 'a' was painted by vertices, v2's from the screen: colours compared)."""
    a, b = Session.load(CORPUS / "session_v1"), Session.load(CORPUS / "session_v2")
    assert [s.id for s in a.strokes] == [s.id for s in b.strokes]
    np.testing.assert_allclose([s.color for s in a.strokes], [s.color for s in b.strokes])
    assert a.tonemap == b.tonemap and [s.enabled for s in a.strokes] == [s.enabled for s in b.strokes]


def test_a_page_session_on_a_mesh_whose_preparation_changed_opens_with_one_warning(scan):
    with pytest.raises(IbrushError, match="give the scene file as well"):
        Session.load(SCAN_V1)  # its scene was an argument of 'ibrush serve'
    s = Session.load(SCAN_V1, scan)
    assert len(s.warnings) == 1, s.warnings
    assert "mesh changed" in s.warnings[0] and "2 strokes re-covered" in s.warnings[0]
    ref = Session.load(WEB_V1)  # the same session on the mesh it was painted on
    for x, y in zip(s.strokes, ref.strokes):
        # the scan has the sphere's vertices in the sphere's order: the same coverage
        np.testing.assert_array_equal(np.sort(x.vertex_ids), np.sort(y.vertex_ids))
        np.testing.assert_allclose(x.color, y.color)
    assert len(s.history) == len(ref.history)


def test_a_stroke_file_on_a_changed_mesh_and_a_page_session_solve_on_the_command_line(scan, tmp_path, capsys):
    strokes, meta = S.load_strokes(CORPUS / "strokes_v1_scan.json", scan)
    assert len(meta["warnings"]) == 1 and len(strokes) == 2 and max(meta["moves"]) < 1e-6
    rc = cli_main(["solve", str(CORPUS / "strokes_v1_scan.json"), "--out", str(tmp_path / "a"), "--quiet",
                   "--env-height", "16", "--spp", "4"])
    err = capsys.readouterr().err
    assert rc == 0 and err.count("warning: the mesh changed") == 1, err
    # issue 23: `ibrush solve SCENE SESSION` for a session whose scene came from 'ibrush serve'
    rc = cli_main(["solve", str(CORPUS / "scan.obj"), str(SCAN_V1), "--out", str(tmp_path / "b"), "--quiet",
                   "--env-height", "16", "--spp", "4"])
    err = capsys.readouterr().err
    assert rc == 0 and err.count("warning: the mesh changed") == 1, err
    rep = json.loads((tmp_path / "b" / "report.json").read_text())
    assert [r["id"] for r in rep["strokes"]] == ["1", "2"]


def test_a_stroke_file_off_the_surface_is_refused(scan, tmp_path):
    d = json.loads((CORPUS / "strokes_v1_scan.json").read_text())
    for st in d["strokes"]:
        st["points"] = (np.asarray(st["points"]) * 1.5).tolist()
    p = tmp_path / "far.json"
    p.write_text(json.dumps(d))
    with pytest.raises(IbrushError, match="another scene or mesh.*lies") as e:
        S.load_strokes(p, scan)
    assert e.value.field == "scene.mesh_hash"


def test_a_page_session_on_a_changed_mesh_opens_in_the_page(scan, tmp_path):
    pytest.importorskip("fastapi")
    from apptools import serve_app, wait_ready
    from ibrush.web.catalog import SceneCatalog

    shutil.copytree(SCAN_V1.parent, tmp_path / "root")
    sid = SCAN_V1.name
    with serve_app(tmp_path / "root", "builtin:sphere", catalog=SceneCatalog(extra=[str(CORPUS / "scan.obj")])) as c:
        st = wait_ready(c, sid)
        assert len(st["warnings"]) == 1 and "2 strokes re-covered" in st["warnings"][0], st["warnings"]
        assert [x["id"] for x in st["strokes"]] == ["1", "2"]
        assert all(x["n_vertices"] > 0 for x in st["strokes"])
