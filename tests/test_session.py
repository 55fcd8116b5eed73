"""Design sessions (ibrush.session.model): edits, undo / redo, save / load, rotation."""
import json

import numpy as np
import pytest

from conftest import scene_of
from ibrush.core.errors import IbrushError
from ibrush.core.tonemap import ToneMap
from ibrush.session.model import Session
from ibrush import strokes as S


@pytest.fixture(scope="module")
def scene(sphere_scene):
    return sphere_scene


def _patch(scene, d, r):
    d = np.asarray(d, float) / np.linalg.norm(d)
    return np.nonzero(np.linalg.norm(scene.normals - d, axis=1) < r)[0]


def _stroke(scene, sid, d, color, brush="diffuse"):
    return S.from_vertices(scene, _patch(scene, d, 0.25), color, brush, id=sid)


def test_edits_undo_redo(scene):
    s = Session(scene)
    L0 = s.lighting
    assert not s.can_undo and not s.can_redo
    sol = s.add_stroke(_stroke(scene, "a", (0.5, 0.7, 1), (0.8, 0.5, 0.3)))
    assert sol.result("a").status == "ok" and s.lighting is sol.lighting
    La = s.lighting
    s.add_stroke(_stroke(scene, "b", (-1, 0, 0.5), (0.05, 0.05, 0.1)))
    Lb = s.lighting
    s.recolor("a", (0.2, 0.6, 0.9))
    assert list(s.stroke("a").color) == [0.2, 0.6, 0.9]
    s.set_enabled("b", False)
    s.remove_stroke("a")
    assert [x.id for x in s.strokes] == ["b"]
    labels = s.history_labels()
    assert labels[0] == "start" and labels[1:] == ["paint a", "paint b", "recolor a", "disable b", "delete a"]
    s.undo()  # un-delete
    s.undo()  # re-enable b
    s.undo()  # colour back
    assert [x.id for x in s.strokes] == ["a", "b"] and list(s.stroke("a").color) == [0.8, 0.5, 0.3]
    assert s.lighting is Lb
    s.undo()
    assert s.lighting is La and [x.id for x in s.strokes] == ["a"]
    s.undo()
    assert s.lighting is L0 and s.strokes == () and not s.can_undo
    assert not s.undo()
    s.redo()
    s.redo()
    assert s.lighting is Lb and s.can_redo
    # a new edit drops the redo branch
    s.set_brush("a", "specular")
    assert not s.can_redo and s.history_labels()[-1] == "brush a"
    assert s.lighting.n == 163  # the specular stroke's lobe
    with pytest.raises(IbrushError, match="no stroke"):
        s.recolor("zzz", (1, 1, 1))


def test_uncommitted_changes_and_commit(scene):
    s = Session(scene)
    base = _stroke(scene, "a", (0, 1, 1), (0.5, 0.5, 0.5))
    # growing a stroke on every mouse move, one history entry at mouse-up
    ids = base.vertex_ids
    for k in (3, 6, len(ids)):
        s.add_stroke(base.replace(vertex_ids=ids[:k], weights=np.ones(k)), commit=False)
    assert s.dirty and len(s.history_labels()) == 1
    assert s.commit("paint a")
    assert not s.commit("again")  # nothing changed
    assert s.history_labels() == ["start", "paint a"]
    s.recolor("a", (1, 0, 0), commit=False)
    assert s.can_undo and not s.can_redo
    s.undo()  # discards the uncommitted recolour only
    assert list(s.stroke("a").color) == [0.5, 0.5, 0.5] and s.history_labels() == ["start", "paint a"]


def test_paint_and_move_through_the_session(scene):
    s = Session(scene)
    s.paint([[230, 230], [260, 250]], (0.6, 0.4, 0.3), radius=20, stroke_id="p")
    st = s.stroke("p")
    assert st.n_vertices > 0 and st.camera is s.camera
    target = st.points[0] + np.array([0.1, -0.1, 0.0])
    s.move_stroke("p", 0, target)
    assert not np.allclose(s.stroke("p").points, st.points)
    assert s.history_labels()[-1] == "move p"


def test_save_load_round_trip(scene, tmp_path):
    s = Session(scene, tonemap=ToneMap(key=1.5, log_average=0.3))
    s.add_stroke(_stroke(scene, "a", (0.5, 0.7, 1), (0.8, 0.5, 0.3)))
    s.add_stroke(_stroke(scene, "b", (-1, 0.2, 0.5), (0.9, 0.9, 0.9), "specular"))
    s.recolor("a", (0.1, 0.2, 0.3))
    s.undo()
    p = s.save(tmp_path / "sess")
    assert p == tmp_path / "sess" / "session.json"
    t = Session.load(tmp_path / "sess")  # scene loaded from the saved reference
    assert t.scene.mesh_hash == scene.mesh_hash
    assert t.history_labels() == s.history_labels() and t.history_position == s.history_position
    assert t.can_redo and not t.dirty
    assert [x.key() for x in t.strokes] == [x.key() for x in s.strokes]
    np.testing.assert_allclose(t.lighting.coeffs, s.lighting.coeffs)
    np.testing.assert_allclose(t.lighting.centres, s.lighting.centres)
    assert t.tonemap == s.tonemap and t.camera.to_dict() == s.camera.to_dict()
    t.redo()
    assert list(t.stroke("a").color) == [0.1, 0.2, 0.3]
    t.undo()
    t.undo()
    assert [x.id for x in t.strokes] == ["a"]
    # a .json path works too; saving again replaces the arrays file, leaving one
    s.save(tmp_path / "x.json")
    s.save(tmp_path / "x.json")
    npz = sorted(f.name for f in tmp_path.iterdir() if f.suffix == ".npz")
    assert len(npz) == 1 and npz[0].startswith("x.")
    assert len(list((tmp_path / "sess").glob("*.npz"))) == 1
    Session.load(tmp_path / "x.json", scene)


def test_autosave_after_every_change(scene, tmp_path):
    s = Session(scene, autosave=tmp_path / "auto")
    s.add_stroke(_stroke(scene, "a", (0, 1, 1), (0.5, 0.5, 0.5)))
    assert len(Session.load(tmp_path / "auto", scene).strokes) == 1
    s.undo()
    assert len(Session.load(tmp_path / "auto", scene).strokes) == 0


def test_corrupt_and_foreign_sessions_are_clear_errors(scene, glossy_scene, tmp_path):
    s = Session(scene)
    s.add_stroke(_stroke(scene, "a", (0, 1, 1), (0.5, 0.5, 0.5)))
    d = tmp_path / "s"
    jp = s.save(d)
    good = jp.read_text()
    with pytest.raises(IbrushError, match="does not exist"):
        Session.load(tmp_path / "nowhere", scene)
    jp.write_text(good[: len(good) // 2])
    with pytest.raises(IbrushError, match="corrupt"):
        Session.load(d, scene)
    j = json.loads(good)
    j["version"] = 7
    jp.write_text(json.dumps(j))
    with pytest.raises(IbrushError, match="unknown session version 7"):
        Session.load(d, scene)
    jp.write_text(good)
    npz = d / json.loads(good)["arrays"]
    data = npz.read_bytes()
    npz.write_bytes(data[:-10] + b"0123456789")
    with pytest.raises(IbrushError, match="checksum"):
        Session.load(d, scene)
    npz.unlink()
    with pytest.raises(IbrushError, match="missing"):
        Session.load(d, scene)
    npz.write_bytes(data)
    # issue 23: a mesh of the same surface, prepared otherwise (another subdivision here), re-covers
    # the strokes from their points with one warning; a surface the strokes are not on is refused
    other = Session.load(d, glossy_scene)
    assert len(other.warnings) == 1 and "1 strokes re-covered" in other.warnings[0]
    assert other.strokes[0].n_vertices > 0 and int(other.strokes[0].vertex_ids.max()) < glossy_scene.n_vertices
    with pytest.raises(IbrushError, match="another mesh"):
        Session.load(d, scene_of("builtin:plane"))
    j = json.loads(good)
    del j["history"]
    jp.write_text(json.dumps(j))
    with pytest.raises(IbrushError, match="corrupt"):
        Session.load(d, scene)


def test_rotation_tool_and_retargeting(scene):
    s = Session(scene)
    a = _stroke(scene, "a", (0.5, 0.7, 1), (0.9, 0.6, 0.3))
    b = _stroke(scene, "b", (-1, 0, 0.6), (0.05, 0.07, 0.15))
    s.add_stroke(a)
    s.add_stroke(b)
    grab = int(a.vertex_ids[0])
    s.begin_rotation(grab)
    cursor = int(np.argmax(scene.normals @ np.array([0.1, 0.6, 1.0]) / np.linalg.norm([0.1, 0.6, 1.0])))
    st = s.rotate(cursor, iterations=40)
    assert np.linalg.norm(st.J) > 0.01 and st.error < 1e-2 * st.target
    L_rot = s.lighting
    assert s.dirty
    s.end_rotation()
    assert s.history_labels()[-1] == "rotate" and s.lighting is L_rot
    # strokes now carry the colours they show under the rotated lighting, so re-solving keeps it
    I = s.radiance()
    for x in s.strokes:
        front = s.solver.view(x.eye).front[x.vertex_ids]  # b is partly back-facing
        assert front.any()
        c = (x.weights[front, None] * I[x.vertex_ids[front]]).sum(0) / x.weights[front].sum()
        np.testing.assert_allclose(x.color, c, rtol=1e-5, atol=1e-7)
    sol = s.solve()
    for r in sol.results:
        assert np.linalg.norm(r.rendered - r.target) < 0.1 * np.linalg.norm(r.target) + 1e-3
    s.undo()
    s.undo()
    assert [list(x.color) for x in s.strokes] == [[0.9, 0.6, 0.3], [0.05, 0.07, 0.15]]
    with pytest.raises(IbrushError, match="no rotation"):
        s.rotate(cursor)


def test_sharp_lights_in_history_and_saved_sessions(scene, tmp_path):
    from ibrush.geometry import sphere
    from ibrush.lighting.model import SUN_RADIUS, SharpLight

    img = np.ones((32, 64, 3)) * [3.0, 2.0, 1.0]
    mask = np.zeros((32, 64), bool)
    mask[5:8, 10:20] = True
    lamp = SharpLight.region_from_mask(img, mask, name="lamp")
    sun = SharpLight.disc([0.3, 0.8, 0.2], SUN_RADIUS, power=(2.0, 2.0, 1.5), name="sun")
    s = Session(scene)
    L1 = s.lighting.with_sharp(sun).with_sharp(lamp)
    s.set_lighting(L1, "add lights")
    R = sphere.rotation_matrix(0.0, 0.6, 0.0)
    s.set_lighting(s.lighting.rotated(R), "rotate")
    s.set_lighting(s.lighting.copy(), "copy")
    s.undo()
    p = s.save(tmp_path / "sess")
    meta = json.loads(p.read_text())
    assert len([k for k in np.load(p.parent / meta["arrays"]).files if k.endswith(".pixels")]) == 1
    t = Session.load(p)
    assert t.history_labels() == s.history_labels() and t.history_position == s.history_position
    d = sphere.latlong_pixel_directions(32, 64).reshape(-1, 3)
    np.testing.assert_allclose(t.lighting.evaluate(d), s.lighting.evaluate(d), atol=1e-12)
    assert [x.name for x in t.lighting.sharp] == ["sun", "lamp"]
    np.testing.assert_allclose(t.lighting.sharp[1].direction, R @ lamp.direction, atol=1e-12)
    t.undo()
    np.testing.assert_allclose(t.lighting.total_power(), L1.total_power(), rtol=1e-12)
    t.undo()
    assert t.lighting.sharp == []


def test_scaled_regions_store_their_arrays_once(scene, tmp_path):
    """Mask-group edits scale a region per history step: the npz keeps the source arrays once and
    each state a per-light RGB scale."""
    from ibrush.lighting.model import SharpLight

    img = np.ones((32, 64, 3)) * [3.0, 2.0, 1.0]
    mask = np.zeros((32, 64), bool)
    mask[5:12, 10:40] = True
    lamp = SharpLight.region_from_mask(img, mask, name="lamp")
    s = Session(scene)
    base = s.lighting
    for k in range(12):
        s.set_lighting(base.with_sharp(lamp.scaled([1 + 0.1 * k, 1.0, 0.5])).rotated(np.eye(3)), f"scale {k}")
    p = s.save(tmp_path / "sess")
    meta = json.loads(p.read_text())
    npz = np.load(p.parent / meta["arrays"])
    assert len([k for k in npz.files if k.endswith(".radiance")]) == 1
    t = Session.load(p)
    np.testing.assert_allclose(t.lighting.sharp[0].radiance, lamp.radiance * [2.1, 1.0, 0.5], rtol=1e-12)
    t.undo()
    np.testing.assert_allclose(t.lighting.sharp[0].power(), lamp.power() * [2.0, 1.0, 0.5], rtol=1e-12)
    # saved again from the loaded session: still one copy
    p2 = t.save(tmp_path / "sess2")
    npz2 = np.load(p2.parent / json.loads(p2.read_text())["arrays"])
    assert len([k for k in npz2.files if k.endswith(".radiance")]) == 1
    # a bad scale is one clear error naming the field
    bad = json.loads(p.read_text())
    for ent in bad["lightings"].values():
        for x in ent["sharp"]:
            x["scale"] = [1.0, -2.0, 1.0]
    p.write_text(json.dumps(bad))
    with pytest.raises(IbrushError, match=r"scale.*non-negative|non-negative"):
        Session.load(p)
