"""Each bad input to the forward commands: one clear message naming file and field, exit code 2,
nothing written."""
import numpy as np
import pytest

from ibrush.cli import main

GOOD_MESH = """v 0 0 0
v 1 0 0
v 0 1 0
v 0 0 1
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""


def _scene(tmp_path, body, mesh=GOOD_MESH, mesh_name="m.obj"):
    if mesh is not None:
        (tmp_path / mesh_name).write_text(mesh) if isinstance(mesh, str) else (tmp_path / mesh_name).write_bytes(mesh)
    p = tmp_path / "s.toml"
    p.write_text(body)
    return p


def _run(capsys, tmp_path, scene):
    out = tmp_path / "out.png"
    code = main(["render", str(scene), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert not out.exists() and not list(tmp_path.glob(".out.png*"))
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1
    return err


CASES = {
    "missing mesh": ('[mesh]\nfile = "nope.obj"\n', None, ["s.toml", "mesh.file", "nope.obj", "does not exist"]),
    "unreadable mesh": ('[mesh]\nfile = "m.ply"\n', b"ply\nformat garbage\n\x00\x01", ["mesh.file", "could not read"]),
    "empty mesh": ('[mesh]\nfile = "m.obj"\n', "# nothing\n", ["empty"]),
    "nan vertices": ('[mesh]\nfile = "m.obj"\n', GOOD_MESH.replace("v 1 0 0", "v nan 0 0"), ["NaN", "mesh"]),
    "unknown material": ('[mesh]\nfile = "m.obj"\n[materials.default]\ntype = "velvet"\n', GOOD_MESH,
                         ["materials.default.type", "velvet", "unknown material type"]),
    "bad material field": ('[mesh]\nfile = "m.obj"\n[materials.default]\ntype = "roughplastic"\nalpha = "x"\n',
                           GOOD_MESH, ["materials.default", "Mitsuba refused"]),
    "malformed toml": ('[mesh\nfile = "m.obj"\n', GOOD_MESH, ["s.toml", "malformed TOML"]),
    "no mesh table": ('name = "x"\n', GOOD_MESH, ["'mesh'"]),
    "unknown field": ('[mesh]\nfile = "m.obj"\n[camera]\nzoom = 3\n', GOOD_MESH, ["camera.zoom"]),
    "camera looking away": ('[mesh]\nfile = "m.obj"\n[camera]\norigin = [0.2, 0.2, 5]\ntarget = [0.2, 0.2, 10]\n',
                            GOOD_MESH, ["camera", "looks away"]),
    "camera inside": ('[mesh]\nfile = "m.obj"\n[camera]\norigin = [0.15, 0.15, 0.15]\ntarget = [1, 1, 1]\n',
                      GOOD_MESH, ["camera.origin", "inside the mesh"]),
    "bad resolution": ('[mesh]\nfile = "m.obj"\n[camera]\nresolution = [0, 10]\n', GOOD_MESH, ["camera.resolution"]),
    "bad up": ('[mesh]\nfile = "m.obj"\nup = "w"\n', GOOD_MESH, ["mesh.up"]),
    "unknown builtin": ('[mesh]\nbuiltin = "dodo"\n', None, ["mesh.builtin", "teapot"]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scene_inputs(case, tmp_path, capsys):
    body, mesh, needles = CASES[case]
    err = _run(capsys, tmp_path, _scene(tmp_path, body, mesh, "m.ply" if "m.ply" in body else "m.obj"))
    for n in needles:
        assert n in err, err


def test_missing_scene_file(tmp_path, capsys):
    err = _run(capsys, tmp_path, tmp_path / "missing.toml")
    assert "missing.toml" in err and "does not exist" in err


def test_unknown_lighting_and_output_type(tmp_path, capsys):
    p = _scene(tmp_path, '[mesh]\nfile = "m.obj"\n')
    assert main(["render", str(p), "--lighting", "disco", "--out", str(tmp_path / "a.png")]) == 2
    assert "disco" in capsys.readouterr().err and not (tmp_path / "a.png").exists()
    assert main(["render", str(p), "--out", str(tmp_path / "a.jpg")]) == 2
    assert "--out" in capsys.readouterr().err


def test_bare_mesh_file_renders(tmp_path, capsys):
    (tmp_path / "m.obj").write_text(GOOD_MESH)
    out = tmp_path / "a.png"
    assert main(["render", str(tmp_path / "m.obj"), "--out", str(out)]) == 0
    from PIL import Image

    img = np.asarray(Image.open(out))
    assert img.shape == (512, 512, 3)
    # the framed mesh covers the image centre and differs from the corner (background)
    assert np.abs(img[256, 256].astype(int) - img[2, 2].astype(int)).sum() > 10


def test_info_reports_counts(capsys):
    assert main(["info", "builtin:teapot", "--json"]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert info["vertices"] > 1000 and info["components"] >= 4 and info["watertight"] is False
