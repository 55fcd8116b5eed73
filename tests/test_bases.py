"""The PRT bases of the approximation study (ibrush.lighting.bases, ibrush.solver.mapfit): each projection and
reconstruction against an analytic case."""
import numpy as np
import pytest

from ibrush.geometry import sphere
from ibrush.lighting import srbf
from ibrush.lighting.bases import from_state, make
from ibrush.lighting.bases import haar, maps, sh
from ibrush.lighting.bases.gaussians import GaussianApproximation, fit_gaussians
from ibrush.lighting.bases.lobes import SRBFBasis


def _latlong(fn, H):
    d = sphere.latlong_pixel_directions(H, 2 * H).reshape(-1, 3)
    return np.asarray(fn(d), np.float64).reshape(H, 2 * H, -1)


def _quadrature(H):
    return (sphere.latlong_pixel_directions(H, 2 * H).reshape(-1, 3),
            sphere.latlong_pixel_solid_angles(H, 2 * H).reshape(-1))


# --------------------------------------------------------------------------- spherical harmonics
def test_sh_orthonormal():
    d, w = _quadrature(256)
    Y = sh.real_sh(d, 8)
    G = (Y * w[:, None]).T @ Y
    assert np.abs(G - np.eye(64)).max() < 2e-3


def test_sh_clamped_cosine_coefficients():
    """int max(0, n.w) Y_lm(w) dw = A_l Y_lm(n) (Ramamoorthi & Hanrahan 2001)."""
    n = np.array([0.3, 0.8, -0.52])
    n /= np.linalg.norm(n)
    d, w = _quadrature(512)
    coef = sh.real_sh(d, 7).T @ (np.maximum(d @ n, 0.0) * w)
    Yn = sh.real_sh(n[None], 7)[0]
    want = np.concatenate([[sh.clamped_cosine_band(l)] * (2 * l + 1) for l in range(7)]) * Yn
    assert np.abs(coef - want).max() < 2e-4
    assert sh.clamped_cosine_band(3) == 0.0 and sh.clamped_cosine_band(2) == pytest.approx(np.pi / 4)


def test_sh_projection_of_a_band_limited_map_is_exact_and_reconstructs_it():
    rng = np.random.default_rng(3)
    c = rng.normal(size=(16, 3))
    img = _latlong(lambda d: sh.real_sh(d, 4) @ c, 256)
    ap = make("sh", 4).fit(img)
    assert ap.terms == 16 and ap.transfer_floats == 16
    assert np.abs(ap.coeffs - c).max() < 2e-3
    d = sphere.icosphere_directions(162)
    assert np.abs(ap.evaluate(d) - sh.real_sh(d, 4) @ c).max() < 1e-2
    assert np.abs(make("sh", 6).fit(img).coeffs[16:]).max() < 2e-3  # higher bands of a band-limited map vanish


def test_sh_rejects_orders_out_of_range():
    with pytest.raises(ValueError):
        sh.real_sh(np.array([[0.0, 1.0, 0.0]]), sh.MAX_ORDER + 1)
    with pytest.raises(ValueError):
        make("sh", 0)


# --------------------------------------------------------------------------- Haar
def test_haar_transform_is_orthonormal_and_inverts_exactly():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 6, 16, 16))
    c = haar.forward(x)
    assert np.allclose((c ** 2).sum(axis=(-1, -2)), (x ** 2).sum(axis=(-1, -2)), rtol=1e-12)
    assert np.allclose(haar.inverse(c), x, atol=1e-12)


def test_haar_of_a_constant_is_one_scaling_coefficient():
    c = haar.forward(np.full((8, 8), 2.5))
    assert c[0, 0] == pytest.approx(2.5 * 8)
    c[0, 0] = 0.0
    assert np.abs(c).max() < 1e-12


def test_haar_support_areas():
    a = haar.support_area(4)
    assert a[0, 0] == 16 and a[0, 1] == 16 and a[1, 1] == 16 and a[2, 2] == 4 and a[0, 3] == 4
    with pytest.raises(ValueError):
        haar.support_area(6)


def test_cubemap_texel_of_finds_every_texel_centre():
    d, _ = sphere.cubemap_directions(8)
    assert (sphere.cubemap_texel_of(d, 8) == np.arange(6 * 64)).all()
    assert (sphere.cubemap_texel_of(3.0 * d, 8) == np.arange(6 * 64)).all()


def test_haar_with_all_terms_reconstructs_the_cube_map_and_projects_exactly():
    rng = np.random.default_rng(2)
    img = rng.gamma(1.0, size=(32, 64, 3))
    n = 8
    ap = haar.HaarBasis(n, k=6 * n * n).fit(img)
    tex = maps.cube_texels(img, n)
    assert np.allclose(ap.texels, tex, rtol=1e-10, atol=1e-12)
    d, omega = sphere.cubemap_directions(n)
    samples = rng.random((5, 6 * n * n)).astype(np.float32)
    t = ap.project(samples, d, omega)                           # (5, 6 n^2) transfer coefficients
    assert np.allclose(t.astype(np.float64) @ ap.coeffs, samples.astype(np.float64) @ tex, rtol=1e-4)
    with pytest.raises(ValueError):
        ap.project(samples[:, :10], d[:10], omega[:10])


def test_haar_keeps_the_largest_area_weighted_terms():
    img = np.zeros((32, 64, 3))
    img[10, 20] = 1000.0                                        # a small bright light on a dark map
    img += 0.1
    full = haar.HaarBasis(8, k=6 * 64).fit(img)
    few = haar.HaarBasis(8, fraction=0.05).fit(img)
    assert few.terms == round(0.05 * 6 * 64)
    w = np.linalg.norm(full.coeffs, axis=1) * np.tile(haar.support_area(8).ravel(), 6)[full.kept]
    assert np.all(np.diff(w) <= 1e-9)                           # the full fit lists them in decreasing order
    assert set(few.kept) == set(full.kept[: few.terms])
    # the scaling coefficients are kept first, so each face keeps its texel sum (its mean radiance per texel)
    assert np.allclose(few.texels.reshape(6, -1, 3).sum(1), full.texels.reshape(6, -1, 3).sum(1), rtol=1e-10)


# --------------------------------------------------------------------------- maps
def test_resampling_keeps_the_power():
    rng = np.random.default_rng(4)
    img = rng.gamma(0.5, size=(64, 128, 3))
    img[5, 7] = 1e4
    power = maps.MapSamples.of(img).power()
    _, omega = sphere.cubemap_directions(16)
    assert np.allclose(omega @ maps.cube_texels(img, 16), power, rtol=1e-9)
    assert np.allclose(maps.MapSamples.of(maps.downsample(img, 16)).power(), power, rtol=1e-9)


# --------------------------------------------------------------------------- Gaussians
def test_gaussian_integral_of_the_projection():
    """The projection integrates each lobe to its closed form ``2 pi (1 - e^-2 lam) / lam``, also a lobe narrower
    than the transfer texels."""
    c = sphere.icosphere_directions(12)[:3]
    lam = np.array([2.0, 50.0, 3000.0])
    ap = GaussianApproximation(c, lam, np.ones((3, 3)))
    d, omega = sphere.cubemap_directions(8)
    t = ap.project(omega[None, :].astype(np.float32), d, omega)
    assert np.allclose(t[0], srbf.single_integral(lam), rtol=1e-5)


def test_gaussian_fit_recovers_two_lobes():
    c = np.array([[0.0, 1.0, 0.0], [0.8, 0.0, 0.6]])
    lam = np.array([4.0, 40.0])
    a = np.array([[1.0, 0.8, 0.6], [5.0, 5.0, 4.0]])
    img = _latlong(lambda d: srbf.evaluate(d, c, lam) @ a, 64)
    ap = fit_gaussians(img, 2)
    order = np.argsort(ap.bandwidths)
    assert np.allclose(ap.centres[order], c, atol=1e-3)
    assert np.allclose(ap.bandwidths[order], lam, rtol=1e-2)
    assert np.allclose(ap.coeffs[order], a, rtol=1e-2)


# --------------------------------------------------------------------------- SRBFs, state round trips
def test_states_round_trip():
    rng = np.random.default_rng(5)
    img = rng.gamma(1.0, size=(32, 64, 3)).astype(np.float32)
    d = sphere.icosphere_directions(42)
    for ap in (make("sh", 3).fit(img), haar.HaarBasis(4, k=20).fit(img), SRBFBasis(42).fit(img),
               GaussianApproximation(d[:2], np.array([3.0, 9.0]), np.ones((2, 3)))):
        st = {k: (np.asarray(v) if not isinstance(v, str) else v) for k, v in ap.state().items()}
        back = from_state(st)
        assert back.basis == ap.basis and back.terms == ap.terms
        assert np.array_equal(back.evaluate(d), ap.evaluate(d))


def test_make_names_what_is_wrong():
    assert make("haar64", "1%").count() == round(0.01 * 6 * 64 * 64)
    for name, value in (("haar32", "x%"), ("haar32", "0%"), ("srbf", 0), ("sg", 1.5), ("nope", 1)):
        with pytest.raises(ValueError):
            make(name, value)


def test_multiscale_fit_of_a_dictionary_lobe():
    from ibrush.solver.mapfit import fit_multiscale

    c = sphere.icosphere_directions(162)[7]
    lam = srbf.lighting_bandwidth(162)
    img = _latlong(lambda d: srbf.evaluate(d, c[None], np.array([lam]))[:, :1] * np.array([[2.0, 1.0, 0.5]]), 64)
    L = fit_multiscale(img, levels=(162, 642))
    big = np.argmax(L.coeffs[:, 0])
    assert np.allclose(L.centres[big], c) and L.bandwidths[big] == pytest.approx(lam)
    # most of the power in that one lobe, the map's power kept to a few per cent
    P = srbf.single_integral(L.bandwidths)[:, None] * L.coeffs
    assert P[big, 0] > 0.9 * P[:, 0].sum()
    assert np.allclose(P.sum(0), maps.MapSamples.of(img).power(), rtol=0.05)


# --------------------------------------------------------------------------- on the engine
def test_engine_relighting_is_the_quadrature_of_the_approximated_map():
    """Through the study's engine path, ``sum_j t_j l_j`` equals ``sum_d T(d) dOmega L~(d)`` with ``L~`` the
    approximation at the transfer directions: for SH by linearity, for Haar with every term by orthonormality."""
    from ibrush.engine.transfer import TransferEngine
    from ibrush.engine.visibility import compute_visibility
    from validation.bases import linear_radiance
    from validation.scenes import small_scene

    sc = small_scene("glossy_sphere", resolution=(16, 16))
    eng = TransferEngine(sc, compute_visibility(sc, 8, use_cache=False, progress=False), transfer_resolution=8,
                         projection="direct", t_count=162)
    eye = np.array(sc.camera.origin, float)
    rng = np.random.default_rng(6)
    img = rng.gamma(1.0, size=(32, 64, 3))
    samples, colors, front = eng.transfer_samples(eye)
    for ap in (make("sh", 3).fit(img), haar.HaarBasis(8, k=6 * 64).fit(img)):
        I, _, _ = linear_radiance(eng, ap, eye)
        Ld = ap.evaluate(eng.dirs)                                          # (D, 3)
        want = sum(colors[k, front] * (samples[k].astype(np.float64) @ Ld) for k in range(len(samples)))
        assert np.allclose(I[front], want, rtol=1e-4, atol=1e-6 * np.abs(want).max()), ap.basis
        assert not I[~front].any()
