"""Validation with sharp lights: the generated sun + sky map, split env-map inputs, the blocked-light
mask of a sun, and the report's comparison with the original map."""
import numpy as np
import pytest

from ibrush.core.errors import IbrushError
from ibrush.core.tonemap import luminance
from ibrush.geometry import sphere
from ibrush.lighting.model import SUN_RADIUS, Lighting, SharpLight
from validation.sunsky import parse_spec, sun_direction, sunsky_latlong


def test_sunsky_map_has_its_sun_where_asked_and_most_of_the_power():
    img = sunsky_latlong(128, 40.0, 30.0)
    assert img.shape == (128, 256, 3) and np.isfinite(img).all() and (img >= 0).all()
    d = sphere.latlong_pixel_directions(128, 256)
    Y = luminance(img.astype(np.float64))
    om = sphere.latlong_pixel_solid_angles(128, 256)
    assert (Y[d[..., 1] < -0.01] == 0).all()  # no ground
    peak = d.reshape(-1, 3)[np.argmax(Y)]
    assert np.degrees(np.arccos(peak @ sun_direction(40.0, 30.0))) < 1.5
    share = (Y * om)[d @ sun_direction(40, 30) > np.cos(np.radians(2.0))].sum() / (Y * om).sum()
    assert 0.4 < share < 0.8
    assert parse_spec("sunsky") == (40.0, 30.0) and parse_spec("sunsky:25:90") == (25.0, 90.0)
    assert parse_spec("studio") is None
    with pytest.raises(IbrushError, match="elevation"):
        parse_spec("sunsky:95")


def test_envmap_inputs_split_the_sun_off():
    from validation.inputs import envmap_inputs

    img = sunsky_latlong(128)
    inp = envmap_inputs(img, 162, name="sky")
    assert inp.kind == "envmap" and len(inp.lighting.sharp) == 1
    assert inp.env_fit_error["split"]["sharp_power_share"] > 0.4
    om = sphere.latlong_pixel_solid_angles(128, 256)
    power = np.einsum("hwc,hw->c", img.astype(np.float64), om)
    np.testing.assert_allclose(inp.lighting.total_power(), power, rtol=0.03)
    plain = envmap_inputs(img, 162, split=False)
    assert plain.lighting.sharp == [] and "split" not in plain.env_fit_error


def test_envmap_inputs_choose_the_lobe_count_of_a_sky_black_below_the_horizon():
    """Without a count the validation input takes the import's rule: 162 lobes leak the sky's light below
    the horizon (the proxy over 1 %), so a finer grid is kept; a given count is used as it is."""
    from ibrush.lighting.lobe_count import PROXY_BOUND
    from validation.inputs import envmap_inputs, resolve

    img = sunsky_latlong(64)   # the same choice as at 512 rows (162: 4.4 %, 642: 0.6 %), a third of the time
    inp = envmap_inputs(img, name="sky")
    ch = inp.env_fit_error["count_choice"]
    assert ch["tried"][0]["count"] == 162 and ch["tried"][0]["proxy"] > PROXY_BOUND
    assert ch["met"] and ch["chosen"] > 162 and inp.lighting.n == ch["chosen"] == inp.env_fit_error["count"]
    assert len(inp.lighting.sharp) == 1
    assert "count_choice" not in envmap_inputs(img, 162).env_fit_error
    assert resolve(None, "studio", None).lighting.n == 162   # a preset keeps its default


def test_blocked_light_sees_the_shadow_of_a_sun(sphere_plane):
    from validation import metrics

    sc = sphere_plane
    import dataclasses

    cam = dataclasses.replace(sc.camera, resolution=(96, 96))
    geo = metrics.pixel_geometry(sc, cam)
    d = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
    L = Lighting.uniform(162, (1e-4, 1e-4, 1e-4)).with_sharp(SharpLight.disc(d, SUN_RADIUS, power=(3, 3, 3)))
    b = metrics.blocked_light(sc, L, geo)
    hit = geo.hit
    P = geo.points[hit]
    v = np.array([0, 1.5, 0.0]) - P
    t = v @ d
    in_shadow = (np.linalg.norm(v - t[:, None] * d, axis=1) < 0.45) & (t > 0) & (P[:, 1] < 0.01)
    assert in_shadow.sum() > 5
    assert (b[hit][in_shadow] > 0.9).all()
    assert np.nanmedian(b[hit][~in_shadow & (P[:, 1] < 0.01)]) < 0.1


def test_report_compares_with_the_original_map(tmp_path, sphere_plane):
    import dataclasses

    from validation.inputs import envmap_inputs
    from validation.report import evaluate, write_report

    sc = sphere_plane
    cam = dataclasses.replace(sc.camera, resolution=(40, 40))
    inp = envmap_inputs(sunsky_latlong(64, 40.0, 30.0), 162, name="sky")
    ev = evaluate(sc, inp.lighting, camera=cam, spp=32, vertex_spp=0, env_image=inp.env_image, env_spp=32)
    o = ev.summary["original_envmap"]
    for k in ("prt_vs_original", "prt_vs_original_noise_corrected", "rel_rmse_fit_vs_original",
              "rel_rmse_fit_vs_original_noise_corrected", "shadow_prt_vs_original", "shadow_ratio"):
        assert k in o, k
    assert o["shadow_ratio"]["shadow_pixels"] > 0
    paths = write_report(ev, tmp_path / "r")
    assert "PRT vs the reference under the original env map" in paths["markdown"].read_text()
    assert paths["compare"].stat().st_size > 1000


def test_study_lighting_cases(tmp_path):
    from validation import study

    cfg = study.configurations(("statue",), {}, ("sunsky",))
    assert cfg == [("statue", "lighting", "sunsky", dict(study.DEFAULTS))]
    assert study.configurations(("statue",), {"l_srbfs": [162, 642]})[0][1] == "default"
    rows = study.run(tmp_path, scenes=["sphere"], spp=4, vertex_spp=2, sweep={}, progress=False,
                     lightings=("sunsky",))
    assert [(r["parameter"], r["value"]) for r in rows] == [("lighting", "sunsky")]
    assert float(rows[0]["original_rel_rmse"]) > 0 and float(rows[0]["original_fit_rel_rmse"]) >= 0
    assert "Lighting cases" in (tmp_path / "results.md").read_text()
