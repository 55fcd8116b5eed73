"""Importing an env map: fit, mask groups, grouped editing from strokes, CLI and bad input."""
import numpy as np
import pytest
from PIL import Image

from ibrush.cli import main
from ibrush.core.errors import IbrushError
from ibrush.geometry import sphere
from ibrush.io.images import read_hdr_image, write_exr
from ibrush.lighting import model as lighting
from ibrush.lighting.envmap import (
    GroupedEnvironment,
    fit_lighting,
    import_environment,
    load_environment,
    load_mask,
    map_error,
    srbf_groups,
)
from ibrush.solver.groups import solve_groups


@pytest.fixture(scope="module")
def envfile(tmp_path_factory):
    d = tmp_path_factory.mktemp("env")
    img = lighting.preset("studio", 642).to_latlong(64)
    write_exr(d / "env.exr", img)
    mask = np.zeros((32, 64, 3), np.uint8)
    mask[:16] = (255, 0, 0)  # upper hemisphere: group of red pixels
    mask[16:] = (0, 0, 255)
    Image.fromarray(mask).save(d / "mask.png")
    return d, img


def test_fit_of_an_srbf_map_is_close_and_keeps_power(envfile):
    _, img = envfile
    L, info = fit_lighting(img, 642, fit_height=64)
    assert info["map_rel_rmse_resampled"] < 0.01
    w = sphere.latlong_pixel_solid_angles(*img.shape[:2])[..., None]
    assert np.allclose(L.total_power(), (img * w).sum((0, 1)), rtol=1e-6)
    assert map_error(L, img, 64) < 0.01  # same grid as the map: no resampling difference


def test_point_light_power_is_preserved():
    img = np.full((64, 128, 3), 0.2, np.float32)
    img[20:22, 40:42] = 2000.0
    L, _ = fit_lighting(img, 642, fit_height=64)
    w = sphere.latlong_pixel_solid_angles(64, 128)[..., None]
    assert np.allclose(L.total_power(), (img * w).sum((0, 1)), rtol=1e-6)


def test_mask_groups_follow_the_lobe_centres(envfile):
    d, img = envfile
    labels = load_mask(d / "mask.png", img.shape[:2])
    assert labels.shape == img.shape[:2] and set(np.unique(labels)) == {0, 1}
    L = lighting.Lighting.uniform(642)
    g = srbf_groups(L, labels)
    top = labels[0, 0]
    assert (g[L.centres[:, 1] > 0.1] == top).all() and (g[L.centres[:, 1] < -0.1] != top).all()


def test_grouped_solve_scales_only_the_painted_side(envfile, shared_scene):
    from ibrush import strokes as S

    d, img = envfile
    env, info = import_environment(d / "env.exr", d / "mask.png", count=162, fit_height=32)
    sc = shared_scene("sphere")
    v = int(np.argmax(sc.vertices[:, 1] + 0.3 * sc.vertices[:, 2]))  # near the top, facing the camera
    from ibrush.engine.pipeline import engine_for, prt_radiance

    L = env.lighting()  # all scales 1: the imported map as it is (lobes and the sharp lights split off it)
    shown = prt_radiance(sc, L, sc.camera.origin, engine=engine_for(sc))[0][v]
    target = shown * np.array([2.0, 1.0, 0.5])
    sol = solve_groups(sc, env, [S.from_vertices(sc, [v], target, id="warm")])
    assert sol.residuals[0]["relative"] < 0.02
    top = int(env.labels[0, 0])
    assert sol.scales[top, 0] > 1.3 and sol.scales[top, 2] < 0.8
    assert (sol.scales >= 0).all()
    # the edited original is the original times the group scale, pixel by pixel
    env.scales = sol.scales
    ed = env.edited_original()
    assert np.allclose(ed, env.original * sol.scales[env.labels], rtol=1e-6)
    assert np.allclose(ed[env.labels == top], env.original[env.labels == top] * sol.scales[top], rtol=1e-6)


def test_cli_import_then_solve(envfile, tmp_path, capsys, shared_scene):
    from ibrush import strokes as S

    d, img = envfile
    ses = tmp_path / "ses"
    assert main(["import-env", str(d / "env.exr"), "--mask", str(d / "mask.png"), "--scene", "sphere",
                 "--out", str(ses), "--count", "162", "--fit-height", "32"]) == 0
    env = load_environment(ses)
    assert env.n_groups == 2 and env.original.shape == img.shape
    sc = shared_scene("sphere")
    v = int(np.argmax(sc.vertices[:, 2]))
    import json

    S.save_strokes(tmp_path / "s.json", [S.from_vertices(sc, [v], [0.3, 0.2, 0.1], id="a")], sc)
    out = tmp_path / "out"
    assert main(["solve", str(ses), str(tmp_path / "s.json"), "--out", str(out), "--quiet"]) == 0
    edited = read_hdr_image(out / "env.exr")
    assert edited.shape == img.shape  # the original resolution
    env.scales = np.asarray(json.loads((out / "report.json").read_text())["scales"])
    assert np.allclose(edited, env.edited_original(), rtol=1e-5, atol=1e-6)
    # the SRBF approximation with the solved scales, as the PRT engine renders it
    srbf_map = read_hdr_image(out / "env_srbf.exr")
    assert np.allclose(srbf_map, env.lighting().to_latlong(srbf_map.shape[0]), rtol=1e-4, atol=1e-5)
    # the Mitsuba export uses the edited original
    mit = read_hdr_image(out / "mitsuba" / "env.exr")
    assert np.allclose(mit, edited, rtol=1e-5, atol=1e-6)
    rep = json.loads((out / "report.json").read_text())
    assert rep["groups"] == 2 and rep["strokes"][0]["relative"] < 0.05
    assert (out / "mitsuba" / "scene.xml").exists()


@pytest.mark.parametrize("kind", ["not 2:1", "nan", "negative", "unreadable", "mask aspect", "mask labels"])
def test_bad_input_exits_2_and_writes_nothing(kind, envfile, tmp_path, capsys):
    d, img = envfile
    m, mask = d / "env.exr", None
    if kind == "not 2:1":
        m = tmp_path / "sq.exr"
        write_exr(m, np.ones((32, 32, 3), np.float32))
    elif kind in ("nan", "negative"):
        bad = img.copy()
        if kind == "nan":
            bad[3, 4] = np.nan
        else:                     # half the rows negated: signed data, not compression ringing
            bad[::2] *= -1.0
        m = tmp_path / "bad.exr"
        write_exr(m, bad)
    elif kind == "unreadable":
        m = tmp_path / "x.exr"
        m.write_bytes(b"not an exr")
    elif kind == "mask aspect":
        mask = tmp_path / "m.png"
        Image.fromarray(np.zeros((32, 32, 3), np.uint8)).save(mask)
    else:
        mask = tmp_path / "m.png"
        Image.fromarray(np.random.default_rng(0).integers(0, 255, (32, 64, 3), dtype=np.uint8)).save(mask)
    out = tmp_path / "ses"
    args = ["import-env", str(m), "--scene", "sphere", "--out", str(out), "--count", "162"]
    if mask:
        args += ["--mask", str(mask)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and not out.exists()
    words = {"not 2:1": "2:1", "nan": "NaN", "negative": "negative", "unreadable": "readable",
             "mask aspect": "2:1", "mask labels": "distinct"}[kind]
    assert words in err


def test_solve_on_a_session_without_environment_is_an_error(tmp_path, capsys, shared_scene):
    from ibrush.session.model import Session

    sc = shared_scene("sphere")
    Session(sc, scene_ref="sphere").save(tmp_path / "ses")
    (tmp_path / "s.json").write_text("{}")
    assert main(["solve", str(tmp_path / "ses"), str(tmp_path / "s.json"), "--out", str(tmp_path / "o")]) == 2
    assert "import-env" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_resample_filters_in_bands_to_the_bit_and_stops_at_a_checkpoint(monkeypatch):
    """:func:`ibrush.lighting.envmap.resample` runs skimage's anti-aliasing prefilter in bands (a
    checkpoint between them): the same map as ``resize(anti_aliasing=True)`` to the bit, for bands of
    a few lines and heights that do not divide; past a deadline it raises before the first band."""
    from skimage.transform import resize

    from ibrush.core.cancel import Cancelled, deadline
    from ibrush.lighting import envmap

    monkeypatch.setattr(envmap, "RESAMPLE_BAND_PIXELS", 1000)
    rng = np.random.default_rng(1)
    for H, h, dtype in ((200, 64, np.float32), (96, 17, np.float32), (64, 32, np.float32), (96, 17, np.float64),
                        (64, 32, np.float16)):
        img = (rng.random((H, 2 * H, 3)) * rng.random((H, 1, 1)) * 10).astype(dtype)
        want = resize(img, (h, 2 * h), order=1, anti_aliasing=True, preserve_range=True).astype(np.float32)
        assert np.array_equal(envmap.resample(img, h), want), (H, h)
    with deadline(0.0, "resampling"), pytest.raises(Cancelled, match="resampling took longer"):
        envmap.resample(img, 16)
