"""The first minute's caches: each expensive derived artefact is computed once per content and then read
from the library's content store (a new process finds it), a damaged entry is rebuilt with a warning, and
the faster visibility filter gives the same fractions. (The waits themselves are timed by
validation/bench_first_minute.py, not here.)"""
import numpy as np
import pytest
from conftest import scene_of

from ibrush.core import store as cs
from ibrush.engine import transfer, visibility
from ibrush.geometry import mesh as meshmod
from ibrush.geometry import sphere
from ibrush.geometry.builtin import make_builtin
from ibrush.geometry.sphere import cubemap_directions
from ibrush.lighting import model
from ibrush.materials import bsdf as B

GLOSSY = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3,
          "diffuse_reflectance": {"type": "rgb", "value": [0.5, 0.35, 0.25]}}


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("IBRUSH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _refuse(*a, **k):
    raise AssertionError("recomputed although the store holds it")


def test_fractions_table_matches_the_solid_angle_weighted_average():
    rng = np.random.default_rng(3)
    bits = rng.integers(0, 256, (300, 6 * 32 * 32 // 8), dtype=np.uint8)
    bits[:20] = 0  # all visible
    bits[20:40] = 255  # all blocked
    vis = visibility.Visibility(bits, 32, 1e-3, "k")
    R, res, f = 32, 8, 4
    _, w = cubemap_directions(R)
    w = w.reshape(6, res, f, res, f)
    open_ = 1.0 - vis.blocked().astype(np.float64).reshape(-1, 6, res, f, res, f)
    ref = (np.einsum("nabcde,abcde->nabd", open_, w) / w.sum(axis=(2, 4))).reshape(len(bits), -1)
    got = vis.fractions(res)
    assert got.dtype == np.float32 and got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-7)
    assert (got[:20] == 1).all() and (got[20:40] == 0).all()
    rows = [299, 5, 41]
    np.testing.assert_array_equal(vis.fractions(res, rows), got[rows])
    np.testing.assert_allclose(vis.fractions(16), vis.fractions(16, chunk=7), rtol=0, atol=0)  # the general path


def test_brdf_table_and_its_colour_split_are_computed_once_per_bsdf(cache, monkeypatch):
    B.tabulate.cache_clear()
    first = B.tabulate(GLOSSY)
    tabs, cols = first.color_components()
    B.tabulate.cache_clear()  # a new process: nothing in memory
    monkeypatch.setattr(B, "_tabulate_arrays", _refuse)
    again = B.tabulate(GLOSSY)
    np.testing.assert_array_equal(again.data, first.data)
    t2, c2 = again.color_components()
    np.testing.assert_array_equal(t2, tabs)
    np.testing.assert_array_equal(c2, cols)
    assert again.cell_centred and not again.lambertian
    other = dict(GLOSSY, alpha=0.2)  # other content: not the stored entry
    with pytest.raises(AssertionError, match="recomputed"):
        B.tabulate(other)
    B.tabulate.cache_clear()


def test_a_damaged_table_entry_is_rebuilt_with_a_warning(cache, caplog):
    B.tabulate.cache_clear()
    first = B.tabulate(GLOSSY)
    (entry,) = (cache / "brdf-table").glob("*.npz")
    entry.write_bytes(entry.read_bytes()[:1000])
    B.tabulate.cache_clear()
    with caplog.at_level("WARNING", logger="ibrush.core.store"):
        again = B.tabulate(GLOSSY)
    assert any("unreadable" in r.getMessage() and str(entry) in r.getMessage() for r in caplog.records)
    np.testing.assert_array_equal(again.data, first.data)
    assert cs.derived_store().check_arrays("brdf-table", entry.stem) == "cached"  # replaced
    B.tabulate.cache_clear()


def test_projection_fit_icosphere_and_prepared_mesh_come_from_the_store(cache, monkeypatch):
    transfer.projection_matrix.cache_clear()
    P = transfer.projection_matrix(162, "least_squares")
    img = np.random.default_rng(0).uniform(0, 1, (16, 32, 3))
    L = model.fit_latlong(img, 42)
    V, F = make_builtin("sphere", subdivisions=2)
    v1, f1, rep1 = meshmod.prepare_once(V, F, target_vertices=100)
    assert len(v1) <= 110 and rep1.decimated_to == 100
    sphere._icosphere.cache_clear()
    d = sphere.icosphere_directions(642)

    transfer.projection_matrix.cache_clear()
    sphere._icosphere.cache_clear()
    monkeypatch.setattr(np.linalg, "pinv", _refuse)
    monkeypatch.setattr(model, "_fit_latlong", _refuse)
    monkeypatch.setattr(meshmod, "prepare", _refuse)
    np.testing.assert_array_equal(transfer.projection_matrix(162, "least_squares"), P)
    assert not transfer.projection_matrix(162, "least_squares").flags.writeable
    np.testing.assert_array_equal(model.fit_latlong(img, 42).coeffs, L.coeffs)
    v2, f2, rep2 = meshmod.prepare_once(V, F, target_vertices=100)
    np.testing.assert_array_equal(v2, v1)
    np.testing.assert_array_equal(f2, f1)
    assert rep2 == rep1
    np.testing.assert_array_equal(sphere.icosphere_directions(642), d)
    with pytest.raises(AssertionError, match="recomputed"):
        meshmod.prepare_once(V, F, target_vertices=90)
    with pytest.raises(AssertionError, match="recomputed"):
        model.fit_latlong(img[::-1], 42)
    transfer.projection_matrix.cache_clear()
    sphere._icosphere.cache_clear()


def test_the_derived_store_is_the_cache_folder_under_the_cache_bound(cache, monkeypatch):
    monkeypatch.setenv("IBRUSH_CACHE_LIMIT", "300K")
    st = cs.derived_store()
    assert st.root == str(cache) and st.max_bytes == 300 * 1024
    assert cs.derived_store() is st  # one object per folder and bound: its size is counted once
    big = {"x": np.zeros(20_000)}  # 160 kB each
    cs.cached_arrays("t", "a" * 8, lambda: big)
    cs.cached_arrays("t", "b" * 8, lambda: big)
    cs.cached_arrays("t", "c" * 8, lambda: big)  # over the bound: the least recently used goes
    assert st.keys("t", "npz") <= {"b" * 8, "c" * 8} and "c" * 8 in st.keys("t", "npz")


def test_coarse_visibility_is_one_ray_per_transfer_texel_spread_over_its_block():
    from ibrush.geometry.ray_origins import ray_points
    from ibrush.geometry.raycast import scene_for

    sc = scene_of("builtin:teapot")
    full = visibility.compute_visibility(sc, 32, use_cache=False, progress=False)
    coarse = visibility.coarse_visibility(sc, 32)
    assert coarse.factor == 4 and coarse.bits.shape == full.bits.shape and coarse.key != full.key
    # each 4 x 4 block holds the one answer of the ray toward the 8 x 8 map's texel centre
    direct = visibility.cast(ray_points(sc, coarse.eps), sc.normals, scene_for(sc), cubemap_directions(8)[0],
                             coarse.eps, progress=False)  # from each vertex's ray point, as every vertex ray
    want = np.unpackbits(direct, axis=1, count=384).astype(bool)
    np.testing.assert_array_equal(coarse.fractions(8) == 0, want)
    assert set(np.unique(coarse.fractions(8))) <= {0.0, 1.0}
    # and it is a stand-in for the full result: most texels agree, the mean visible fraction is close
    ff, fc = full.fractions(8), coarse.fractions(8)
    assert np.abs(fc - ff).mean() < 0.05 and abs(fc.mean() - ff.mean()) < 0.01, (np.abs(fc - ff).mean(), fc.mean(), ff.mean())


def test_unshadowed_preview_radiance_is_albedo_over_pi_times_the_irradiance():
    from ibrush.engine.preview import base_albedo, unshadowed_radiance

    assert np.allclose(base_albedo({"type": "twosided", "bsdf": {"type": "diffuse", "reflectance":
                                                                   {"type": "rgb", "value": [0.2, 0.4, 0.6]}}}),
                       [0.2, 0.4, 0.6])
    assert np.allclose(base_albedo(GLOSSY), [0.5, 0.35, 0.25]) and np.allclose(base_albedo({"type": "conductor"}), 0.5)
    sc = scene_of("builtin:sphere")
    L = model.preset(sc.default_lighting, 162)
    got = unshadowed_radiance(sc, L)
    # a fine quadrature of the same integral (radiance from every direction, cosine-weighted) as the truth
    d, w = sphere.cubemap_directions(32)
    E = np.maximum(sc.normals.astype(np.float64) @ d.T, 0) @ (L.evaluate_smooth(d) * w[:, None])
    for x in L.sharp:
        E += np.maximum(sc.normals @ x.direction, 0)[:, None] * x.power()
    want = base_albedo(sc.parts[0].bsdf) / np.pi * E
    assert got.shape == (sc.n_vertices, 3) and got.dtype == np.float32
    assert np.linalg.norm(got - want) < 0.01 * np.linalg.norm(want)
    # and it is lighting-linear: twice the lighting, twice the radiance
    L2 = L.copy()
    L2.coeffs *= 2
    for x in L2.sharp:
        x.radiance = x.radiance * 2
    np.testing.assert_allclose(unshadowed_radiance(sc, L2), 2 * got, rtol=1e-5)
