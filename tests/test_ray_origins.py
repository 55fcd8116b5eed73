"""Where a vertex's rays start (ibrush.geometry.ray_origins): a closed box standing on a ground (its bottom
face coplanar with the ground, as the statue's pedestal) has its bottom corners' normals bent under the
ground; their rays must start above it, so that they see the sky the box's side sees and not the lighting
below the horizon."""
import numpy as np
import pytest

from ibrush.engine.visibility import compute_visibility
from ibrush.geometry.builtin import ground_plane, sphere
from ibrush.geometry.ray_origins import moved_vertices, ray_points
from ibrush.geometry.scene import build_scene, load_scene
from ibrush.geometry.sphere import cubemap_directions


def _box(size=0.5):
    """A closed box ``size`` wide standing on y = 0, each face 4 x 4 quads (outward, counter-clockwise), off
    the ground's grid lines (a ray through a shared edge of two ground triangles may slip through)."""
    import trimesh

    m = trimesh.creation.box(extents=(size, size, size))
    m = m.subdivide().subdivide()
    v = np.asarray(m.vertices) + [0.037, size / 2, 0.061]
    return v, np.asarray(m.faces)


@pytest.fixture(scope="module")
def box_on_ground():
    return build_scene(name="box", raw_parts=[("ground", *ground_plane(size=4.0, resolution=16)), ("box", *_box())])


def _bottom_ring(sc):
    """The box's vertices on the ground at its outline (their normals bent downward)."""
    v, n = np.asarray(sc.vertices), np.asarray(sc.normals)
    box = sc.vertex_part == [p.name for p in sc.parts].index("box")
    return np.nonzero(box & (np.abs(v[:, 1]) < 1e-9) & (n[:, 1] < -0.3) & (n[:, 1] > -0.99))[0]


def test_the_bottom_corners_of_a_box_on_a_ground_start_above_it(box_on_ground):
    sc = box_on_ground
    eps = 1e-4 * sc.bbox_diagonal()
    ring = _bottom_ring(sc)
    assert len(ring) == 16
    pts = ray_points(sc, eps)
    origin_y = pts[ring, 1] + eps * sc.normals[ring, 1]
    assert (origin_y > 0).all(), origin_y                       # above the ground (x + eps n is below it)
    assert (sc.vertices[ring, 1] + eps * sc.normals[ring, 1] < 0).all()
    moved = moved_vertices(sc, eps)
    assert set(ring) <= set(moved)
    shift = np.linalg.norm(pts[moved] - sc.vertices[moved], axis=1)
    assert (shift <= 16 * eps * (1 + 1e-5)).all()               # a few millimetres, not a quarter of a face
    # the box's top and the ground's own vertices keep their points
    top = np.nonzero(sc.vertices[:, 1] > 0.49)[0]
    assert not set(top) & set(moved)


def test_their_visibility_sees_the_sky_and_not_below_the_horizon(box_on_ground):
    sc = box_on_ground
    vis = compute_visibility(sc, 16, use_cache=False, progress=False)
    dirs, _ = cubemap_directions(16)
    ring = _bottom_ring(sc)
    seen = ~vis.blocked(ring)
    for row in seen:
        assert row.any()                                         # some sky (before: only the lower hemisphere)
        assert dirs[row, 1].min() > -0.05, dirs[row, 1].min()    # the ground blocks what lies below it


def test_a_lone_sphere_keeps_every_vertex_point():
    v, f = sphere(3)
    sc = build_scene(name="ball", raw_parts=[("ball", v, f)])
    eps = 1e-4 * sc.bbox_diagonal()
    assert len(moved_vertices(sc, eps)) == 0
    np.testing.assert_array_equal(ray_points(sc, eps), np.asarray(sc.vertices, np.float32))


def test_the_statue_pedestal_rim_moves_onto_its_side():
    sc = load_scene("statue")
    eps = 1e-4 * sc.bbox_diagonal()
    v = np.asarray(sc.vertices)
    r = np.hypot(v[:, 0], v[:, 2])
    rim = np.nonzero((np.abs(v[:, 1]) < 1e-6) & (r > 0.355) & (r < 0.365))[0]
    assert len(rim) == 48
    pts = ray_points(sc, eps)
    assert (pts[rim, 1] + eps * sc.normals[rim, 1] > 0).all()
    assert np.allclose(np.hypot(pts[rim, 0], pts[rim, 2]), 0.36, atol=1e-3)   # on the pedestal's side
