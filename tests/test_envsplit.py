"""Import splits a map into sharp lights (bright connected regions) and an SRBF remainder."""
import numpy as np
import pytest
from conftest import shared_file
from PIL import Image

from ibrush.cli import main
from ibrush.geometry import sphere
from ibrush.io.images import write_exr
from ibrush.lighting.envmap import import_image, load_environment, save_environment, split_sharp
from ibrush.solver.groups import solve_groups


def _map(h=64):
    """A smooth sky, a lamp across the seam and a small bright lamp, plus a faint smooth bump."""
    d = sphere.latlong_pixel_directions(h, 2 * h)
    img = (0.2 + 0.3 * np.clip(d[..., 1:2], 0, 1)) * np.array([0.6, 0.7, 1.0])
    img = img + 0.3 * np.exp(8 * (d @ np.array([0.0, 0.0, 1.0]) - 1))[..., None]
    img[10:16, -3:] = img[10:16, :4] = 40.0        # one lamp, both sides of the seam
    img[30:32, 50:52] = [300.0, 250.0, 200.0]       # a small hot lamp
    return img.astype(np.float32)


def _power(img):
    om = sphere.latlong_pixel_solid_angles(*img.shape[:2])
    return np.einsum("hwc,hw->c", np.asarray(img, np.float64), om)


def test_split_finds_the_lamps_joins_the_seam_and_keeps_the_power():
    img = _map()
    lights, rem, info = split_sharp(img)
    assert len(lights) == 2 and len(info["regions"]) == 2
    assert sorted(x.kind for x in lights) == ["disc", "region"]
    seam = next(x for x in lights if x.kind == "region")
    cols = seam.pixels % 128
    assert cols.min() == 0 and cols.max() == 127          # one region across the seam
    # grown by one pixel: the 6 x 7 lamp -> 8 x 9
    assert seam.pixels.size == 8 * 9
    np.testing.assert_allclose(sum(x.power() for x in lights) + _power(rem), _power(img), rtol=1e-6)
    # the region's pixels are exact and zeroed in the remainder
    np.testing.assert_array_equal(seam.radiance, img.reshape(-1, 3)[seam.pixels])
    assert (rem.reshape(-1, 3)[seam.pixels] == 0).all()
    # the small hot lamp (2 x 2 pixels, grown by one) is a disc: its pixels' power, at their direction
    disc = next(x for x in lights if x.kind == "disc")
    om = sphere.latlong_pixel_solid_angles(64, 128)
    np.testing.assert_allclose(disc.power(), np.einsum("hwc,hw->c", img[29:33, 49:53].astype(np.float64),
                                                       om[29:33, 49:53]), rtol=1e-5)
    centre = sphere.latlong_pixel_directions(64, 128)[30:32, 50:52].reshape(-1, 3).mean(0)
    assert np.degrees(np.arccos(disc.direction @ centre / np.linalg.norm(centre))) < 1.0
    assert (rem[29:33, 49:53] == 0).all()
    assert 0.5 < info["sharp_power_share"] < 1.0
    # the smooth bump is not a lamp
    assert all(np.linalg.norm(x.direction - [0, 0, 1]) > 0.3 for x in lights)


def test_import_lighting_is_close_to_the_map_and_power_exact():
    img = _map()
    env, info = import_image(img, count=162, fit_height=32)
    L = env.lighting()
    assert len(L.sharp) == 2
    np.testing.assert_allclose(L.total_power(), _power(img), rtol=2e-3)
    env0, info0 = import_image(img, count=162, fit_height=32, split=False)
    assert info["map_rel_rmse_256"] < 0.5 * info0["map_rel_rmse_256"]


def test_mask_groups_cut_the_regions_and_scale_them(tmp_path, shared_engine):
    from ibrush.engine.pipeline import prt_radiance
    from ibrush import strokes as S

    img = _map()
    mask = np.zeros((64, 128, 3), np.uint8)
    mask[:, :64] = (255, 0, 0)
    mask[:, 64:] = (0, 0, 255)       # the seam lamp straddles both groups
    Image.fromarray(mask).save(tmp_path / "mask.png")
    env, _ = import_image(img, tmp_path / "mask.png", count=162, fit_height=32)
    assert len(env.sharp) == 3 and sorted(env.sharp_groups) in ([0, 0, 1], [0, 1, 1])
    env.scales[env.labels[0, 0]] = [2.0, 1.0, 0.5]
    L = env.lighting()
    edited = env.edited_original().reshape(-1, 3)
    for x, x0, g in zip(L.sharp, env.sharp, env.sharp_groups):
        if x.kind == "region":
            np.testing.assert_allclose(x.radiance, edited[x.pixels], rtol=1e-6)
        else:   # the hot lamp's disc is scaled with the group its centre falls in
            np.testing.assert_allclose(x.radiance, x0.radiance * env.scales[g], rtol=1e-6)
    # save / load keeps the sharp pieces and their groups
    save_environment(env, tmp_path / "s")
    back = load_environment(tmp_path / "s")
    assert back.sharp_groups == env.sharp_groups
    np.testing.assert_allclose(back.lighting().total_power(), L.total_power(), rtol=1e-6)
    # a grouped solve accounts for the sharp lights: what it reports is what the PRT view shows
    env.scales[:] = 1.0
    sc, eng = shared_engine("sphere")
    v = int(np.argmax(sc.vertices @ np.array([0.3, 0.4, 1.0])))
    shown, _ = prt_radiance(sc, env.lighting(), sc.camera.origin, engine=eng)
    target = shown[v] * np.array([1.5, 1.0, 0.8])
    sol = solve_groups(sc, env, [S.from_vertices(sc, [v], target, id="a")], engine=eng)
    env.scales = sol.scales
    after, _ = prt_radiance(sc, env.lighting(), sc.camera.origin, engine=eng)
    np.testing.assert_allclose(after[v], sol.residuals[0]["rendered"], rtol=1e-3)


def test_studio_small_03_keeps_its_two_softboxes(tmp_path, capsys):
    hdr = shared_file("envmaps", "studio_small_03_1k.hdr")
    from ibrush.lighting.envmap import load_envmap

    img = load_envmap(hdr)
    lights, _, info = split_sharp(img)
    assert len(lights) == 2
    assert 0.93 < info["sharp_power_share"] < 0.96 and 0.015 < info["sharp_pixel_share"] < 0.025
    assert main(["import-env", str(hdr), "--scene", "sphere", "--out", str(tmp_path / "s"), "--count", "162",
                 "--fit-height", "32"]) == 0
    out = capsys.readouterr().out
    assert "sharp lights: 2 region(s)" in out and "% of the power" in out
