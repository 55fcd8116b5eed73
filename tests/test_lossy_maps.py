"""Issue 21: lossy web maps load by one stated rule, and their sharp lights are found (a sun in its glow,
a night sky's lights), on the real maps of ../shared/data/envmaps and on synthetic ones."""
import numpy as np
import pytest
from conftest import shared_file

from ibrush.cli import main
from ibrush.core.errors import IbrushError
from ibrush.geometry import sphere
from ibrush.io.images import read_hdr_image
from ibrush.lighting.envmap import load_envmap_report, split_sharp
from ibrush.lighting.lossy import check_map

WEB = ("web_sunrise", "web_apartment", "web_night", "web_esplanade", "web_warehouse", "web_forest")


def _sky(h=64):
    """A smooth sky over a darker ground, (h, 2h, 3)."""
    d = sphere.latlong_pixel_directions(h, 2 * h)
    return ((0.3 + 0.7 * np.clip(d[..., 1:2], 0, 1)) * np.array([0.6, 0.7, 1.0])).astype(np.float32)


def _add_glow_and_sun(img, sun_dir, glow_peak=30.0, glow_lam=40.0, sun_px=100_000.0):
    """A bright glow around ``sun_dir`` and a one-pixel sun at its centre (a low sun in its glow)."""
    h, w = img.shape[:2]
    d = sphere.latlong_pixel_directions(h, w)
    img = img + glow_peak * np.exp(glow_lam * (d @ sun_dir - 1))[..., None].astype(np.float32)
    r, c = np.unravel_index(np.argmax(d @ sun_dir), (h, w))
    img[r, c] += sun_px
    return img.astype(np.float32), (r, c)


# --------------------------------------------------------------------------- the loading rule
@pytest.mark.parametrize("name", WEB)
def test_every_web_map_loads_with_one_message(name):
    img, rep = load_envmap_report(shared_file("envmaps", f"{name}.exr"))
    assert img.shape == (256, 512, 3) and (img >= 0).all() and np.isfinite(img).all()
    assert rep.action == "clamped" and rep.negative_texels > 0
    assert 0 < rep.negative_power_share < 0.10
    assert f"{rep.negative_texels} texels" in rep.message and "set to 0" in rep.message
    # the share is what the clamp added: the power of the negative parts over the clamped map's power
    raw = read_hdr_image(shared_file("envmaps", f"{name}.exr")).astype(np.float64)
    om = sphere.latlong_pixel_solid_angles(256, 512)
    Y = raw @ [0.2126, 0.7152, 0.0722]
    Yc = np.maximum(raw, 0) @ [0.2126, 0.7152, 0.0722]
    np.testing.assert_allclose(rep.negative_power_share, ((Yc - Y) * om).sum() / (Yc * om).sum(), rtol=1e-6)


def test_lossless_map_is_left_alone():
    img, rep = load_envmap_report(shared_file("envmaps", "studio_small_03_1k.hdr"))
    assert rep.action == "ok" and rep.message == "" and rep.negative_texels == 0


def test_ringing_next_to_a_light_is_clamped_and_named():
    img = _sky()
    img[20:23, 40:43] = 3000.0                      # a lamp
    img[19, 39:44] = img[23, 39:44] = -150.0        # rings around it: a few % of the power, > 5 % of the lamp's
    out, rep = check_map(img)
    assert (out >= 0).all() and (out[19, 40] == 0).all() and (out[21, 41] == 3000.0).all()
    assert rep.near_bright_share == 1.0 and rep.shown
    assert 0.01 < rep.negative_power_share < 0.10
    assert "10 texels (30 channel values)" in rep.message
    assert "the light holding" in rep.message      # the lamp lost >= 5 % of its power to ringing


def test_tiny_ringing_is_only_logged():
    img = _sky()
    img[5, 5, 2] = -1e-3
    out, rep = check_map(img)
    assert rep.action == "clamped" and not rep.shown and out[5, 5, 2] == 0


def test_too_much_negative_power_is_refused():
    img = _sky()
    img[20:23, 40:43] = 3000.0
    img[17:26, 37:46][img[17:26, 37:46] < 100] = -400.0   # more than 10 % of the power, next to the lamp
    with pytest.raises(IbrushError, match=r"negative and carry .*more than 10%"):
        check_map(img)


def test_scattered_negatives_are_not_ringing():
    img = _sky()
    rng = np.random.default_rng(0)
    img = img + rng.normal(0, 0.2, img.shape).astype(np.float32)   # signed noise: 1-10 % negative power
    with pytest.raises(IbrushError, match="not compression ringing") as e:
        check_map(img, file="noisy.exr")
    assert "noisy.exr" in str(e.value)


@pytest.mark.parametrize("bad,words", [((8, 8, 3), "2:1"), ((8, 16), "RGB"), ((2, 4, 3), "too small")])
def test_shape_rules(bad, words):
    with pytest.raises(IbrushError, match=words):
        check_map(np.ones(bad, np.float32))
    img = np.ones((8, 16, 3), np.float32)
    img[1, 2, 0] = np.inf
    with pytest.raises(IbrushError, match="NaN or infinite"):
        check_map(img)


# --------------------------------------------------------------------------- the detector
def test_low_sun_inside_its_glow_is_a_disc():
    sun = np.array([0.0, np.sin(np.radians(4.0)), np.cos(np.radians(4.0))])   # 4 degrees above the horizon
    img, (r, c) = _add_glow_and_sun(_sky(128), sun)
    lights, rem, info = split_sharp(img)
    discs = [x for x in lights if x.kind == "disc"]
    assert len(discs) == 1 and np.degrees(np.arccos(discs[0].direction @ sun)) < 1.0
    assert discs[0].radius < np.radians(1.5)
    assert any(x.kind == "region" for x in lights)  # the glow is kept too, as its own light
    # light + remainder = the map (discs keep their pixels' power)
    om = sphere.latlong_pixel_solid_angles(128, 256)
    total = np.einsum("hwc,hw->c", img.astype(np.float64), om)
    np.testing.assert_allclose(sum(x.power() for x in lights) + np.einsum("hwc,hw->c", rem.astype(np.float64), om),
                               total, rtol=1e-5)
    # the disc holds the sun's excess over its glow, not the glow
    sun_power = 100_000.0 * om[r, c] * np.ones(3)
    np.testing.assert_allclose(discs[0].power(), sun_power, rtol=0.1)


def test_smooth_sky_has_no_sharp_light():
    lights, rem, info = split_sharp(_sky())
    assert lights == [] and np.array_equal(rem, _sky())


def test_sunrise_keeps_its_sun_and_the_night_its_lights():
    img, _ = load_envmap_report(shared_file("envmaps", "web_sunrise.exr"))
    _, _, info = split_sharp(img)
    assert info["n_discs"] == 1 and info["n_regions"] >= 1
    disc = next(e for e in info["lights"] if e["kind"] == "disc")
    assert 0.05 < disc["power_share"] < 0.12 and disc["radius_deg"] < 1.5 and disc["direction"][1] > 0
    assert info["sharp_power_share"] > 0.5
    img, _ = load_envmap_report(shared_file("envmaps", "web_night.exr"))
    _, _, info = split_sharp(img)
    assert info["lights"] and info["sharp_power_share"] > 0.5


def test_split_does_not_depend_on_where_the_seam_is():
    img, _ = load_envmap_report(shared_file("envmaps", "web_sunrise.exr"))
    _, _, a = split_sharp(img)
    _, _, b = split_sharp(np.roll(img, img.shape[1] // 3, axis=1))
    assert (a["n_discs"], a["n_regions"]) == (b["n_discs"], b["n_regions"])
    assert abs(a["sharp_power_share"] - b["sharp_power_share"]) < 1e-3


def test_import_env_says_what_it_clamped_and_kept(tmp_path, capsys):
    assert main(["import-env", str(shared_file("envmaps", "web_sunrise.exr")), "--scene", "sphere",
                 "--out", str(tmp_path / "s"), "--count", "162", "--fit-height", "32"]) == 0
    cap = capsys.readouterr()
    assert "warning: 195 texels (220 channel values) were negative" in cap.err
    assert "1 region(s) and 1 disc(s)" in cap.out and "disc 2:" in cap.out and "radius 0.72 deg" in cap.out
    from ibrush.lighting.envmap import load_environment

    env = load_environment(tmp_path / "s")
    assert sorted(x.kind for x in env.sharp) == ["disc", "region"]
