"""validation/: metrics, masks, checks, env-map input errors, the report files, the study's resume.

Fast tests (small images, few samples); the CI error bounds are in test_validation_bounds.py.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from ibrush.cli import main
from ibrush.core.errors import IbrushError
from validation import checks, metrics


# --------------------------------------------------------------------------- metrics
def test_rel_rmse_and_noise_correction():
    b = np.ones((4, 4, 3))
    a = b * 1.1
    assert metrics.rel_rmse(a, b) == pytest.approx(0.1)
    m = np.zeros((4, 4), bool)
    m[0, 0] = True
    a2 = b.copy()
    a2[1, 1] = 5.0  # outside the mask: ignored
    assert metrics.rel_rmse(a2, b, m) == 0.0
    assert np.isnan(metrics.rel_rmse(b, np.zeros_like(b)))
    assert metrics.noise_corrected(0.05, 0.03) == pytest.approx(0.04)
    assert metrics.noise_corrected(0.01, 0.03) == 0.0


def test_pixel_errors_floor_and_percentiles():
    b = np.ones((10, 10, 3))
    b[0, 0] = 0.0  # a black reference pixel must not blow up the per-pixel error
    a = b + 0.01
    e = metrics.pixel_errors(a, b, np.ones((10, 10), bool))
    assert e.max() < 2.0
    assert np.median(e) == pytest.approx(0.01)
    p = metrics.percentiles(e)
    assert set(p) == {"p50", "p95", "p99"} and p["p50"] <= p["p95"] <= p["p99"]
    assert np.isnan(metrics.percentiles([])["p50"])


def test_object_mask_needs_full_coverage_in_both():
    a_ref = np.array([[1.0, 0.5], [1.0, 0.0]])
    a_prt = np.array([[1.0, 1.0], [0.99, 0.0]])
    assert metrics.object_mask(a_ref, a_prt).tolist() == [[True, False], [False, False]]


def test_highlight_mask_is_top_five_percent():
    rgb = np.zeros((20, 20, 3))
    rgb[..., :] = np.linspace(0, 1, 400).reshape(20, 20, 1)
    m = metrics.highlight_mask(rgb, np.ones((20, 20), bool))
    assert m.sum() == 20 and m.ravel()[-20:].all()


# --------------------------------------------------------------------------- checks
def _blob(r0, c0, peak=1.0, n=64, s=3.0):
    rr, cc = np.mgrid[:n, :n] + 0.5
    y = 0.1 + peak * np.exp(-((rr - r0) ** 2 + (cc - c0) ** 2) / (2 * s * s))
    return np.repeat(y[..., None], 3, -1)


def test_highlight_check_finds_position_and_peak():
    obj = np.ones((64, 64), bool)
    r, c, p = checks.highlight(_blob(20.0, 40.0), obj)
    assert abs(r - 20.0) < 0.3 and abs(c - 40.0) < 0.3
    assert checks.highlight_check(_blob(20, 40), _blob(20.5, 40.5), obj)["passed"]
    moved = checks.highlight_check(_blob(20, 44), _blob(20, 40), obj)
    assert not moved["passed"] and moved["offset_px"] == pytest.approx(4.0, abs=0.3)
    dimmer = checks.highlight_check(_blob(20, 40, peak=0.7), _blob(20, 40), obj)
    assert not dimmer["passed"] and dimmer["peak_ratio"] < 0.9


def test_shadow_ratio_check_on_synthetic_images():
    H = W = 40

    class Geo:
        part = np.ones((H, W), int)

    blocked = np.zeros((H, W))
    blocked[15:25, 15:25] = 0.6
    obj = np.ones((H, W), bool)
    ref = np.ones((H, W, 3))
    ref[15:25, 15:25] = 0.5
    prt = ref.copy()
    ok = checks.shadow_ratio_check(prt, ref, Geo, blocked, obj, 1)
    assert ok["passed"] and ok["ratio_ref"] == pytest.approx(0.5)
    prt[15:25, 15:25] = 0.3  # PRT shadow too dark
    bad = checks.shadow_ratio_check(prt, ref, Geo, blocked, obj, 1)
    assert not bad["passed"] and bad["relative_difference"] == pytest.approx(-0.4)
    none = checks.shadow_ratio_check(prt, ref, Geo, np.zeros((H, W)), obj, 1)  # no shadow at all
    assert none["passed"] is None and not none["applicable"]


def test_ciede2000_display_zero_for_equal_colors():
    from ibrush.core.tonemap import ToneMap
    from validation.report import ciede2000_display

    tm = ToneMap()
    c = np.array([[0.2, 0.4, 0.6], [1.0, 0.5, 0.1]])
    assert np.allclose(ciede2000_display(c, c, tm), 0.0)
    assert ciede2000_display(c[:1], c[:1] * 1.5, tm)[0] > 3.0


# --------------------------------------------------------------------------- env-map input
def test_check_envmap_rejects_bad_maps():
    from validation.reference import check_envmap

    good = np.ones((8, 16, 3), np.float32)
    assert check_envmap(good).shape == (8, 16, 3)
    with pytest.raises(IbrushError, match="2:1"):
        check_envmap(np.ones((8, 8, 3)))
    bad = good.copy()
    bad[2, 3, 1] = np.nan
    with pytest.raises(IbrushError, match="NaN"):
        check_envmap(bad)
    bad = good.copy()
    bad[::2, ::2] = -0.5          # a quarter of the texels negative: 17 % of the power, not ringing
    with pytest.raises(IbrushError, match="negative"):
        check_envmap(bad)
    ring = good.copy()
    ring[3, 4, 1] = -0.01         # compression ringing: clamped to 0 (the loading rule)
    out = check_envmap(ring)
    assert out[3, 4, 1] == 0 and (out >= 0).all()


@pytest.mark.parametrize("kind", ["square", "nan", "negative", "garbage", "missing", "suffix"])
def test_validate_cli_bad_envmap_exit_2(tmp_path, kind, capsys):
    from ibrush.io.images import write_exr

    p = tmp_path / "env.exr"
    img = np.ones((16, 32, 3), np.float32)
    if kind == "square":
        write_exr(p, np.ones((16, 16, 3), np.float32))
    elif kind == "nan":
        img[3, 4] = np.nan
        write_exr(p, img)
    elif kind == "negative":      # signed data, far more than compression ringing
        img[::2, ::2] = -0.5
        write_exr(p, img)
    elif kind == "garbage":
        p.write_bytes(b"this is not an EXR file" * 10)
    elif kind == "suffix":
        p = tmp_path / "env.png"
        p.write_bytes(b"\x89PNG")
    rc = main(["validate", "builtin:sphere", "--lighting", str(p), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error:"), err
    assert not (tmp_path / "out" / "report.json").exists()


def test_lighting_from_envmap_reproduces_an_srbf_map():
    from ibrush.lighting.model import preset
    from validation.reference import lighting_from_envmap

    L = preset("studio")
    img = L.to_latlong(64)
    fit, err = lighting_from_envmap(img, 162)
    assert err["irradiance"] < 0.01 and abs(err["power"] - 1) < 0.01


def test_downsample_envmap_keeps_power():
    from ibrush.geometry import sphere
    from validation.reference import downsample_envmap

    rng = np.random.default_rng(0)
    img = rng.random((64, 128, 3))
    small = downsample_envmap(img, 16)
    p0 = (img * sphere.latlong_pixel_solid_angles(64, 128)[..., None]).sum((0, 1))
    p1 = (small * sphere.latlong_pixel_solid_angles(16, 32)[..., None]).sum((0, 1))
    assert np.allclose(p0, p1, rtol=0.02)


# --------------------------------------------------------------------------- references
def test_vertex_reference_matches_analytic_lambertian(sphere_scene):
    """Top of a unit diffuse sphere (albedo 0.7) under constant radiance 1: radiance 0.7."""
    from ibrush.geometry.camera import Camera
    from ibrush.lighting.model import preset
    from validation.reference import vertex_radiance, visible_vertices

    sc = sphere_scene
    cam = Camera(origin=(0.0, 4.0, 0.01), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, -1.0), resolution=(32, 32))
    vis = visible_vertices(sc, cam)
    top = int(np.argmax(sc.vertices[:, 1]))
    assert vis[top] and not vis[int(np.argmin(sc.vertices[:, 1]))]
    L = preset("constant")
    rad = vertex_radiance(sc, L, cam, spp=4096, vertices=[top])
    refl = np.array(sc.parts[0].bsdf["reflectance"]["value"])
    assert np.allclose(rad[0], refl, rtol=0.02)


def test_visible_vertices_hides_occluded_and_back_faces():
    from validation.reference import visible_vertices
    from validation.scenes import small_scene

    sc = small_scene("statue")
    vis = visible_vertices(sc)
    # plane vertices under the pedestal are hidden; the statue's back is hidden
    V = sc.vertices
    under = (sc.vertex_part == 1) & (np.hypot(V[:, 0], V[:, 2]) < 0.2)
    assert under.any() and not vis[under].any()
    assert 0.2 < vis.mean() < 0.6


def test_evaluate_and_report_files(tmp_path):
    """The whole report on a tiny image: files, keys, numbers in range."""
    from ibrush.geometry.camera import Camera
    from validation.report import evaluate, write_report
    from validation.scenes import scene_lighting, small_scene

    sc = small_scene("statue")
    cam = Camera(**{**sc.camera.__dict__, "resolution": (48, 48)})
    ev = evaluate(sc, scene_lighting("statue"), camera=cam, spp=32, vertex_spp=16, path_spp=8)
    paths = write_report(ev, tmp_path)
    s = json.loads(paths["json"].read_text())
    assert s["reference"]["seeds"] == [1, 2] and s["reference"]["noise"] > 0
    assert 0 < s["image"]["rel_rmse"] < 0.5 and s["image"]["n_pixels"] > 500
    assert {"p50", "p95", "p99"} <= set(s["image"]["pixel_rel_error"])
    assert "shadow" in s["image"] and "highlight" in s["image"]
    assert 0 < s["vertices"]["rel_rmse"] < 0.5
    assert s["path"]["path_over_direct_mean"] > 1.0  # interreflection only adds light
    assert any(c["check"] == "shadow_ratio" for c in s["checks"])
    md = paths["markdown"].read_text()
    assert "object-pixel relRMSE" in md and "reference's own noise" in md
    from PIL import Image

    with Image.open(paths["compare"]) as im:
        assert im.size[0] > 3 * im.size[1] / 2


def test_validate_command_writes_report(tmp_path, capsys):
    out = tmp_path / "v"
    rc = main(["validate", "builtin:sphere", "--lighting", "studio", "--out", str(out), "--resolution", "32", "32",
               "--spp", "16", "--vertex-spp", "8"])
    assert rc == 0, capsys.readouterr().err
    s = json.loads((out / "report.json").read_text())
    assert s["input"]["kind"] == "preset" and s["resolution"] == [32, 32]
    assert (out / "compare.png").exists() and (out / "report.md").exists()


def test_validate_command_envmap_input(tmp_path, capsys):
    from ibrush.io.images import write_exr
    from ibrush.lighting.model import preset

    env = tmp_path / "env.exr"
    write_exr(env, preset("sky").to_latlong(32))
    out = tmp_path / "v"
    rc = main(["validate", "builtin:sphere", "--lighting", str(env), "--out", str(out), "--resolution", "24", "24",
               "--spp", "8", "--vertex-spp", "0"])
    assert rc == 0, capsys.readouterr().err
    s = json.loads((out / "report.json").read_text())
    assert s["input"]["kind"] == "envmap" and "srbf_fit" in s["input"] and "original_envmap" in s
    ch = s["input"]["srbf_fit"]["count_choice"]   # no --l-srbfs: the import's rule chose the count
    assert ch["chosen"] == s["engine"]["l_srbfs"] and "L-SRBFs chosen" in capsys.readouterr().out


# --------------------------------------------------------------------------- study
def test_study_configurations_one_at_a_time():
    from validation.study import DEFAULTS, SWEEP, configurations

    cfg = configurations(("statue", "teapot"))
    n_plain = sum(len(v) - 1 for k, v in SWEEP.items() if k != "roughness")
    assert len([c for c in cfg if c[0] == "statue"]) == 1 + n_plain
    assert len([c for c in cfg if c[0] == "teapot"]) == 1 + n_plain + len(SWEEP["roughness"]) - 1
    for _, p, v, st in cfg:
        diff = {k for k in DEFAULTS if st[k] != DEFAULTS[k]}
        assert diff == (set() if p == "default" else {p})


def test_study_resumes(tmp_path):
    from validation import study

    sweep = {"projection": ["least_squares", "direct"]}
    rows = study.run(tmp_path, scenes=["sphere"], spp=4, vertex_spp=2, sweep=sweep, progress=False)
    assert [r["parameter"] for r in rows] == ["default", "projection"]
    lines = (tmp_path / "results.csv").read_text().splitlines()
    assert len(lines) == 3
    # an interrupted run lost its last row: the next run redoes only that one
    (tmp_path / "results.csv").write_text("\n".join(lines[:2]) + "\n")
    rows = study.run(tmp_path, scenes=["sphere"], spp=4, vertex_spp=2, sweep=sweep, progress=False)
    assert len(rows) == 2 and len((tmp_path / "results.csv").read_text().splitlines()) == 3
    assert len(list((tmp_path / "refs").glob("*.npz"))) == 1  # the reference was reused
    for f in ("results.md", "error_vs_parameter.png", "time_vs_error.png", "compare_sphere.png"):
        assert (tmp_path / f).exists(), f


# --------------------------------------------------------------------------- sessions
def _session(tmp_path, scene_spec="builtin:sphere"):
    from conftest import scene_of
    from ibrush.session.model import Session
    from ibrush.strokes import from_screen

    sc = scene_of(scene_spec)
    s = Session(sc, scene_ref=scene_spec)
    cam = sc.camera
    for k, (c, r, col) in enumerate([(0.45, 0.4, (0.5, 0.3, 0.2)), (0.6, 0.6, (0.1, 0.2, 0.4))]):
        s.add_stroke(from_screen(sc, cam, [[c * cam.width, r * cam.height]], col, radius=12, id=f"dab{k}"))
    return s, s.save(tmp_path / "sess")


def test_validate_session_reports_stroke_fidelity(tmp_path, capsys):
    pytest.importorskip("ibrush.session.model")
    sess, path = _session(tmp_path)
    out = tmp_path / "v"
    rc = main(["validate", "builtin:sphere", "--lighting", str(path.parent), "--out", str(out), "--resolution", "32",
               "32", "--spp", "256", "--vertex-spp", "64"])
    assert rc == 0, capsys.readouterr().err
    s = json.loads((out / "report.json").read_text())
    assert s["input"]["kind"] == "session"
    st = s["strokes"]
    assert st["n_strokes"] == 2 and [p["id"] for p in st["per_stroke"]] == ["dab0", "dab1"]
    for p in st["per_stroke"]:
        assert p["visible"] and p["delta_e"] >= 0 and "delta_e_prt" in p
        assert p["delta_e_prt_vs_mitsuba"] < 3.0  # PRT and Mitsuba agree at the strokes
    assert "CIEDE2000" in (out / "report.md").read_text()


def test_validate_session_of_another_mesh_exit_2(tmp_path, capsys):
    pytest.importorskip("ibrush.session.model")
    _, path = _session(tmp_path)
    rc = main(["validate", "builtin:teapot", "--lighting", str(path), "--out", str(tmp_path / "v")])
    err = capsys.readouterr().err
    assert rc == 2 and "mesh" in err, err
    assert not (tmp_path / "v").exists()


def test_validate_lighting_json_input(tmp_path, capsys):
    from ibrush.lighting.model import preset

    p = tmp_path / "light.json"
    preset("sky").save(p)
    out = tmp_path / "v"
    rc = main(["validate", "builtin:sphere", "--lighting", str(p), "--out", str(out), "--resolution", "24", "24",
               "--spp", "8", "--vertex-spp", "0"])
    assert rc == 0, capsys.readouterr().err
    s = json.loads((out / "report.json").read_text())
    assert s["input"]["kind"] == "lighting" and "vertices" not in s
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["validate", "builtin:sphere", "--lighting", str(bad), "--out", str(out)]) == 2
