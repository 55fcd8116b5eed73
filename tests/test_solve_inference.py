"""``ibrush solve STROKES.json`` (scene from the stroke file) and ``ibrush solve SESSION``; an explicit
scene still wins and is checked against the stroke file's mesh hash."""
import json
import shutil

import pytest

from ibrush.cli import main
from ibrush.geometry.scene import load_scene
from ibrush import strokes as S

SCENE_TOML = """
name = "infer_sphere"
[mesh]
builtin = "sphere"
params = { subdivisions = 3, radius = 1.0 }
[camera]
origin = [0.0, 0.6, 3.6]
target = [0.0, 0.0, 0.0]
resolution = [48, 48]
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("infer")
    (d / "scenes").mkdir()
    (d / "scenes" / "ball.toml").write_text(SCENE_TOML)
    sc = load_scene(d / "scenes" / "ball.toml")
    a = S.from_screen(sc, sc.camera, [[20, 20], [26, 24]], (0.6, 0.4, 0.3), "diffuse", radius=3, id="warm")
    (d / "paint").mkdir()
    S.save_strokes(d / "paint" / "strokes.json", [a], sc)
    return d, sc


def _run(capsys, *args):
    rc = main(["solve", *map(str, args), "--quiet", "--env-height", "16", "--spp", "4"])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_saved_stroke_files_name_their_scene_relative_to_themselves(files):
    d, sc = files
    meta = json.loads((d / "paint" / "strokes.json").read_text())["scene"]
    assert meta["file"] == "../scenes/ball.toml" and meta["mesh_hash"] == sc.mesh_hash


def test_solve_takes_the_scene_from_the_stroke_file(files, capsys, tmp_path, monkeypatch):
    d, sc = files
    monkeypatch.chdir(tmp_path)  # relative to the stroke file, not to the working folder
    rc, stdout, stderr = _run(capsys, d / "paint" / "strokes.json", "--out", "out")
    assert rc == 0, stderr
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    assert rep["scene_file"] == str((d / "scenes" / "ball.toml").resolve())
    assert rep["mesh_hash"] == sc.mesh_hash and rep["scene"] == "infer_sphere"
    # the same result as with the scene given explicitly
    rc, _, stderr = _run(capsys, d / "scenes" / "ball.toml", d / "paint" / "strokes.json", "--out", "out2")
    assert rc == 0, stderr
    a = json.loads((tmp_path / "out" / "lighting.json").read_text())["coeffs"]
    b = json.loads((tmp_path / "out2" / "lighting.json").read_text())["coeffs"]
    assert a == b


def test_an_explicit_scene_wins_and_is_checked(files, capsys, tmp_path):
    d, _ = files
    other = tmp_path / "other.toml"
    other.write_text(SCENE_TOML.replace("radius = 1.0", "radius = 1.5"))  # a surface the strokes are not on
    rc, _, stderr = _run(capsys, other, d / "paint" / "strokes.json", "--out", tmp_path / "o")
    assert rc == 2 and "field 'scene.mesh_hash'" in stderr and "another scene or mesh" in stderr
    assert not (tmp_path / "o").exists()
    # issue 23: the same surface prepared otherwise (another subdivision): re-covered, one warning
    other.write_text(SCENE_TOML.replace("subdivisions = 3", "subdivisions = 2"))
    rc, _, stderr = _run(capsys, other, d / "paint" / "strokes.json", "--out", tmp_path / "o")
    assert rc == 0, stderr
    assert stderr.count("warning: the mesh changed since this stroke file was saved") == 1


def test_a_missing_or_absent_scene_reference_is_one_clear_error(files, capsys, tmp_path):
    d, _ = files
    meta = json.loads((d / "paint" / "strokes.json").read_text())
    meta["scene"]["file"] = "gone.toml"
    (tmp_path / "a.json").write_text(json.dumps(meta))
    rc, _, stderr = _run(capsys, tmp_path / "a.json", "--out", tmp_path / "o")
    assert rc == 2 and stderr.startswith(f"error: {tmp_path / 'a.json'}: field 'scene.file': ")
    assert "does not exist" in stderr and stderr.count("\n") == 1
    del meta["scene"]["file"]
    meta["scene"]["name"] = "no_such_scene"
    (tmp_path / "b.json").write_text(json.dumps(meta))
    rc, _, stderr = _run(capsys, tmp_path / "b.json", "--out", tmp_path / "o")
    assert rc == 2 and "names no scene file" in stderr and "field 'scene.file'" in stderr
    rc, _, stderr = _run(capsys, d / "scenes" / "ball.toml", "--out", tmp_path / "o")
    assert rc == 2 and "give a stroke file" in stderr
    assert not (tmp_path / "o").exists()


def test_the_stroke_file_and_scene_move_together(files, capsys, tmp_path):
    d, _ = files
    shutil.copytree(d, tmp_path / "moved")
    rc, _, stderr = _run(capsys, tmp_path / "moved" / "paint" / "strokes.json", "--out", tmp_path / "o")
    assert rc == 0, stderr
    rep = json.loads((tmp_path / "o" / "report.json").read_text())
    assert rep["scene_file"] == str((tmp_path / "moved" / "scenes" / "ball.toml").resolve())


def test_a_builtin_scene_by_name(capsys, tmp_path, sphere_scene):
    sc = sphere_scene
    st = S.from_vertices(sc, [0, 1, 2], (0.3, 0.3, 0.3), id="a")
    S.save_strokes(tmp_path / "s.json", [st], sc)
    assert json.loads((tmp_path / "s.json").read_text())["scene"]["file"] == "builtin:sphere"
    rc, _, stderr = _run(capsys, tmp_path / "s.json", "--out", tmp_path / "o")
    assert rc == 0, stderr


def test_solve_a_saved_session_with_its_own_strokes(files, capsys, tmp_path):
    from ibrush.session.model import Session

    d, sc = files
    strokes, _ = S.load_strokes(d / "paint" / "strokes.json", sc)
    ses = Session(sc, scene_ref=str(d / "scenes" / "ball.toml"))
    ses.add_stroke(strokes[0])
    ses.save(tmp_path / "ses")
    rc, stdout, stderr = _run(capsys, tmp_path / "ses", "--out", tmp_path / "o")
    assert rc == 0, stderr
    rep = json.loads((tmp_path / "o" / "report.json").read_text())
    assert [r["id"] for r in rep["strokes"]] == ["warm"] and rep["mesh_hash"] == sc.mesh_hash
    assert rep["scene_file"] == str(d / "scenes" / "ball.toml")
