"""The mesh face-count limit (issue 27): a file's faces read from its header (or one scan of its
lines) for every mesh format, and a mesh over :data:`~ibrush.geometry.facecount.MAX_MESH_FACES`
refused with the limit named before it is parsed: by the command line, ``ibrush serve FOLDER``'s
catalog scene opened in the web app, and a scene file's parts together."""
from __future__ import annotations

import pytest
import trimesh

from ibrush.cli import main
from ibrush.core.errors import IbrushError
from ibrush.geometry import facecount
from ibrush.geometry.facecount import face_count
from ibrush.geometry.scene import load_scene

LIMIT = 300  # the limit these tests set: an icosphere of 3 subdivisions has 1,280 faces


@pytest.fixture
def mesh():
    return trimesh.creation.icosphere(3)


@pytest.mark.parametrize("kind", ["obj", "ply", "ply-ascii", "stl", "stl-ascii", "off", "glb"])
def test_the_face_count_is_read_without_parsing(kind, mesh, tmp_path):
    ext = kind.split("-")[0]
    p = tmp_path / f"m.{ext}"
    if kind == "ply-ascii":
        p.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="ascii"))
    elif kind == "stl-ascii":
        p.write_text(trimesh.exchange.stl.export_stl_ascii(mesh))
    else:
        mesh.export(p)
    assert face_count(p) == len(mesh.faces) == 1280


def test_an_obj_counted_across_block_boundaries(tmp_path, monkeypatch):
    monkeypatch.setattr(facecount, "_CHUNK", 7)  # every line split between two blocks
    p = tmp_path / "m.obj"
    p.write_text("# f in a comment\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nvn 0 0 1\nf 1 3 2\nf 2 3 1")
    assert face_count(p) == 3


@pytest.fixture
def over_limit(monkeypatch):
    """The limit lowered to :data:`LIMIT`, and the mesh parser made to fail the test if it runs."""
    monkeypatch.setattr(facecount, "MAX_MESH_FACES", LIMIT)

    def parse(*a, **k):
        raise AssertionError("the mesh was parsed before its face count was checked")
    monkeypatch.setattr(trimesh, "load", parse)


def test_a_mesh_over_the_limit_is_refused_before_it_is_parsed(mesh, tmp_path, over_limit):
    mesh.export(tmp_path / "big.ply")
    with pytest.raises(IbrushError, match="1,280 faces, over the limit of 300"):
        load_scene(tmp_path / "big.ply")


def test_the_command_line_names_the_limit(mesh, tmp_path, over_limit, capsys):
    mesh.export(tmp_path / "big.obj")
    assert main(["info", str(tmp_path / "big.obj")]) != 0
    assert "over the limit of 300" in capsys.readouterr().err


def test_a_scene_s_parts_count_together(tmp_path, monkeypatch):
    """Two parts of 200 faces each are under a limit of 300 one by one, over it together."""
    monkeypatch.setattr(facecount, "MAX_MESH_FACES", LIMIT)
    m = trimesh.creation.icosphere(2)  # 320 faces: cut to 200
    small = trimesh.Trimesh(m.vertices, m.faces[:200], process=False)
    for name, shift in (("a", 0.0), ("b", 3.0)):
        trimesh.Trimesh(small.vertices + shift, small.faces, process=False).export(tmp_path / f"{name}.ply")
    (tmp_path / "s.toml").write_text('name = "two parts"\n[[parts]]\nname = "a"\nfile = "a.ply"\n'
                                     '[[parts]]\nname = "b"\nfile = "b.ply"\n')
    with pytest.raises(IbrushError, match="400 triangles, over the limit of 300"):
        load_scene(tmp_path / "s.toml")
    monkeypatch.setattr(facecount, "MAX_MESH_FACES", 400)
    assert len(load_scene(tmp_path / "s.toml").faces) <= 400


def test_the_web_app_refuses_a_catalog_mesh_over_the_limit_with_a_4xx(mesh, tmp_path, over_limit):
    from apptools import open_session, serve_app

    from ibrush.web.catalog import SceneCatalog

    d = tmp_path / "scenes"
    d.mkdir()
    mesh.export(d / "big.ply")
    with serve_app(tmp_path / "sessions", catalog=SceneCatalog([d]), raise_server_exceptions=False) as c:
        ids = [s["id"] for s in c.get("/api/scenes").json()["scenes"] if "big" in s["id"]]
        assert ids, c.get("/api/scenes").json()
        sid, st = open_session(c, ids[0], failed_ok=True)
        assert not st["ready"] and "over the limit of 300" in st["progress"]["error"], st["progress"]
        r = c.put(f"/api/sessions/{sid}/tonemap", json={"key": 0.2})
        assert r.status_code == 400 and "over the limit of 300" in r.json()["error"], r.text
