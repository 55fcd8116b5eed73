"""Strokes (ibrush.strokes): painting from the screen and from world points, the stroke-file
format and its schema, recolouring and dragging along the surface (paper §3.1, §3.2, §4.3)."""
import json
import math

import numpy as np
import pytest

from ibrush.core.errors import IbrushError
from ibrush.geometry.builtin import make_builtin
from ibrush.geometry.camera import Camera
from ibrush.geometry.scene import build_scene
from ibrush import strokes as S


@pytest.fixture(scope="module")
def sphere(sphere_scene):
    return sphere_scene


@pytest.fixture(scope="module")
def plane():
    V, F = make_builtin("plane", size=4.0, resolution=40)
    return build_scene(name="flat", raw_parts=[("plane", V, F)],
                       camera=Camera(origin=(0.0, 4.0, 0.01), target=(0.0, 0.0, 0.0), resolution=(200, 200)))


# --------------------------------------------------------------------------- painting
def test_screen_stroke_covers_visible_vertices_near_the_hit_points(sphere):
    cam = sphere.camera
    poly = [[200, 210], [256, 236], [300, 280]]
    st = S.from_screen(sphere, cam, poly, (0.8, 0.5, 0.2), "diffuse", radius=20, id="a")
    assert st.id == "a" and st.brush == "diffuse" and st.radius_units == "pixels"
    assert st.n_vertices > 5
    assert np.all((st.weights > 0) & (st.weights <= 1)) and st.weights.max() == 1.0
    assert np.all(np.diff(st.vertex_ids) > 0)
    # every covered vertex is seen by the camera
    assert S.seen_from(sphere, st.vertex_ids, cam).all()
    # the polyline lies on the surface (unit sphere) and projects back onto the screen polyline
    np.testing.assert_allclose(np.linalg.norm(st.points, axis=1), 1.0, atol=2e-3)
    c, r, _ = cam.project(st.points)
    assert np.hypot(c[0] - 200, r[0] - 210) < 0.5 and np.hypot(c[-1] - 300, r[-1] - 280) < 0.5
    # covered vertices lie within the brush radius (world size of 20 px at their depth) of the polyline
    rad = S.world_radii(st.points, cam, 20, "pixels")
    d = np.min(np.linalg.norm(sphere.vertices[st.vertex_ids][:, None] - st.points[None], axis=2), axis=1)
    assert np.all(d <= rad.max() * 1.01 + 0.06)  # plus one triangle for the nearest-vertex rule
    np.testing.assert_array_equal(st.screen, poly)
    # a bigger brush covers more
    big = S.from_screen(sphere, cam, poly, (0.8, 0.5, 0.2), radius=40)
    assert big.n_vertices > st.n_vertices and set(st.vertex_ids) <= set(big.vertex_ids)


def test_screen_stroke_that_misses_is_an_error(sphere):
    with pytest.raises(IbrushError, match="misses the object"):
        S.from_screen(sphere, sphere.camera, [[2, 2], [5, 3]], (1, 1, 1), id="off")


def test_pixel_radius_is_the_world_size_of_pixels_at_the_points_depth(sphere):
    cam = sphere.camera
    p = np.array([[0.0, 0.0, 1.0]])
    _, _, z = cam.project(p)
    expect = 10 * 2 * z[0] * math.tan(math.radians(cam.x_fov()) / 2) / cam.width
    assert S.world_radii(p, cam, 10, "pixels")[0] == pytest.approx(expect)
    assert S.world_radii(p, cam, 0.3, "world")[0] == 0.3


def test_world_point_stroke_projects_onto_the_surface(sphere):
    pts = np.array([[0.0, 0.3, 1.2], [0.2, 0.35, 1.1], [0.4, 0.4, 1.0]])
    st = S.from_world_points(sphere, pts, (1, 1, 1), "specular", radius=0.15, id="w")
    np.testing.assert_allclose(np.linalg.norm(st.points, axis=1), 1.0, atol=3e-3)
    dirs = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", st.points, dirs) > 0.99)
    V = sphere.vertices[st.vertex_ids]
    assert np.min(np.linalg.norm(V[:, None] - st.points[None], axis=2), axis=1).max() < 0.15 + 0.1
    assert st.brush == "specular" and st.faces.min() >= 0
    # world strokes are not restricted to what the camera sees (the solver reports those)
    back = S.from_world_points(sphere, [[0, 0, -1.0]], (1, 1, 1), radius=0.1)
    assert not S.seen_from(sphere, back.vertex_ids, sphere.camera).any()


def test_reflection_direction(sphere):
    v = int(np.argmax(sphere.vertices @ np.array([0, 0, 1.0])))
    cam = Camera(origin=(0, 0, 5.0), target=(0, 0, 0))
    st = S.from_vertices(sphere, [v], (1, 1, 1), "specular", camera=cam)
    np.testing.assert_allclose(st.weighted_reflection(sphere), sphere.normals[v] * np.sign(sphere.normals[v][2]),
                               atol=0.02)


@pytest.mark.parametrize("field,value,match", [
    ("color", (1.0, float("nan"), 0.0), "finite"),
    ("color", (1.0, float("inf"), 0.0), "finite"),
    ("color", (1.0, -0.1, 0.0), "non-negative"),
    ("color", (1.0, 1.0), "3 numbers"),
    ("brush", "glossy", "brush"),
    ("radius", -1.0, "radius"),
    ("radius_units", "miles", "radius_units"),
])
def test_stroke_validation_names_the_stroke_and_field(sphere, field, value, match):
    kw = dict(id="bad", vertex_ids=[0, 1], weights=[1, 1], color=(1, 1, 1), brush="diffuse", camera=sphere.camera,
              points=np.zeros((1, 3)))
    kw[field] = value
    with pytest.raises(IbrushError, match=match) as e:
        S.Stroke(**kw)
    assert "stroke 'bad'" in str(e.value)


def test_recolor_keeps_geometry(sphere):
    st = S.from_screen(sphere, sphere.camera, [[256, 256]], (1, 0, 0), radius=20, id="r")
    st2 = st.recolored((0, 0, 2.5))
    np.testing.assert_array_equal(st2.vertex_ids, st.vertex_ids)
    np.testing.assert_array_equal(st2.points, st.points)
    assert st2.id == st.id and list(st2.color) == [0, 0, 2.5] and list(st.color) == [1, 0, 0]
    assert st2.key() != st.key() and st2.geometry_key() == st.geometry_key()
    with pytest.raises(ValueError):
        st.vertex_ids[0] = 5  # immutable


# --------------------------------------------------------------------------- dragging
def _turning_angles(P, N):
    out = []
    for k in range(1, len(P) - 1):
        n = N[k]
        a = P[k] - P[k - 1]
        b = P[k + 1] - P[k]
        a -= a @ n * n
        b -= b @ n * n
        out.append(math.atan2(n @ np.cross(a, b), a @ b))
    return np.array(out)


def test_drag_on_a_plane_translates_the_stroke(plane):
    cam = plane.camera
    t = np.linspace(0, 1, 9)
    pts = np.stack([-0.6 + 0.8 * t, np.zeros_like(t), 0.3 * np.sin(3 * t)], 1)
    st = S.from_world_points(plane, pts, (1, 1, 1), camera=cam, radius=0.12, id="m")
    target = st.points[3] + np.array([0.5, 0.0, 0.4])
    mv = S.move_stroke(plane, st, 3, target, camera=cam)
    np.testing.assert_allclose(mv.points[3], target, atol=1e-6)
    # a rigid motion in the plane: edge lengths and turning angles kept
    L0 = np.linalg.norm(np.diff(st.points, axis=0), axis=1)
    L1 = np.linalg.norm(np.diff(mv.points, axis=0), axis=1)
    np.testing.assert_allclose(L1, L0, rtol=1e-4, atol=1e-6)
    N = np.tile([0, 1.0, 0], (len(pts), 1))
    np.testing.assert_allclose(_turning_angles(mv.points, N), _turning_angles(st.points, N), atol=1e-4)
    # the camera looks straight down, so screen orientation = world orientation: a translation
    np.testing.assert_allclose(mv.points - mv.points[3], st.points - st.points[3], atol=2e-3)
    # re-projected onto the vertices it covers now
    assert not set(mv.vertex_ids) & set(st.vertex_ids[:3])
    d = np.min(np.linalg.norm(plane.vertices[mv.vertex_ids][:, None] - mv.points[None], axis=2), axis=1)
    assert d.max() < 0.12 + 0.1
    assert mv.n_vertices == pytest.approx(st.n_vertices, rel=0.25)


def test_drag_on_a_sphere_keeps_geodesic_lengths_and_turning_angles(sphere):
    cam = sphere.camera
    st = S.from_screen(sphere, cam, [[200, 200], [230, 216], [256, 240], [276, 270], [286, 300]], (1, 1, 1),
                       radius=10, id="g")
    P = st.points[::max(1, len(st.points) // 8)]
    st = S.recover(sphere, st, points=P)
    grab = S.nearest_edge(st, st.points[2] + 1e-3)
    assert grab in (1, 2)
    target = np.array([0.35, 0.1, 0.93])
    target /= np.linalg.norm(target)
    mv = S.move_stroke(sphere, st, 2, target)
    np.testing.assert_allclose(mv.points[2], target, atol=3e-3)
    np.testing.assert_allclose(np.linalg.norm(mv.points, axis=1), 1.0, atol=3e-3)  # still on the surface
    chord = lambda Q: np.linalg.norm(np.diff(Q, axis=0), axis=1)  # noqa: E731
    np.testing.assert_allclose(chord(mv.points), chord(st.points), rtol=2e-3)
    N0 = st.points / np.linalg.norm(st.points, axis=1, keepdims=True)
    N1 = mv.points / np.linalg.norm(mv.points, axis=1, keepdims=True)
    np.testing.assert_allclose(_turning_angles(mv.points, N1), _turning_angles(st.points, N0), atol=0.05)
    assert mv.n_vertices > 0 and np.all(mv.vertex_ids < sphere.n_vertices)


# --------------------------------------------------------------------------- files
def test_schema_is_a_valid_json_schema():
    import jsonschema

    jsonschema.Draft202012Validator.check_schema(S.schema())


def test_stroke_file_round_trip(sphere, tmp_path):
    a = S.from_screen(sphere, sphere.camera, [[100, 110], [140, 130]], (0.8, 0.5, 0.2), radius=6, id="a")
    cam2 = Camera(origin=(2.0, 1.0, 3.0), target=(0, 0, 0), resolution=(128, 96), fov=35)
    b = S.from_world_points(sphere, [[0.5, 0.5, 0.7]], (2.0, 2.0, 2.0), "specular", camera=cam2, radius=0.2, id="b")
    c = S.from_vertices(sphere, [3, 4, 5], (0, 0, 0), id="c", enabled=False)
    S.save_strokes(tmp_path / "s.json", [a, b, c], sphere)
    d = json.loads((tmp_path / "s.json").read_text())
    assert d["format"] == "ibrush-strokes" and d["version"] == 1 and d["scene"]["mesh_hash"] == sphere.mesh_hash
    got, meta = S.load_strokes(tmp_path / "s.json", sphere)
    for x, y in zip([a, b, c], got):
        assert (x.id, x.brush, x.enabled, x.radius, x.radius_units) == (y.id, y.brush, y.enabled, y.radius,
                                                                        y.radius_units)
        np.testing.assert_array_equal(x.vertex_ids, y.vertex_ids)
        np.testing.assert_allclose(x.weights, y.weights)
        np.testing.assert_allclose(x.color, y.color)
        np.testing.assert_allclose(x.points, y.points)
        assert x.camera.to_dict() == y.camera.to_dict()
    assert meta["tonemap"] is None


def test_minimal_hand_written_file(sphere, tmp_path):
    d = {"format": "ibrush-strokes", "version": 1, "scene": {"mesh_hash": sphere.mesh_hash},
         "tonemap": {"key": 1.0, "log_average": 0.5},
         "strokes": [{"id": "s", "color": [1, 0.5, 0.2], "screen": [[250, 250], [270, 260]]},
                     {"id": "w", "color": [1, 1, 1], "brush": "specular", "points": [[0, 0, 1]], "radius": 0.1},
                     {"id": "v", "color": [0, 0, 0], "vertices": [1, 2]}]}
    (tmp_path / "m.json").write_text(json.dumps(d))
    got, meta = S.load_strokes(tmp_path / "m.json", sphere)
    assert [s.id for s in got] == ["s", "w", "v"]
    assert got[0].camera.to_dict() == sphere.camera.to_dict() and got[0].n_vertices > 0
    assert meta["tonemap"].key == 1.0


def _good(sphere):
    return {"format": "ibrush-strokes", "version": 1, "scene": {"name": "sphere", "mesh_hash": sphere.mesh_hash},
            "strokes": [{"id": "ok", "color": [1, 1, 1], "vertices": [1, 2]},
                        {"id": "s2", "color": [0.5, 0.5, 0.5], "vertices": [3, 4], "brush": "specular"}]}


@pytest.mark.parametrize("mutate,match,field", [
    (lambda d: d.update(version=2), "unknown stroke-file version 2", "version"),
    (lambda d: d.update(format="other"), "not an ibrush stroke file", "format"),
    (lambda d: d["strokes"][1].update(vertices=[3, 10 ** 6]), "stroke 's2' \\(#1\\): vertex id 1000000 is outside the mesh",
     "strokes[1].vertices"),
    (lambda d: d["strokes"][1].update(color=[1, float("nan"), 0]), "stroke 's2' \\(#1\\): nan is not a finite", "strokes[1].color[1]"),
    (lambda d: d["strokes"][1].update(color=[1, float("inf"), 0]), "stroke 's2' \\(#1\\): inf is not a finite", "strokes[1].color[1]"),
    (lambda d: d["strokes"][1].update(color=[1, -0.5, 0]), "stroke 's2' \\(#1\\): -0.5 is less than the minimum",
     "strokes[1].color[1]"),
    (lambda d: d["strokes"][1].update(color=[1, 1]), "stroke 's2' \\(#1\\)", "strokes[1].color"),
    (lambda d: d["strokes"][1].update(brush="glossy"), "stroke 's2' \\(#1\\)", "strokes[1].brush"),
    (lambda d: d["strokes"][1].pop("vertices"), "stroke 's2' \\(#1\\)", "strokes[1]"),
    (lambda d: d["strokes"][1].update(id="ok"), "duplicate stroke id", "strokes[1].id"),
    (lambda d: d["scene"].update(mesh_hash="0" * 40), "belong to another scene or mesh", "scene.mesh_hash"),
    (lambda d: d["strokes"][1].update(weights=[1.0]), "1 weights for 2 vertices", "strokes[1].weights"),
    (lambda d: d["strokes"][0].update(colour=[1, 1, 1]), "stroke 'ok' \\(#0\\)", "strokes[0]"),
])
def test_bad_stroke_files(sphere, tmp_path, mutate, match, field):
    d = _good(sphere)
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))  # NaN / Infinity are written as JSON's non-standard literals
    with pytest.raises(IbrushError, match=match) as e:
        S.load_strokes(p, sphere)
    assert e.value.field == field
    assert str(p) in str(e.value)


def test_malformed_and_missing_files(sphere, tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(IbrushError, match="malformed JSON"):
        S.load_strokes(p, sphere)
    with pytest.raises(IbrushError, match="does not exist"):
        S.load_strokes(tmp_path / "nope.json", sphere)
    p.write_text("[1, 2]")
    with pytest.raises(IbrushError, match="JSON object"):
        S.load_strokes(p, sphere)


@pytest.mark.parametrize("move", [(0.0, 0.3), (0.0, -0.3), (0.3, 0.0), (0.25, 0.25)])
def test_drag_keeps_a_straight_stroke_straight_on_a_bumpy_surface(move):
    """Issue 23: a straight stroke painted on a scan-like surface (gentle waves plus per-vertex noise),
    dragged, matches the original moved by the drag offset: discrete Fréchet distance <= the brush's
    world radius. (The geodesic walk with the original turning angles bent it into a J: 3.7-7 radii.)"""
    from ibrush.strokes.painting import world_radii
    from validation.metrics import frechet

    V, F = make_builtin("plane", size=2.0, resolution=90)
    V = np.array(V, np.float64)
    V[:, 1] += 0.03 * np.sin(2.5 * V[:, 0] + 1) * np.cos(2 * V[:, 2]) \
        + 0.004 * np.random.default_rng(3).standard_normal(len(V))
    sc = build_scene(name="bumpy", raw_parts=[("bumpy", V, F)],
                     camera=Camera(origin=(0.0, 1.8, 1.8), target=(0.0, 0.0, 0.0), resolution=(200, 200)))
    st = S.from_screen(sc, sc.camera, [[40 + 4 * i, 100] for i in range(31)], (1, 1, 1), radius=6, id="a")
    r = float(np.mean(world_radii(st.points, sc.camera, st.radius, st.radius_units)))
    g = len(st.points) // 2
    idx = S.surface_index(sc)
    tp = idx.closest_points((st.points[g] + [move[0], 0.0, move[1]])[None])[0][0]
    mv = S.move_stroke(sc, st, g, tp, camera=sc.camera)
    np.testing.assert_allclose(mv.points[g], tp, atol=1e-9)
    assert frechet(mv.points, st.points + (tp - st.points[g])) <= r
