"""Blender export: frame and equirectangular conventions (both ways), the material mapping, and
Cycles renders of the exported .blend against Mitsuba renders of the Mitsuba export.

The Cycles tests need Blender's Python module (``make blender`` / ``make test`` install it in
``.venv-blender``); where it is absent they skip and the export fails with one clear error."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ibrush.core.errors import IbrushError
from ibrush.geometry import sphere
from ibrush.geometry.camera import Camera
from conftest import scene_of
from ibrush.io import blender, equirect
from ibrush.lighting.model import Lighting, SharpLight

needs_bpy = pytest.mark.skipif(not blender.has_blender(), reason="Blender's bpy is not installed (make blender)")


# --------------------------------------------------------------------------- conventions, no Blender needed
def test_frame_conversion_both_ways():
    C = equirect.BLENDER_FROM_IBRUSH
    assert np.isclose(np.linalg.det(C), 1.0) and np.allclose(C @ C.T, np.eye(3))  # a rotation, not a mirror
    np.testing.assert_allclose(equirect.to_blender([0, 1, 0]), [0, 0, 1])    # ibrush up -> Blender up
    np.testing.assert_allclose(equirect.to_blender([0, 0, 1]), [0, -1, 0])   # ibrush front -> Blender -Y
    np.testing.assert_allclose(equirect.to_blender([1, 0, 0]), [1, 0, 0])
    d = np.random.default_rng(0).normal(size=(100, 3))
    np.testing.assert_allclose(equirect.from_blender(equirect.to_blender(d)), d, atol=1e-12)
    np.testing.assert_allclose(equirect.to_blender(equirect.from_blender(d)), d, atol=1e-12)


def test_equirect_mappings_both_ways():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u, v = equirect.blender_direction_to_uv(d)
    np.testing.assert_allclose(equirect.blender_uv_to_direction(u, v), d, atol=1e-12)
    u, v = equirect.direction_to_standard_uv(d)
    np.testing.assert_allclose(equirect.standard_uv_to_direction(u, v), d, atol=1e-12)
    # the standard image is three.js's: u = atan2(z, x) / 2pi + 0.5, v = acos(y) / pi from the top
    np.testing.assert_allclose(u, np.mod(np.arctan2(d[:, 2], d[:, 0]) / (2 * np.pi) + 0.5, 1), atol=1e-12)
    np.testing.assert_allclose(v, np.arccos(d[:, 1]) / np.pi, atol=1e-12)
    # ... and Mitsuba's map turned by a quarter: +X at the centre instead of +Z
    um, vm = sphere.direction_to_latlong(d)
    np.testing.assert_allclose(np.mod(u - um, 1.0), 0.25, atol=1e-9)
    np.testing.assert_allclose(v, vm, atol=1e-12)
    # Cycles' own formula for a Blender-frame direction (measured in test_world_and_camera_in_cycles)
    db = equirect.to_blender(d)
    ub, _ = equirect.blender_direction_to_uv(db)
    np.testing.assert_allclose(ub, np.mod((np.pi - np.arctan2(db[:, 1], db[:, 0])) / (2 * np.pi), 1), atol=1e-12)


def _one_side_lighting():
    """Dim ambient plus one bright lobe from the upper right front (+X): deliberately asymmetric."""
    return Lighting.uniform(162, (0.0008, 0.0008, 0.001)).with_lobe(np.array([1.0, 0.3, -0.1]), 25.0, (6.0, 4.5, 3.0))


def test_standard_latlong_is_the_lighting_at_blender_pixel_centres():
    L = _one_side_lighting()
    img = equirect.standard_latlong(L, 16)
    d = equirect.standard_pixel_directions(16)
    np.testing.assert_allclose(img, L.evaluate(d.reshape(-1, 3)).reshape(16, 32, 3), rtol=1e-5, atol=1e-6)
    assert np.isclose(equirect.standard_pixel_solid_angles(16).sum(), 4 * np.pi)


def test_sharp_lights_keep_their_power_in_the_standard_image():
    disc = SharpLight("disc", direction=(0.3, 0.8, -0.5), radius=math.radians(3), radiance=(50.0, 40.0, 30.0))
    L = Lighting.uniform(162).with_sharp(disc)  # zero lobes
    img = equirect.standard_latlong(L, 64).astype(np.float64)
    power = (img * equirect.standard_pixel_solid_angles(64)[..., None]).reshape(-1, 3).sum(0)
    np.testing.assert_allclose(power, disc.power(), rtol=1e-5)
    # the power lands around the disc's direction
    r, c = np.unravel_index(img[..., 0].argmax(), img.shape[:2])
    centre = equirect.standard_pixel_directions(64)[r, c]
    assert centre @ np.array(disc.direction) > math.cos(math.radians(5))


def test_material_mapping():
    p, notes = blender.principled_inputs({"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.2, 0.4, 0.6]}})
    assert p["Base Color"] == [0.2, 0.4, 0.6] and p["Specular IOR Level"] == 0.0 and p["Metallic"] == 0 and not notes
    p, notes = blender.principled_inputs({"type": "roughplastic", "distribution": "ggx", "alpha": 0.09,
                                          "int_ior": 1.5, "diffuse_reflectance": 0.3})
    assert p["Base Color"] == [0.3] * 3 and np.isclose(p["Roughness"], 0.3) and np.isclose(p["IOR"], 1.5 / 1.000277)
    assert not notes
    _, notes = blender.principled_inputs({"type": "roughplastic"})
    assert "Beckmann" in notes[0]
    p, _ = blender.principled_inputs({"type": "roughconductor", "material": "Au", "alpha": 0.25, "distribution": "ggx"})
    assert p["Metallic"] == 1.0 and np.isclose(p["Roughness"], 0.5)
    r, g, b = p["Base Color"]
    assert r > 0.9 and 0.6 < g < 0.9 and b < 0.5  # gold: red > green > blue at normal incidence
    p, _ = blender.principled_inputs({"type": "roughconductor"})  # Mitsuba's default: a 100 % reflector
    np.testing.assert_allclose(p["Base Color"], 1.0, atol=1e-6)
    p, _ = blender.principled_inputs({"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": 0.8}})
    assert p["Base Color"] == [0.8] * 3
    p, _ = blender.principled_inputs({"type": "principled", "base_color": [0.9, 0.1, 0.1], "roughness": 0.2,
                                      "metallic": 0.5, "specular": 0.5})
    assert p["Metallic"] == 0.5 and p["Roughness"] == 0.2 and np.isclose(p["IOR"], 1.5, atol=1e-3)
    p, notes = blender.principled_inputs({"type": "diffuse", "reflectance": {"type": "bitmap", "filename": "x.png"}})
    assert p["Base Color"] == [0.5] * 3 and "textured" in notes[0]
    p, notes = blender.principled_inputs({"type": "merl", "filename": "x.binary"})
    assert "no Principled equivalent" in notes[0]


def test_material_jobs_carry_mitsubas_own_numbers():
    """The layered jobs (ibrush/io/blender_materials.py): the plastic's view-side LUT is Mitsuba's diffuse
    albedo (its whole albedo minus its black-base albedo: an independent path to the same number, and the
    coating's loss at GGX alpha 0.3 that made Cycles +33 to +44 % too bright), its Cycles closures rebuild
    Mitsuba's light-side dependence, gold keeps Mitsuba's complex eta and k, and what the recipe does not
    model falls back to one Principled BSDF with a note."""
    from ibrush.io import blender_materials as bm
    from ibrush.materials.albedo import diffuse_kernel, directional_albedo

    plastic = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3,
               "diffuse_reflectance": {"type": "rgb", "value": [0.12, 0.25, 0.6]}}
    job, notes = blender.material_job(plastic)
    assert job["kind"] == "layered" and not notes
    (lobe,) = job["specular"]
    assert lobe["fresnel"] == "PRINCIPLED_DIELECTRIC" and np.isclose(lobe["roughness"], math.sqrt(0.3))
    lut = np.array(job["diffuse"]["lut"])
    assert lut.shape == (bm.LUT_SIZE, 3)
    mus = np.array([0.25, 0.5, 1.0])
    white = dict(plastic, diffuse_reflectance={"type": "rgb", "value": [1.0, 1.0, 1.0]})
    black = dict(plastic, diffuse_reflectance={"type": "rgb", "value": [0.0, 0.0, 0.0]})
    want = directional_albedo(white, mus) - directional_albedo(black, mus)
    got = np.array([np.interp(m, np.linspace(0, 1, bm.LUT_SIZE), lut[:, 0]) for m in mus])
    np.testing.assert_allclose(got, want[:, 0], rtol=0.01)
    assert 0.6 < lut[-1, 0] < 0.72 and lut[8, 0] < lut[-1, 0]  # Mitsuba's coating loses a third, more at grazing
    # the light side: c Lambert + Toon lobes against Mitsuba's kernel, cosine-weighted mean 1 on both sides
    light = job["diffuse"]["light"]
    mu, K = diffuse_kernel(white)
    th = np.arccos(mu)
    g = light["lambert"] * mu / np.pi + sum(bm._toon_eval(a, b, c, th) for a, b, c in light["toon"])
    p_cycles = g / (mu / np.pi)
    p_mitsuba = K[len(mu) // 2] / (2 * np.mean(K[len(mu) // 2] * mu))
    keep = th < math.radians(75)
    np.testing.assert_allclose(p_cycles[keep] / (2 * np.mean(p_cycles * mu)), p_mitsuba[keep], rtol=0.01)
    # gold: Mitsuba's RGB eta, k (blue rises earlier than a Schlick curve from F0 would)
    job, _ = blender.material_job({"type": "roughconductor", "material": "Au", "alpha": 0.3, "distribution": "ggx"})
    (lobe,) = job["specular"]
    assert lobe["fresnel"] == "PHYSICAL_CONDUCTOR" and job["diffuse"] is None
    np.testing.assert_allclose([lobe["ior"][2], lobe["extinction"][2]], [1.44, 1.60], atol=0.05)
    job, _ = blender.material_job({"type": "roughconductor", "alpha": 0.1})  # material none: a 100 % reflector
    assert job["specular"][0]["fresnel"] == "NONE" and job["specular"][0]["distribution"] == "BECKMANN"
    # Beckmann plastic: a Glass lobe only for direct light, else GGX with a note
    beck = {"type": "roughplastic", "alpha": 0.2, "diffuse_reflectance": 0.4}
    job, notes = blender.material_job(beck, 0)
    assert job["specular"][0]["fresnel"] == "GLASS" and job["specular"][0]["distribution"] == "BECKMANN" and not notes
    job, notes = blender.material_job(beck, 3)
    assert job["specular"][0]["fresnel"] == "PRINCIPLED_DIELECTRIC" and "Beckmann" in notes[0]
    # principled: Disney's diffuse under (1 - metallic), a dielectric and an F82 metallic lobe
    job, notes = blender.material_job({"type": "principled", "base_color": [0.9, 0.6, 0.3], "roughness": 0.3,
                                       "metallic": 0.5})
    assert [lb["fresnel"] for lb in job["specular"]] == ["PRINCIPLED_DIELECTRIC", "F82"] and not notes
    np.testing.assert_allclose(job["diffuse"]["color"], [0.45, 0.3, 0.15])
    # principled: Disney's retro-reflection depends on l.v, which no view LUT x light profile carries, so an
    # Oren-Nayar closure (Cycles' one diffuse closure that depends on l.v) takes part of the diffuse term;
    # the azimuth-resolved kernel is fitted better and the two parts keep Mitsuba's albedo at every view
    pr = {"type": "principled", "base_color": {"type": "rgb", "value": [0.2, 0.4, 0.7]}, "roughness": 0.4}
    d = blender.material_job(pr)[0]["diffuse"]
    on = d["oren_nayar"]
    assert on["roughness"] in bm.RETRO_SIGMAS and np.shape(on["lut"]) == (bm.LUT_SIZE, 3)
    white = dict(pr, base_color={"type": "rgb", "value": [1.0, 1.0, 1.0]})
    split = bm.retro_split(white)
    assert split["error"] < 0.75 * split["error_separable"]
    want = (directional_albedo(white, mus) - directional_albedo(dict(pr, base_color={"type": "rgb", "value": [0.0] * 3}),
                                                                mus))[:, 0]
    stops = np.linspace(0, 1, bm.LUT_SIZE)
    got = [np.interp(m, stops, np.array(d["lut"])[:, 0]) + np.interp(m, stops, np.array(on["lut"])[:, 0])
           * bm._oren_nayar_albedo(on["roughness"], [m])[0] for m in mus]
    np.testing.assert_allclose(got, want, rtol=0.01)
    job, notes = blender.material_job({"type": "principled", "base_color": [0.9, 0.6, 0.3], "clearcoat": 0.5})
    assert job["kind"] == "principled" and job["Coat Weight"] == 0.5 and "clearcoat" in notes[0]
    job, notes = blender.material_job({"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": 0.8}})
    assert job == {"kind": "layered", "diffuse": {"color": [0.8] * 3}, "specular": []} and not notes


def test_camera_matrix():
    cam = Camera(origin=(1.0, 2.0, 3.0), target=(0.0, 0.5, 0.0), fov=30, resolution=(40, 30))
    job = blender.camera_job(cam)
    M = np.array(job["matrix_world"])
    fwd = np.array(cam.target) - np.array(cam.origin)
    np.testing.assert_allclose(-M[:3, 2], equirect.to_blender(fwd / np.linalg.norm(fwd)), atol=1e-12)
    np.testing.assert_allclose(M[:3, 3], equirect.to_blender(cam.origin))
    assert np.isclose(np.linalg.det(M[:3, :3]), 1.0) and M[2, 1] > 0  # right-handed, camera up points up
    assert job["sensor_fit"] == "HORIZONTAL" and np.isclose(job["angle"], math.radians(30))


def test_missing_bpy_is_one_clear_error(monkeypatch, tmp_path):
    monkeypatch.delenv(blender.ENV_VAR, raising=False)
    monkeypatch.setattr(blender, "REPO_VENV", tmp_path / "nothing" / "python")
    monkeypatch.setattr(blender.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(IbrushError, match=r"make blender") as e:
        blender.export_blend(scene_of("builtin:sphere"), _one_side_lighting(), tmp_path / "x.blend")
    assert "bpy 4.5" in str(e.value)
    assert not list(tmp_path.glob("*.blend")) and not list(tmp_path.glob(".x.blend*"))
    monkeypatch.setenv(blender.ENV_VAR, str(tmp_path / "no-python"))
    with pytest.raises(IbrushError, match="does not exist"):
        blender.blender_python()


# --------------------------------------------------------------------------- Cycles
def _sphere_scene(res=64):
    return scene_of("builtin:sphere").with_camera(Camera(origin=(0.0, 0.4, 4.2), target=(0.0, 0.0, 0.0), fov=34, resolution=(res, res)))


def _mitsuba_render(sc, L, tmp_path, spp=256):
    from ibrush.core.backend import mitsuba
    from ibrush.io.mitsuba_scene import export_folder

    mi = mitsuba()
    xml = export_folder(sc, L, tmp_path / "mitsuba", env_height=256, spp=spp)
    rgb = np.array(mi.render(mi.load_file(str(xml)), spp=spp), np.float32)
    return np.concatenate([rgb, _coverage(sc)[..., None]], 2)


def _coverage(sc):
    """1 where the ray through a pixel centre hits the mesh (ibrush's camera model and ray caster)."""
    from ibrush.geometry.raycast import first_hits

    cam = sc.camera
    cols, rows = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    o, d = cam.pixel_rays(cols.ravel(), rows.ravel())
    t, _ = first_hits(sc, o, d)
    return np.isfinite(t).reshape(cam.height, cam.width).astype(np.float32)


@needs_bpy
@pytest.mark.slow
def test_world_and_camera_in_cycles(tmp_path):
    """The world seen through the exported camera, looking away from the model in two directions,
    is the lighting at each pixel's ray direction (from ibrush's own camera model): orientation
    and camera conversion checked end to end in Cycles."""
    L = (Lighting.uniform(162, (0.002, 0.002, 0.002)).with_lobe(np.array([1.0, 0.2, 0.1]), 6.0, (3.0, 0.0, 0.0))
         .with_lobe(np.array([0.1, 1.0, 0.2]), 6.0, (0.0, 3.0, 0.0))
         .with_lobe(np.array([0.2, 0.1, 1.0]), 6.0, (0.0, 0.0, 3.0)))
    sc = scene_of("builtin:sphere")
    for name, cam in {"x": Camera(origin=(5.0, 0.0, 0.0), target=(6.0, 0.3, 0.6), fov=80, resolution=(24, 16)),
                      "up": Camera(origin=(0.0, 5.0, 0.0), target=(0.2, 6.0, 0.3), up=(0.0, 0.0, -1.0), fov=80,
                                   fov_axis="y", resolution=(16, 24))}.items():
        blender.export_blend(sc.with_camera(cam), L, tmp_path / f"{name}.blend", env_height=256)
        img = blender.render_blend(tmp_path / f"{name}.blend", samples=4, transparent=False)
        assert img.shape == (cam.height, cam.width, 4)
        cols, rows = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
        _, d = cam.pixel_rays(cols.ravel(), rows.ravel())
        want = L.evaluate(d).reshape(cam.height, cam.width, 3)
        err = np.abs(img[..., :3] - want).max() / want.max()
        assert err < 0.03, (name, err)


@needs_bpy
@pytest.mark.slow
def test_cycles_matches_mitsuba_under_a_one_sided_light(tmp_path):
    """The issue's check: the .blend rendered with Cycles (CPU, low spp) against Mitsuba's render of
    the Mitsuba export, one bright lobe from one side: the same side lit, mean colour within 5 %."""
    sc = _sphere_scene()
    L = _one_side_lighting()
    info = blender.export_blend(sc, L, tmp_path / "s.blend", env_height=256)
    assert info["notes"] == []
    cy = blender.render_blend(tmp_path / "s.blend", samples=32)
    mi = _mitsuba_render(sc, L, tmp_path)
    mask_c, mask_m = cy[..., 3] > 0.5, mi[..., 3] > 0.5
    assert (mask_c & mask_m).sum() / (mask_c | mask_m).sum() > 0.97  # same silhouette: same camera
    m = (cy[..., 3] > 0.999) & mask_m  # pixels fully on the object
    mean_c, mean_m = cy[m, :3].mean(0), mi[m, :3].mean(0)
    np.testing.assert_allclose(mean_c, mean_m, rtol=0.05)
    lum_c, lum_m = cy[..., :3].mean(2), mi[..., :3].mean(2)
    half = sc.camera.width // 2
    side_c = lum_c[:, half:][m[:, half:]].mean() / lum_c[:, :half][m[:, :half]].mean()
    side_m = lum_m[:, half:][m[:, half:]].mean() / lum_m[:, :half][m[:, :half]].mean()
    assert side_m > 2.0  # the lobe lights the right half: the lighting is one-sided
    assert abs(side_c / side_m - 1) < 0.05
    # brightest spot at the same place
    rc = np.unravel_index(np.where(m, lum_c, 0).argmax(), m.shape)
    rm = np.unravel_index(np.where(m, lum_m, 0).argmax(), m.shape)
    assert np.hypot(rc[0] - rm[0], rc[1] - rm[1]) < 0.12 * sc.camera.width


@needs_bpy
@pytest.mark.slow
@pytest.mark.parametrize("bsdf", [
    {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3,
     "diffuse_reflectance": {"type": "rgb", "value": [0.12, 0.25, 0.6]}},
    {"type": "principled", "base_color": {"type": "rgb", "value": [0.2, 0.4, 0.7]}, "roughness": 0.4},
    {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3, "material": "Au"},
], ids=["roughplastic", "principled", "roughconductor"])
def test_cycles_materials_match_mitsuba_within_3_percent(tmp_path, bsdf):
    """Issue 22's target: rough plastic (GGX alpha 0.3, the teapot's: one Principled BSDF was +33 to
    +44 %), principled (-4 to -6 %) and gold (blue -3.8 % under this light) render in Cycles as in
    Mitsuba, mean object colour per channel within 3 %, under the one-sided lobe."""
    sc = _sphere_scene(48)
    sc.parts = [dataclasses.replace(p, bsdf=dict(bsdf)) for p in sc.parts]  # sc is a copy; its parts are shared
    L = _one_side_lighting()
    info = blender.export_blend(sc, L, tmp_path / "s.blend", env_height=256)
    assert info["notes"] == []
    cy = blender.render_blend(tmp_path / "s.blend", samples=32)
    mi = _mitsuba_render(sc, L, tmp_path, spp=128)
    m = (cy[..., 3] > 0.999) & (mi[..., 3] > 0.5)
    np.testing.assert_allclose(cy[m, :3].mean(0), mi[m, :3].mean(0), rtol=0.03)


@needs_bpy
@pytest.mark.slow
def test_sun_disc_becomes_a_sun_light_with_the_same_irradiance(tmp_path):
    sc = _sphere_scene(48)
    L = Lighting.uniform(162, (0.0004, 0.0004, 0.0004)).with_sharp(
        SharpLight("disc", direction=(-0.9, 0.3, 0.2), radius=math.radians(2.0), radiance=(900.0, 800.0, 700.0)))
    info = blender.export_blend(sc, L, tmp_path / "s.blend", env_height=256)
    assert info["suns"] == 1
    cy = blender.render_blend(tmp_path / "s.blend", samples=16)
    mi = _mitsuba_render(sc, L, tmp_path, spp=64)
    m = (cy[..., 3] > 0.999) & (mi[..., 3] > 0.5)
    np.testing.assert_allclose(cy[m, :3].mean(0), mi[m, :3].mean(0), rtol=0.05)
    half = sc.camera.width // 2
    lum = cy[..., :3].mean(2)
    assert lum[:, :half][m[:, :half]].mean() > 2 * lum[:, half:][m[:, half:]].mean()  # lit from the left (-X)
