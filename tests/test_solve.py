"""The inverse lighting solver (ibrush.solver.paper): paper §4.2, Figures 3, 4 and 9."""
import numpy as np
import pytest

from ibrush.core.errors import IbrushError
from ibrush.geometry.builtin import make_builtin
from ibrush.geometry.camera import Camera
from ibrush.geometry.scene import build_scene
from ibrush.geometry.sphere import reflect
from ibrush.lighting.model import Lighting
from ibrush.lighting.srbf import lighting_bandwidth, single_integral
from ibrush.solver.paper import DIFFUSE_EXPONENT, EPSILON, KAPPA, Solver, nnls_gram, specular_bandwidth
from ibrush import strokes as S

LUM = np.array([0.2126, 0.7152, 0.0722])


@pytest.fixture(scope="module")
def plane():
    """A lone diffuse plane: every vertex has the same normal and an unoccluded hemisphere."""
    V, F = make_builtin("plane", size=4.0, resolution=12)
    return build_scene(name="plane", raw_parts=[("plane", V, F)],
                       camera=Camera(origin=(0.0, 3.0, 3.0), target=(0.0, 0.0, 0.0), resolution=(64, 64)))


@pytest.fixture(scope="module")
def shadow_scene():
    """A large sphere over a plane: the plane under it is in the sphere's cast shadow."""
    s = make_builtin("sphere", subdivisions=3, radius=1.0, center=(0.0, 1.3, 0.0))
    p = make_builtin("plane", size=8.0, resolution=32)
    return build_scene(name="shadow", raw_parts=[("sphere", *s), ("plane", *p)],
                       camera=Camera(origin=(0.0, 6.0, 8.0), target=(0.0, 0.5, 0.0), resolution=(64, 64)))


@pytest.fixture(scope="module")
def glossy(glossy_scene):
    return glossy_scene


@pytest.fixture(scope="module")
def sphere(sphere_scene):
    return sphere_scene


def _nearest(scene, p, part=None):
    ids = np.arange(scene.n_vertices)
    if part is not None:
        pt = scene.parts[[q.name for q in scene.parts].index(part)]
        ids = ids[pt.vertex_start:pt.vertex_start + pt.vertex_count]
    return int(ids[np.argmin(np.linalg.norm(scene.vertices[ids] - np.asarray(p), axis=1))])


def _patch(scene, direction, radius):
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    return np.nonzero(np.linalg.norm(scene.normals - d, axis=1) < radius)[0]


# --------------------------------------------------------------------------- Figure 4
@pytest.mark.parametrize("normalize", ["mean", "sum"])
def test_white_and_black_with_the_same_normal_give_the_average_gray(plane, normalize):
    a, b = _nearest(plane, (-1.0, 0, 0.5)), _nearest(plane, (1.0, 0, -0.5))
    white = S.from_vertices(plane, [a], (1.0, 1.0, 1.0), id="white")
    black = S.from_vertices(plane, [b], (0.0, 0.0, 0.0), id="black")
    sol = Solver(plane, normalize=normalize).solve([white, black])
    rw, rb = sol.result("white"), sol.result("black")
    np.testing.assert_allclose(rw.rendered, 0.5, atol=0.01)
    np.testing.assert_allclose(rb.rendered, 0.5, atol=0.01)
    assert rw.relative == pytest.approx(0.5, abs=0.02)  # half the white is missing
    assert rw.status == rb.status == "ok"


def test_black_in_the_cast_shadow_and_white_are_both_matched(shadow_scene):
    sc = shadow_scene
    shadowed = _nearest(sc, (0.0, 0.0, 0.0), "plane")
    lit = _nearest(sc, (3.5, 0.0, 0.0), "plane")
    assert np.allclose(sc.normals[[shadowed, lit]], [0, 1, 0], atol=1e-4)  # the same normal
    white = S.from_vertices(sc, [lit], (1.0, 1.0, 1.0), id="white")
    black = S.from_vertices(sc, [shadowed], (0.0, 0.0, 0.0), id="black")
    sol = Solver(sc, count=642).solve([white, black])
    assert sol.result("white").relative < 0.03
    assert np.all(sol.result("black").rendered < 0.03)
    # the same pair without the shadow (black moved out of it) cannot be matched: contrast
    free = _nearest(sc, (-3.5, 0.0, 0.0), "plane")
    sol2 = Solver(sc, count=642).solve([white, S.from_vertices(sc, [free], (0.0, 0.0, 0.0), id="black")])
    assert sol2.result("black").rendered.min() > 0.2


# --------------------------------------------------------------------------- Figure 3 / 9
def _spread(lighting, axis):
    """Angular spread of the solved energy about ``axis``: the luminance-energy weighted mean
    angle (degrees) between the lobe centres and the axis (energy = lum(c_j) * int G_j)."""
    E = (lighting.coeffs @ LUM) * single_integral(lighting.bandwidths)
    ang = np.degrees(np.arccos(np.clip(lighting.centres @ axis, -1, 1)))
    return float((E * ang).sum() / E.sum()), float(E[ang < 30].sum() / E.sum())


@pytest.mark.parametrize("exponent,normalize", [(DIFFUSE_EXPONENT, "mean"), (1.0, "mean"), (DIFFUSE_EXPONENT, "sum"),
                                                (1.0, "sum")])
def test_specular_brush_concentrates_the_light_around_the_reflection_direction(glossy, exponent, normalize):
    """Figure 3 / 9: the same dab painted with the two brushes. Measure: the luminance-energy
    weighted mean angle between the solved lobes and the dab's reflection direction, and the
    energy fraction within 30 degrees of it."""
    ids = _patch(glossy, (0.0, 1.0, 1.0), 0.1)
    assert 10 < len(ids) < 60
    color = (0.6, 0.3, 0.2)
    sd = S.from_vertices(glossy, ids, color, "diffuse", id="s")
    ss = S.from_vertices(glossy, ids, color, "specular", id="s")
    r = ss.weighted_reflection(glossy)
    kw = dict(diffuse_exponent=exponent, normalize=normalize)
    Ld = Solver(glossy, **kw).solve([sd]).lighting
    Ls = Solver(glossy, **kw).solve([ss]).lighting
    (ang_d, _), (ang_s, _) = _spread(Ld, r), _spread(Ls, r)
    assert ang_s < 0.5 * ang_d, (ang_s, ang_d)
    # both paint the colour
    for L in (Ld, Ls):
        I = Solver(glossy).radiance(ss.eye, L)[ids].mean(0)
        np.testing.assert_allclose(I, color, rtol=0.05)


def test_mean_normalisation_matches_large_strokes_that_the_papers_sums_shrink(glossy):
    """With the paper's sums the regulariser grows with the square of the painted vertex count
    and the data term only linearly: a 2000-vertex stroke comes out far darker than painted."""
    ids = _patch(glossy, (0.0, 0.5, 1.0), 0.9)
    assert len(ids) > 1500
    st = S.from_vertices(glossy, ids, (0.6, 0.3, 0.2), id="big")
    mean = Solver(glossy).solve([st]).result("big")
    paper = Solver(glossy, normalize="sum").solve([st]).result("big")
    assert mean.relative < 0.05 and paper.relative > 0.2, (mean.relative, paper.relative)


def test_default_diffuse_rule_spills_far_less_than_the_papers(glossy):
    """The reason for the default diffuse exponent (ibrush.solver.paper docstring): the paper's w ∝ t'
    puts the largest coefficients on the lights a painted vertex barely sees; the unpainted
    side of the object then renders many times brighter than the paint."""
    ids = _patch(glossy, (0.0, 1.0, 1.0), 0.25)
    st = S.from_vertices(glossy, ids, (0.5, 0.5, 0.5), "diffuse", id="s")
    spill = {}
    for norm in ("mean", "sum"):
        for p in (DIFFUSE_EXPONENT, 1.0):
            sv = Solver(glossy, count=642, diffuse_exponent=p, normalize=norm)
            sol = sv.solve([st])
            I = sv.radiance(st.eye, sol.lighting)
            spill[norm, p] = float(I[sv.view(st.eye).front].max() / 0.5)
            assert sol.result("s").rendered[0] == pytest.approx(0.5, rel=0.05)  # all match the paint (red)
    assert spill["mean", DIFFUSE_EXPONENT] < 2.0 and spill["sum", DIFFUSE_EXPONENT] < 2.0, spill
    assert spill["mean", 1.0] > 1.5 * spill["mean", DIFFUSE_EXPONENT], spill
    assert spill["sum", 1.0] > 20, spill


def test_mean_normalisation_keeps_a_small_specular_stroke_next_to_large_diffuse_ones(glossy):
    """With the paper's sums, W grows with the square of the painted vertex count, so a few-vertex
    highlight next to large diffuse strokes is regularised away; the default per-stroke means
    keep it."""
    hl = S.from_vertices(glossy, _patch(glossy, (-0.3, 0.4, 1.0), 0.05), (1.2, 0.5, 0.4), "specular", id="hl")
    d1 = S.from_vertices(glossy, _patch(glossy, (-1.0, 0.0, 0.5), 0.35), (0.6, 0.15, 0.1), id="d1")
    d2 = S.from_vertices(glossy, _patch(glossy, (1.0, 0.0, 0.5), 0.35), (0.2, 0.05, 0.03), id="d2")
    assert hl.n_vertices < 15 and d1.n_vertices > 80
    err = {n: Solver(glossy, normalize=n).solve([hl, d1, d2]).result("hl").relative for n in ("mean", "sum")}
    assert err["mean"] < 0.1 and err["sum"] > 2 * err["mean"], err


# --------------------------------------------------------------------------- adaptive control
def test_a_specular_stroke_adds_exactly_one_lobe_at_its_reflection_direction(glossy):
    ids = _patch(glossy, (0.3, 0.5, 1.0), 0.15)
    st = S.from_vertices(glossy, ids, (1.0, 0.6, 0.5), "specular", id="hl")
    sol = Solver(glossy).solve([st])
    L = sol.lighting
    assert L.n == 163 and L.n_base == 162 and sol.n_added == 1
    # the reflection direction computed here from the geometry
    P, N = glossy.vertices[ids].astype(float), glossy.normals[ids].astype(float)
    wo = np.array(glossy.camera.origin) - P
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    r = reflect(wo, N).mean(0)
    r /= np.linalg.norm(r)
    np.testing.assert_allclose(L.centres[-1], r, atol=1e-6)
    # the width rule (ibrush.materials.lobe_width.width_rule): the material's BRDF lobe clipped to [grid rule, 50];
    # this rough plastic (GGX alpha 0.3) has a lobe wider than the grid rule's, so it keeps the grid width
    from ibrush.materials.lobe_width import DISPLAY_BANDWIDTH, brdf_bandwidth

    lam_brdf = brdf_bandwidth(glossy.parts[0].bsdf)
    assert lam_brdf is not None and lam_brdf < specular_bandwidth(162)
    assert L.bandwidths[-1] == pytest.approx(np.clip(lam_brdf, specular_bandwidth(162), DISPLAY_BANDWIDTH))
    assert L.bandwidths[-1] == pytest.approx(specular_bandwidth(162)) == pytest.approx(lighting_bandwidth(642))
    assert L.bandwidths[-1] > L.bandwidths[0]  # narrower
    np.testing.assert_allclose(L.centres[:162], Lighting.uniform(162).centres)
    assert sol.result("hl").lobe == 162
    # a diffuse stroke adds nothing; two specular strokes add two
    assert Solver(glossy).solve([st.with_brush("diffuse")]).lighting.n == 162
    st2 = S.from_vertices(glossy, _patch(glossy, (-0.5, 0.2, 1.0), 0.15), (0.5, 0.5, 0.5), "specular", id="b")
    assert Solver(glossy).solve([st, st2]).lighting.n == 164
    assert Solver(glossy, specular_lobes=False).solve([st]).lighting.n == 162


def test_grown_basis_columns_equal_a_full_view_rebuild(glossy):
    st = S.from_vertices(glossy, _patch(glossy, (0.3, 0.5, 1.0), 0.15), (1.0, 0.6, 0.5), "specular", id="hl")
    sv = Solver(glossy)
    L = sv.solve([st]).lighting
    vt = sv.view_transfer(st.eye, L)  # base view + one column
    ref = sv.engine.view(st.eye, L.centres, L.bandwidths)
    for a, b in zip(vt.components, ref.components):
        np.testing.assert_allclose(a, b, rtol=2e-4, atol=1e-6 * float(np.abs(b).max()))


# --------------------------------------------------------------------------- views
def test_strokes_from_different_views_each_use_their_own_view(glossy):
    """Specular appearance is view dependent: two specular strokes painted from two cameras are
    both matched, each from its own view's rows."""
    cam_a = glossy.camera
    cam_b = Camera(origin=(3.2, 0.6, 1.6), target=(0, 0, 0), resolution=cam_a.resolution, fov=cam_a.fov)
    a = S.from_vertices(glossy, _patch(glossy, (0.1, 0.3, 1.0), 0.1), (0.9, 0.5, 0.4), "specular", camera=cam_a,
                        id="a")
    b = S.from_vertices(glossy, _patch(glossy, (1.0, 0.3, 0.3), 0.1), (0.3, 0.2, 0.2), "specular", camera=cam_b,
                        id="b")
    sv = Solver(glossy)
    sol = sv.solve([a, b])
    assert len(sv._views_cache) == 2
    assert sol.result("a").relative < 0.15 and sol.result("b").relative < 0.15
    # what each renders from its own camera is what the solver reports
    for st in (a, b):
        I = sv.radiance(st.eye, sol.lighting)[st.vertex_ids]
        mean = (st.weights[:, None] * I).sum(0) / st.weights.sum()
        np.testing.assert_allclose(sol.result(st.id).rendered, mean, rtol=1e-4, atol=1e-6)


# --------------------------------------------------------------------------- NNLS
def test_solution_is_non_negative_and_satisfies_kkt(glossy):
    rng = np.random.default_rng(3)
    strokes = []
    for i in range(6):
        d = rng.normal(size=3)
        d[2] = abs(d[2]) + 0.5
        strokes.append(S.from_vertices(glossy, _patch(glossy, d, 0.15), rng.uniform(0, 2, 3),
                                       ("diffuse", "specular")[i % 2], id=f"s{i}"))
    sol = Solver(glossy).solve(strokes)
    assert np.all(sol.lighting.coeffs >= 0)
    assert np.any(sol.lighting.coeffs == 0)  # the constraint is active somewhere


@pytest.mark.parametrize("seed", range(6))
def test_nnls_gram_matches_scipy(seed):
    from scipy.optimize import nnls

    rng = np.random.default_rng(seed)
    m, n = rng.integers(5, 80), rng.integers(5, 120)
    A = rng.normal(size=(m, n)) * (rng.random(n) < 0.7) + (0.3 if seed % 2 else 0.0)
    b = rng.normal(size=m)
    H = A.T @ A + 1e-3 * np.eye(n)
    g = A.T @ b
    x, info = nnls_gram(H, g)
    R = np.linalg.cholesky(H).T
    xs, _ = nnls(R, np.linalg.solve(R.T, g), maxiter=100 * n)
    f = lambda v: 0.5 * v @ H @ v - g @ v  # noqa: E731
    assert np.all(x >= 0)
    assert f(x) <= f(xs) + 1e-9 * max(1.0, abs(f(xs)))
    # the oracle: scipy's support with its values solved exactly (H is positive definite, so the
    # minimiser is unique). scipy's own values depend on the processor: under OpenBLAS's
    # SandyBridge (1 thread) and Katmai (2 threads) kernels, seed 4 ends 3.3e-5 off its KKT point
    # on the right support (issue 23); the solved support is the minimiser to 1e-14 everywhere
    P = xs > 0
    xo = np.zeros(n)
    xo[P] = np.linalg.solve(H[np.ix_(P, P)], g[P])
    if not (xo >= 0).all():
        xo = xs
    np.testing.assert_allclose(x, xo, atol=1e-6 * max(1.0, np.abs(xo).max()))
    # KKT: gradient >= 0 where x == 0, == 0 where x > 0
    grad = H @ x - g
    assert np.all(grad[x == 0] > -1e-8 * max(1, np.abs(g).max()))
    assert np.allclose(grad[x > 0], 0, atol=1e-8 * max(1, np.abs(g).max()))
    # warm start from the answer converges at once, from a wrong set it still converges
    x2, info2 = nnls_gram(H, g, x > 0)
    assert info2.iterations == 0 and np.allclose(x2, x)
    x3, _ = nnls_gram(H, g, rng.random(n) < 0.5)
    np.testing.assert_allclose(x3, x, atol=1e-6 * max(1.0, np.abs(x).max()))


@pytest.mark.parametrize("seed", range(6))
def test_nnls_gram_on_a_singular_gram_matrix(seed):
    """The key light's and the multi-scale sun refinement's problems: more columns than strokes, a column
    no stroke sees (all zero), no ridge, and (odd seeds) a linear price per column: ``H`` is only
    semi-definite. The solve still ends at a KKT point, and without the price at scipy's objective
    (Lawson-Hanson on ``A`` itself)."""
    from scipy.optimize import nnls

    rng = np.random.default_rng(seed)
    m, n = 12, 40
    A = rng.random((m, n))
    A[:, 0] = 0.0
    b = A[:, [3, 9, 20]] @ np.array([1.0, 0.5, 2.0]) + 0.05 * rng.normal(size=m)
    lin = 0.02 * rng.random(n) * np.abs(A.T @ b).max() / m if seed % 2 else np.zeros(n)
    H, g = A.T @ A / m, A.T @ b / m - lin
    x, _ = nnls_gram(H, g)
    f = lambda v: 0.5 * v @ H @ v - g @ v  # noqa: E731
    assert x.min() >= 0 and x[0] == 0
    grad = H @ x - g
    tol = 1e-7 * np.abs(g).max()
    assert np.all(grad[x == 0] > -tol) and np.allclose(grad[x > 0], 0, atol=tol)
    if not seed % 2:
        xs, _ = nnls(A, b, maxiter=100 * n)
        assert f(x) <= f(xs) + 1e-9 * max(1.0, abs(f(xs)))


def test_incremental_updates_equal_a_fresh_solve(glossy):
    """Growing, recolouring, re-brushing and moving strokes reuse the cached sums: the result
    must equal a solve from scratch."""
    sv = Solver(glossy)
    ids = _patch(glossy, (0.2, 0.4, 1.0), 0.3)
    a = S.from_vertices(glossy, ids[: len(ids) // 3], (0.8, 0.4, 0.3), "specular", id="a")
    b = S.from_vertices(glossy, _patch(glossy, (-1.0, 0.2, 0.4), 0.2), (0.1, 0.05, 0.05), id="b")
    sv.solve([a, b])
    edits = [
        [a.replace(vertex_ids=ids[: 2 * len(ids) // 3], weights=np.ones(2 * len(ids) // 3)), b],  # grow
        [a.replace(vertex_ids=ids, weights=np.linspace(1.0, 0.2, len(ids))), b],  # grow + reweight
        [a.replace(vertex_ids=ids, weights=np.linspace(1.0, 0.2, len(ids))).recolored((0.2, 0.9, 0.3)), b],
        [a.replace(vertex_ids=ids[5:], weights=np.ones(len(ids) - 5)).with_brush("diffuse"), b],  # shrink
        [b],  # delete
    ]
    for strokes in edits:
        warm = sv.solve(strokes)
        cold = Solver(glossy).solve(strokes, warm=False)
        np.testing.assert_allclose(warm.lighting.coeffs, cold.lighting.coeffs, rtol=1e-6,
                                   atol=1e-9 * max(1.0, cold.lighting.coeffs.max()))
        np.testing.assert_allclose(warm.lighting.centres, cold.lighting.centres)
        for r1, r2 in zip(warm.results, cold.results):
            np.testing.assert_allclose(r1.rendered, r2.rendered, rtol=1e-6, atol=1e-9)


def test_paper_constants_and_weights(glossy):
    assert KAPPA == 1e-4 and EPSILON == 2e-4
    sv = Solver(glossy, count=642)
    assert sv.kappa == 1e-4 and sv.epsilon == 2e-4
    # W of a single specular vertex: 1 - r for visible lights, 0 for invisible ones, + epsilon
    v = _patch(glossy, (0.0, 0.3, 1.0), 0.05)[:1]
    st = S.from_vertices(glossy, v, (1, 1, 1), "specular", id="x")
    basis = sv.basis([st])
    lobes = [(c, b) for c, b in zip(basis[0][642:], basis[1][642:])]
    rows, Wv, reach, _ = sv._vertex_terms(sv.view(st.eye), v, lobes)
    t = sum(sv.view(st.eye).component_rows(v, lobes)[k][0] * sv.view(st.eye).colors[k, v[0]].sum()
            for k in range(sv.engine.k))
    per = t / single_integral(basis[1])
    r = np.clip(per / per[:642].max(), 0, 1)
    vis = r > sv.invisible
    np.testing.assert_allclose(Wv[1][0], np.where(vis, 1 - r, 0), atol=1e-12)
    np.testing.assert_allclose(Wv[0][0], np.where(vis, r ** DIFFUSE_EXPONENT, 0), atol=1e-12)
    assert (~vis).any() and vis.any() and reach.all()
    # invisible lights do not enter the vertex's row either
    assert np.all(rows[:, 0, ~vis] == 0)


# --------------------------------------------------------------------------- reporting
def test_back_facing_and_occluded_strokes_are_reported_unreachable(shared_scene):
    sc = shared_scene("scenes/statue.toml")
    sv = Solver(sc)
    cam = sc.camera
    eye = np.array(cam.origin)
    # back-facing: statue vertices whose normal points away from the camera
    statue = np.arange(sc.parts[0].vertex_count)
    wo = eye - sc.vertices[statue]
    back = statue[np.einsum("ij,ij->i", wo, sc.normals[statue]) < -0.5][:20]
    # fully occluded: plane vertices under the pedestal
    pl = sc.parts[1]
    plane = np.arange(pl.vertex_start, pl.vertex_start + pl.vertex_count)
    under = plane[np.linalg.norm(sc.vertices[plane][:, [0, 2]], axis=1) < 0.3]
    under = under[sv.engine.weights[under].sum(1) == 0]  # no transfer direction reaches them
    assert len(back) and len(under)
    good = S.from_vertices(sc, _patch(sc, (1, 0.5, 1), 0.2)[:30], (0.5, 0.4, 0.3), id="good")
    st_back = S.from_vertices(sc, back, (1.0, 1.0, 1.0), id="back")
    st_under = S.from_vertices(sc, under, (1.0, 1.0, 1.0), id="under")
    mixed = S.from_vertices(sc, np.concatenate([good.vertex_ids[:10], back[:5]]), (0.5, 0.4, 0.3), id="mixed")
    sol = sv.solve([good, st_back, st_under, mixed])
    assert sol.result("back").status == "unreachable" and sol.result("back").n_reachable == 0
    assert sol.result("under").status == "unreachable"
    assert sol.result("mixed").status == "partial" and sol.result("mixed").n_reachable == 10
    assert sol.result("good").status == "ok" and sol.result("good").relative < 0.3
    assert any("'back'" in w and "no effect" in w for w in sol.warnings)
    assert any("'under'" in w for w in sol.warnings)
    assert any("'mixed'" in w and "5 of 15" in w for w in sol.warnings)
    # the unreachable strokes do not change the solution
    ref = Solver(sc).solve([good, mixed.replace(vertex_ids=good.vertex_ids[:10], weights=np.ones(10))])
    np.testing.assert_allclose(sol.lighting.coeffs, ref.lighting.coeffs, rtol=1e-6, atol=1e-9)


def test_residuals_after_every_solve_and_disabled_strokes(sphere):
    a = S.from_vertices(sphere, _patch(sphere, (0, 1, 1), 0.2), (0.4, 0.3, 0.2), id="a")
    b = S.from_vertices(sphere, _patch(sphere, (1, 0, 1), 0.2), (0.1, 0.2, 0.4), id="b")
    sv = Solver(sphere)
    sol = sv.solve([a, b.with_enabled(False)])
    assert [r.id for r in sol.results] == ["a", "b"]
    assert sol.result("b").status == "disabled"
    ra = sol.result("a")
    I = sv.radiance(a.eye, sol.lighting)[a.vertex_ids].astype(float)
    w = a.weights[:, None]
    np.testing.assert_allclose(ra.rendered, (w * I).sum(0) / w.sum(), rtol=1e-4)
    # the residual is that of the fitted model (invisible lights zeroed in the rows): ~1e-5 apart
    np.testing.assert_allclose(ra.rms, np.sqrt((w * (I - a.color) ** 2).sum(0) / w.sum()), rtol=1e-3, atol=2e-5)
    assert ra.relative == pytest.approx(np.linalg.norm(ra.rms) / np.linalg.norm(a.color))
    d = sol.to_dict()
    assert d["n_lights"] == 162 and len(d["strokes"]) == 2 and d["solve_seconds"] > 0


def test_no_strokes_gives_the_default_lighting_with_a_warning(sphere):
    sol = Solver(sphere).solve([])
    assert sol.lighting.name == sphere.default_lighting and sol.warnings
    st = S.from_vertices(sphere, [0], (1, 1, 1), id="off", enabled=False)
    sol = Solver(sphere).solve([st])
    assert sol.warnings and sol.result("off").status == "disabled"


def test_bad_stroke_lists(sphere):
    a = S.from_vertices(sphere, [0, 1], (1, 1, 1), id="a")
    with pytest.raises(IbrushError, match="duplicate"):
        Solver(sphere).solve([a, a])
    big = a.replace(vertex_ids=[sphere.n_vertices + 3], weights=[1.0])
    with pytest.raises(IbrushError, match="outside the mesh"):
        Solver(sphere).solve([big])


# --------------------------------------------------------------------------- at scale (issue 10)
def test_memory_is_rows_of_the_painted_vertices_plus_one_system(sphere):
    """Per-stroke data are rows, never n_l x n_l matrices: 60 one-vertex strokes at 642 lobes hold
    one (3, n, n) system and 60 x (k x n) rows, and the view computed rows only for them."""
    rng = np.random.default_rng(0)
    eye = np.array(sphere.camera.origin)
    front = np.nonzero(np.einsum("ij,ij->i", eye - sphere.vertices, sphere.normals) > 0.2)[0]
    ids = rng.choice(front, 60, replace=False)
    st = [S.from_vertices(sphere, [v], rng.uniform(0.1, 0.9, 3), id=f"p{i}") for i, v in enumerate(ids)]
    sv = Solver(sphere, count=642)
    sol = sv.solve(st)
    n = sol.n_lights
    assert sv.system.nbytes == 3 * n * n * 8  # one system (no hot stroke: nothing grew)
    rec_bytes = sum(r.nbytes for r in sv._rows.values())
    assert rec_bytes < 60 * (sv.engine.k * n * 8 + 8 * 5 * n + 64)
    assert sv.view(eye).n_rows == 60 < sphere.n_vertices
    # and the solution is the one of the paper's objective: KKT of the assembled system
    assert all(r.status == "ok" for r in sol.results)


def test_many_edits_stay_equal_to_a_fresh_solve(sphere):
    """Grow, re-weight, recolour and remove strokes more than MAX_SUBTRACTIONS times: the system
    kept by differences (and rebuilt from the rows when due) gives a fresh solve's result."""
    from ibrush.solver import system

    rng = np.random.default_rng(1)
    sv = Solver(sphere)
    eye = np.array(sphere.camera.origin)
    front = np.nonzero(np.einsum("ij,ij->i", eye - sphere.vertices, sphere.normals) > 0.3)[0]
    strokes = {}
    nid = 0
    for step in range(system.MAX_SUBTRACTIONS + 30):
        op = rng.integers(4) if strokes else 0
        if op == 0 or len(strokes) < 3:
            ids = np.unique(rng.choice(front, rng.integers(1, 40)))
            strokes[f"s{nid}"] = S.from_vertices(sphere, ids, rng.uniform(0.1, 0.9, 3), id=f"s{nid}")
            nid += 1
        else:
            k = list(strokes)[rng.integers(len(strokes))]
            s = strokes[k]
            if op == 1:  # grow and re-weight
                ids = np.unique(np.concatenate([s.vertex_ids, rng.choice(front, 5)]))
                strokes[k] = s.replace(vertex_ids=ids, weights=rng.uniform(0.2, 1.0, len(ids)))
            elif op == 2:
                strokes[k] = s.recolored(rng.uniform(0.1, 0.9, 3))
            else:
                del strokes[k]
        sol = sv.solve(list(strokes.values()))
    assert sv.system.stats["rebuilds"] >= 1
    ref = Solver(sphere).solve(list(strokes.values()), warm=False)
    np.testing.assert_allclose(sol.lighting.coeffs, ref.lighting.coeffs, rtol=1e-6,
                               atol=1e-9 * max(1.0, ref.lighting.coeffs.max()))
    for a, b in zip(sol.results, ref.results):
        np.testing.assert_allclose(a.rms, b.rms, rtol=1e-6, atol=1e-9)


def test_stroke_residual_is_the_brush_weighted_mean_and_rms_over_reachable_vertices():
    from ibrush.solver.paper import stroke_residual

    I = np.array([[1.0, 0.0, 0.0], [3.0, 0.0, 0.0], [9.0, 9.0, 9.0]])
    rendered, rms, rel, n, status = stroke_residual([2.0, 0.0, 0.0], [1.0, 3.0, 5.0], I, [True, True, False])
    np.testing.assert_allclose(rendered, [2.5, 0, 0])
    np.testing.assert_allclose(rms, [np.sqrt((1 * 1 + 3 * 1) / 4), 0, 0])
    assert rel == pytest.approx(1.0 / 2.0) and n == 2 and status == "partial"
    assert stroke_residual([1, 1, 1], [1.0], [[0, 0, 0]], [False])[4] == "unreachable"


def test_a_rows_value_does_not_depend_on_the_vertices_computed_with_it(glossy):
    """Issue 23: a vertex's row of T' (base grid and an added lobe's column) is the same whether it
    was computed alone, in a small batch or with every other vertex: BLAS rounds a float32 row
    differently depending on the product it sits in (OpenBLAS's Haswell/Zen kernels: blocks of 12
    rows), and the solve amplifies that into 1e-4 differences between an incremental and a fresh
    solve. The rows are float64 products, equal to 1e-13 of the largest entry (float32 rounding of
    the same rows: 5e-7)."""
    ids = _patch(glossy, (0.2, 0.4, 1.0), 0.35)
    lobe = [(np.array([0.3, 0.5, 0.81]) / np.linalg.norm([0.3, 0.5, 0.81]), 40.0)]
    eye = np.array(glossy.camera.origin)
    one = Solver(glossy).view(eye)
    one.column(*lobe[0])  # the lobe's column then grows with each batch (RowView.ensure)
    for i, m in zip(range(0, len(ids), 13), (1, 5, 13, 70, 3) * 50):
        one.ensure(ids[i:i + m])
    one.ensure(ids)
    every = Solver(glossy).view(eye)
    every.ensure(ids)
    a, b = one.component_rows(ids, lobe), every.component_rows(ids, lobe)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * np.abs(b).max())


@pytest.mark.parametrize("seed", [4, 10])
def test_removing_the_only_stroke_that_sees_some_lights_gives_a_fresh_solve(sphere, seed):
    """Issue 23: at 642 lobes a small stroke sees lights the others do not; subtracted from the
    normal equations it leaves rounding (1e-16 of its part) on their diagonal. The lights with a
    data term are decided from the strokes' rows, not from that diagonal (where the rounding
    crossed ``reg (1 + 1e-9)`` and left coefficients of up to 1e-6 on lights no stroke sees)."""
    rng = np.random.default_rng(seed)
    eye = np.array(sphere.camera.origin)
    front = np.nonzero(np.einsum("ij,ij->i", eye - sphere.vertices, sphere.normals) > 0.05)[0]
    ext = np.ptp(sphere.vertices, 0).max()

    def near(p, r):
        return front[np.linalg.norm(sphere.vertices[front] - p, axis=1) < r]

    a_ids = near(sphere.vertices[rng.choice(front)], 0.15 * ext)
    x_ids = np.setdiff1d(near(sphere.vertices[rng.choice(front)], 0.04 * ext), a_ids)
    assert 0 < len(x_ids) < len(a_ids)  # X is subtracted, not rebuilt from the rows
    A = S.from_vertices(sphere, a_ids, (0.6, 0.5, 0.4), id="A")
    X = S.from_vertices(sphere, x_ids, (0.9, 0.3, 0.2), id="X")
    sv = Solver(sphere, count=642)
    sv.solve([A, X])
    rows = {k[0]: r for k, r in sv._rows.items()}
    assert (rows["X"].lights & ~rows["A"].lights).any()
    warm = sv.solve([A])
    cold = Solver(sphere, count=642).solve([A], warm=False)
    assert sv.system.stats["rebuilds"] == 0
    np.testing.assert_allclose(warm.lighting.coeffs, cold.lighting.coeffs, rtol=1e-6,
                               atol=1e-9 * max(1.0, cold.lighting.coeffs.max()))
    assert not warm.lighting.coeffs[~rows["A"].lights].any()  # no light A does not see is lit


def test_a_stopped_solve_leaves_the_solver_as_if_it_had_not_run(sphere, monkeypatch):
    """A solve stopped at a checkpoint (issue 27: past the action's deadline, or at shutdown) raises
    :class:`~ibrush.core.cancel.Cancelled`; one stopped in the middle of the normal equations' sum
    (the new strokes already counted as members, their products not yet added) leaves a system the
    next solve rebuilds, so it gives what a fresh solver gives."""
    from ibrush.core.cancel import Cancelled, deadline
    from ibrush.solver import system

    a = S.from_vertices(sphere, _patch(sphere, (0, 1, 0), 0.6), (1.0, 0.9, 0.8), id="a")
    b = S.from_vertices(sphere, _patch(sphere, (1, 0, 0), 0.6), (0.2, 0.3, 0.9), id="b")
    c = S.from_vertices(sphere, _patch(sphere, (0, 0, 1), 0.5), (0.05, 0.05, 0.05), id="c")
    with deadline(0.0, "the solve"), pytest.raises(Cancelled, match="the solve took longer"):
        Solver(sphere).solve([a])
    sv = Solver(sphere)
    sv.solve([a])

    def stop():
        raise Cancelled("stopped")
    with monkeypatch.context() as m:
        m.setattr(system, "checkpoint", stop)
        with pytest.raises(Cancelled):
            sv.solve([a, b, c])
    got = sv.solve([a, b, c]).lighting.coeffs
    want = Solver(sphere).solve([a, b, c]).lighting.coeffs
    assert np.allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
