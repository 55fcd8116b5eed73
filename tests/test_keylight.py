"""Key-light search (ibrush.solver.keylight): direction, power and the smooth part from lit / shadow strokes."""
import numpy as np
import pytest

from ibrush.core.errors import IbrushError
from ibrush.lighting.sharp import SUN_RADIUS, cap_solid_angle
from ibrush.solver.keylight import KeyLightSearch
from ibrush import strokes as S


@pytest.fixture(scope="module")
def setup(sphere_plane):
    sc = sphere_plane
    ks = KeyLightSearch(sc, candidates=2562, resolution=16)
    return sc, ks


def _paint(sc, ks, sun_dir, sun_rad, sky):
    """Strokes coloured by the search's own model: sun column x radiance + smooth rows x sky."""
    rng = np.random.default_rng(1)
    plane = np.nonzero(sc.vertex_part == 1)[0]
    P = sc.vertices
    reach = ks.reach(plane, sun_dir[None])[:, 0]
    near = np.linalg.norm(P[plane][:, [0, 2]], axis=1) < 2.5
    shadow_v, lit_v = plane[(reach == 0) & near], plane[(reach > 0) & near]
    sph = np.nonzero(sc.vertex_part == 0)[0]
    lit_s = sph[ks.reach(sph, sun_dir[None])[:, 0] > 0.3]

    def patch(pool, k):
        c = rng.choice(pool)
        return pool[np.argsort(np.linalg.norm(P[pool] - P[c], axis=1))[:k]]

    groups = [("shadow", patch(shadow_v, 5)) for _ in range(2)] + [("lit", patch(lit_v, 5)) for _ in range(2)] \
        + [("lit", patch(lit_s, 5)) for _ in range(2)] + [("other", np.array([v])) for v in rng.choice(plane, 12)]
    strokes = [S.from_vertices(sc, g, [1, 1, 1], id=f"{n}{i}") for i, (n, g) in enumerate(groups)]
    ids = ks._vertices(strokes)
    f = ks._brdf_scale(strokes, ids)
    sun = ks._stroke_mean(strokes, ids, f * ks.reach(ids, sun_dir[None])[:, :1]) * cap_solid_angle(SUN_RADIUS)
    A = ks._smooth_rows(strokes)
    Y = sun * sun_rad + np.stack([A[c] @ sky[:, c] for c in range(3)], 1)
    strokes = [s.recolored(Y[k]) for k, s in enumerate(strokes)]
    kinds = [n for n, _ in groups]
    pick = lambda k: [s for s, n in zip(strokes, kinds) if n == k]  # noqa: E731
    return pick("lit"), pick("shadow"), pick("other")


def test_key_light_direction_and_power(setup):
    sc, ks = setup
    d = np.array([0.45, 0.8, 0.3])
    d /= np.linalg.norm(d)
    rad = np.array([1.0, 0.9, 0.8]) * 2.0 / cap_solid_angle(SUN_RADIUS)
    sky = np.zeros((162, 3))
    sky[ks.smooth.centres[:, 1] > 0.3] = 0.2
    lit, shadow, others = _paint(sc, ks, d, rad, sky)
    res = ks.search(lit, shadow, others)
    angle = np.degrees(np.arccos(np.clip(res.direction @ d, -1, 1)))
    assert angle < 1.5
    np.testing.assert_allclose(res.radiance, rad, rtol=0.1)
    assert res.residual < 0.05
    assert res.score == 1.0
    L = res.lighting
    assert len(L.sharp) == 1 and L.sharp[0].kind == "disc" and L.n == 162
    np.testing.assert_allclose(L.sharp[0].direction, res.direction)


def test_key_light_needs_lit_and_shadow(setup):
    sc, ks = setup
    s = S.from_vertices(sc, [0], [1, 1, 1])
    with pytest.raises(IbrushError, match="lit stroke and one shadow stroke"):
        ks.search([s], [])


def test_key_light_in_a_session_is_undoable_and_saved(setup, tmp_path):
    from ibrush.session.model import Session
    from ibrush.solver.keylight import set_key_light

    sc, ks = setup
    d = np.array([0.45, 0.8, 0.3])
    d /= np.linalg.norm(d)
    rad = np.array([1.0, 0.9, 0.8]) * 2.0 / cap_solid_angle(SUN_RADIUS)
    lit, shadow, others = _paint(sc, ks, d, rad, np.zeros((162, 3)))
    sess = Session(sc)
    for s in lit + shadow + others:
        sess.add_stroke(s, solve=False)
    n_hist = len(sess.history_labels())
    res = set_key_light(sess, [s.id for s in lit], [s.id for s in shadow], search=ks)
    assert len(sess.lighting.sharp) == 1
    assert sess.history_labels()[-1] == "key light" and len(sess.history_labels()) == n_hist + 1
    path = sess.save(tmp_path / "sess")
    back = Session.load(path, scene=sc)
    np.testing.assert_allclose(back.lighting.sharp[0].direction, res.direction, atol=1e-12)
    sess.undo()
    assert len(sess.lighting.sharp) == 0
    with pytest.raises(IbrushError, match="no stroke with id 'nope'"):
        set_key_light(sess, ["nope"], [shadow[0].id], search=ks)


def test_key_light_size_from_penumbra_strokes(setup):
    """A 3-degree sun (angular radius): shadow, lit and penumbra strokes coloured by the exact
    ray-cast transfer of the disc (1,024 directions over the cap, not the search's 64); the size
    search recovers the radius from the penumbra strokes, starting from the default 0.25 degrees."""
    from ibrush.solver.keylight import disc_directions

    sc, ks = setup
    d = np.array([0.45, 0.8, 0.3])
    d /= np.linalg.norm(d)
    r_true = np.deg2rad(3.0)
    rad = np.array([1.0, 0.9, 0.8]) * 2.0 / cap_solid_angle(r_true)
    plane = np.nonzero(sc.vertex_part == 1)[0]
    P = plane[np.linalg.norm(sc.vertices[plane][:, [0, 2]], axis=1) < 3.0]
    frac = ks.reach(P, disc_directions(d, r_true, 1024)).mean(1) / max(float(sc.normals[P[0]] @ d), 1e-9)
    rng = np.random.default_rng(4)
    pen = rng.choice(P[(frac > 0.15) & (frac < 0.85)], 10, replace=False)
    shadow_v, lit_v = P[frac == 0], P[frac > 0.999]
    X = sc.vertices

    def patch(pool, k=5):
        c = rng.choice(pool)
        return pool[np.argsort(np.linalg.norm(X[pool] - X[c], axis=1))[:k]]

    groups = [("shadow", patch(shadow_v)) for _ in range(2)] + [("lit", patch(lit_v)) for _ in range(2)] \
        + [("other", np.array([v])) for v in pen] + [("other", np.array([v])) for v in rng.choice(plane, 6)]
    strokes = [S.from_vertices(sc, g, [1, 1, 1], id=f"{n}{i}") for i, (n, g) in enumerate(groups)]
    ids = ks._vertices(strokes)
    f = ks._brdf_scale(strokes, ids)
    exact = ks.reach(ids, disc_directions(d, r_true, 1024)).mean(1)
    sun = ks._stroke_mean(strokes, ids, f * exact[:, None]) * cap_solid_angle(r_true)
    sky = np.zeros((162, 3))
    sky[ks.smooth.centres[:, 1] > 0.3] = 0.2
    A = ks._smooth_rows(strokes)
    Y = sun * rad + np.stack([A[c] @ sky[:, c] for c in range(3)], 1)
    strokes = [s.recolored(Y[k]) for k, s in enumerate(strokes)]
    pick = lambda k: [s for s, (n, _) in zip(strokes, groups) if n == k]  # noqa: E731
    res = ks.search(pick("lit"), pick("shadow"), pick("other"))
    assert res.radius_fitted
    assert np.degrees(res.radius) == pytest.approx(3.0, rel=0.1)
    assert np.degrees(np.arccos(np.clip(res.direction @ d, -1, 1))) < 1.0
    np.testing.assert_allclose(res.lighting.sharp[0].power(), rad * cap_solid_angle(r_true), rtol=0.1)
    assert res.residual < 0.02
    # without the size search the radius stays the user's, and the fit is worse
    fixed = ks.search(pick("lit"), pick("shadow"), pick("other"), fit_radius=False)
    assert not fixed.radius_fitted and fixed.radius == pytest.approx(SUN_RADIUS)
    assert fixed.residual > 2 * res.residual


def test_key_light_stays_through_later_edits(setup):
    """Issue 23: after the key light, toggling one stroke off and on gives back the very state the key
    light left (the lobes are solved around the fixed sun, by the session's own solve, both times),
    and that state fits the strokes: the sun is not counted twice (the old solve fitted the lobes
    without the sun, a full sky on top of it: the shadow strokes 100 x too bright)."""
    from ibrush.session.model import Session
    from ibrush.solver.keylight import set_key_light

    sc, ks = setup
    d = np.array([0.45, 0.8, 0.3])
    d /= np.linalg.norm(d)
    rad = np.array([1.0, 0.9, 0.8]) * 2.0 / cap_solid_angle(SUN_RADIUS)
    sky = np.zeros((162, 3))
    sky[ks.smooth.centres[:, 1] > 0.3] = 0.02
    lit, shadow, others = _paint(sc, ks, d, rad, sky)
    sess = Session(sc)
    for s in lit + shadow + others:
        sess.add_stroke(s, solve=False)
    set_key_light(sess, [s.id for s in lit], [s.id for s in shadow], search=ks)
    before = sess.lighting
    res0 = sess.stroke_results()
    sess.set_enabled(lit[0].id, False)
    sess.set_enabled(lit[0].id, True)
    after = sess.lighting
    assert len(after.sharp) == 1
    np.testing.assert_array_equal(after.sharp[0].radiance, before.sharp[0].radiance)
    np.testing.assert_allclose(after.coeffs, before.coeffs, rtol=1e-6, atol=1e-9 * before.coeffs.max())
    res1 = sess.stroke_results()
    for k, r in res0.items():
        np.testing.assert_allclose(res1[k].rendered, r.rendered, rtol=1e-6, atol=1e-9)
    # the strokes are fitted, the shadow ones included (the sun is not in their light)
    seen = [s for s in lit + shadow if res1[s.id].status != "unreachable"]
    assert len(seen) >= 4
    for s in seen:
        assert res1[s.id].relative < 0.5, (s.id, res1[s.id].relative)
