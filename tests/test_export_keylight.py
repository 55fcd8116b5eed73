"""Issue 23: a session with a key light (a sun from ``POST .../lighting/keylight``) writes the sun into
every export, and each file read back holds it: the stroke file (``solver.fixed``), the lighting JSON (the
page's and ``ibrush solve SESSION``'s), the session zip, the Mitsuba zip and scene folder (a
``directional`` emitter: rendered, the lit stroke's ground is lit and the shadow stroke's is dark),
the Blender scene (a Sun light, read back by Blender) and the glTF export (the env map holds the
disc's power, the baked radiance is lit where the sun reaches)."""
from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import open_session, paint_at, serve_app  # noqa: E402

from ibrush.io import blender  # noqa: E402

SCENE = "builtin:statue"
SHADOW, LIT = (0.35, 0.0, -0.35), ((1.6, 0.0, 1.2), (-1.5, 0.0, 1.4))  # ground points (test_web_keylight)


def _same_sun(got, want):
    """``got`` (a SharpLight) is the disc ``want`` (the page's JSON dict), to float64 round-off."""
    assert got.kind == "disc" == want["kind"]
    np.testing.assert_allclose(got.direction, want["direction"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.radius, want["radius"], rtol=1e-12)
    np.testing.assert_allclose(got.radiance, want["radiance"], rtol=1e-12)


@pytest.fixture(scope="module")
def keyed(session_root, tmp_path_factory):
    """A statue session with a shadow stroke, two lit strokes and the key light found from them; its
    page downloads, and ``ibrush solve SESSION`` then ``ibrush export SOLVE_DIR`` (glTF, Mitsuba and,
    where bpy is installed, Blender) run on what it saved."""
    from ibrush.cli import main as cli_main

    tmp = tmp_path_factory.mktemp("keyexports")
    with serve_app(session_root, SCENE) as client:
        sid, st = open_session(client, SCENE)
        shadow = paint_at(client, sid, st, SHADOW, (0.05, 0.05, 0.05))
        lit = [paint_at(client, sid, st, p, (0.9, 0.85, 0.8)) for p in LIT]
        r = client.post(f"/api/sessions/{sid}/lighting/keylight", json={"lit": lit, "shadow": [shadow]})
        assert r.status_code == 200, r.text
        page = client.get(f"/api/sessions/{sid}/lighting").json()
        rows = {s["id"]: s for s in client.get(f"/api/sessions/{sid}").json()["strokes"]}
        files = {name: client.get(f"/api/sessions/{sid}/export/{name}") for name in
                 ("strokes.json", "mitsuba.zip", "session.zip")}
    for name, resp in files.items():
        assert resp.status_code == 200, (name, resp.text)
    assert len(page["sharp"]) == 1, page.get("sharp")
    solved, exported = tmp / "solved", tmp / "exported"
    assert cli_main(["solve", str(session_root / sid), "--out", str(solved), "--quiet", "--env-height", "16",
                     "--spp", "4"]) == 0
    formats = ["--gltf", "--mitsuba"] + (["--blender", "--samples", "4"] if blender.has_blender() else [])
    assert cli_main(["export", str(solved), "--out", str(exported), "--env-height", "64", *formats]) == 0
    return {"sun": page["sharp"][0], "page": page, "rows": rows, "shadow": shadow, "lit": lit,
            "files": {k: v.content for k, v in files.items()}, "folder": session_root / sid,
            "solved": solved, "exported": exported, "tmp": tmp}


def _unzip(data, dest):
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        z.extractall(dest)
    (top,) = [p for p in dest.iterdir() if p.is_dir()]
    return top


def test_the_stroke_file_carries_the_sun(keyed):
    from ibrush.session.model import Session
    from ibrush.strokes.files import strokes_from_dict

    scene = Session.load(keyed["folder"]).scene  # the page's scene (its mesh hash)
    strokes, meta = strokes_from_dict(json.loads(keyed["files"]["strokes.json"]), scene)
    assert len(strokes) == 3
    (sun,) = meta["solver"]["fixed"]
    _same_sun(sun, keyed["sun"])


def test_the_lighting_json_carries_the_sun(keyed):
    from ibrush.lighting.model import Lighting

    for L in (Lighting.from_dict(keyed["page"]), Lighting.load(keyed["solved"] / "lighting.json")):
        (sun,) = L.sharp
        _same_sun(sun, keyed["sun"])
    rep = json.loads((keyed["solved"] / "report.json").read_text())
    assert [x["kind"] for x in rep["sharp"]] == ["disc"]


def test_the_session_zip_carries_the_sun(keyed):
    from ibrush.session.model import Session

    ses = Session.load(_unzip(keyed["files"]["session.zip"], keyed["tmp"] / "session_zip"))
    (sun,) = ses.lighting.sharp
    _same_sun(sun, keyed["sun"])
    np.testing.assert_array_equal(ses.lighting.coeffs, np.array(keyed["page"]["coeffs"]))


def _mitsuba_ground(xml):
    """The exported Mitsuba scene at ``xml`` loaded as it is: its emitters, and the radiance of the
    ground at the shadow point (its pixel) and the lit points (the mean of 5 x 5 pixels around each: the
    ``direct`` integrator picks one of the two emitters per sample, so the sun reaches half the samples)
    seen from straight above (96 px, 64 spp)."""
    from ibrush.core.backend import mitsuba
    from ibrush.geometry.camera import Camera

    mi = mitsuba()
    scene = mi.load_file(str(xml), optimize=False)
    cam = Camera(origin=(0.0, 8.0, 0.0), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, -1.0), fov=40.0, resolution=(96, 96))
    img = np.array(mi.render(scene, sensor=mi.load_dict(cam.mitsuba_dict(spp=64)), spp=64, seed=1))[..., :3]
    col, row, _ = cam.project(np.array([SHADOW, *LIT]))
    r, c = row.astype(int), col.astype(int)
    ground = [img[r[0], c[0]]] + [img[i - 2:i + 3, j - 2:j + 3].mean((0, 1)) for i, j in zip(r[1:], c[1:])]
    suns = []
    for e in scene.emitters():
        p = mi.traverse(e)
        if "irradiance.value" in p.keys():  # a directional emitter: it shines along to_world's +Z
            M = np.array(p["to_world"].matrix).reshape(4, 4)
            suns.append((M[:3, 2], np.array(p["irradiance.value"]).ravel()))
    return suns, np.array(ground)


@pytest.mark.parametrize("where", ["mitsuba.zip", "ibrush export"])
def test_the_mitsuba_scene_carries_the_sun(keyed, where):
    from ibrush.lighting.model import Lighting, SharpLight

    if where == "mitsuba.zip":
        top = _unzip(keyed["files"]["mitsuba.zip"], keyed["tmp"] / "mitsuba_zip")
        (sun,) = Lighting.load(top / "lighting.json").sharp
        _same_sun(sun, keyed["sun"])
        xml = top / "scene.xml"
    else:
        xml = keyed["exported"] / "mitsuba" / "scene.xml"
    suns, ground = _mitsuba_ground(xml)
    want = SharpLight.from_dict(keyed["sun"])
    (got,) = suns
    np.testing.assert_allclose(got[0], -want.direction, atol=1e-6)  # shining away from the sun
    np.testing.assert_allclose(got[1], want.power(), rtol=1e-5)
    shadow, lit = ground[0].mean(), ground[1:].mean(1)
    # lit as the page shows the lit strokes (the sun alone lights them), and the shadow stroke dark
    page_lit = np.array([np.mean(keyed["rows"][k]["rendered"]) for k in keyed["lit"]])
    np.testing.assert_allclose(lit, page_lit, rtol=0.1)
    assert shadow < 0.01 * lit.min(), (shadow, lit)


def test_the_gltf_export_carries_the_sun(keyed):
    from ibrush.io import equirect, gltf
    from ibrush.io.images import read_hdr_image
    from ibrush.lighting.model import Lighting, SharpLight
    from ibrush.session.model import Session

    want = SharpLight.from_dict(keyed["sun"])
    L = Lighting.load(keyed["solved"] / "lighting.json")
    env = read_hdr_image(keyed["exported"] / "env.exr").astype(np.float64)
    d = equirect.standard_pixel_directions(env.shape[0]).reshape(-1, 3)
    om = equirect.standard_pixel_solid_angles(env.shape[0]).ravel()
    cap = d @ want.direction > np.cos(np.deg2rad(5.0))
    power = ((env.reshape(-1, 3)[cap] - L.evaluate_smooth(d[cap])) * om[cap, None]).sum(0)
    np.testing.assert_allclose(power, want.power(), rtol=1e-3)  # the disc's power, near the sun
    # the baked radiance: the lit strokes' ground as the page shows it, the shadow stroke's dark
    tree, rest = gltf._read_glb((keyed["exported"] / "model.glb").read_bytes())
    ses = Session.load(keyed["folder"])
    sc = ses.scene
    radiance = np.zeros((sc.n_vertices, 3))
    for mesh, part in zip(tree["meshes"], sc.parts):
        acc = tree["accessors"][mesh["primitives"][0]["attributes"]["_RADIANCE"]]
        view = tree["bufferViews"][acc["bufferView"]]
        start = 8 + view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        radiance[part.vertex_start:part.vertex_start + part.vertex_count] = np.frombuffer(
            rest[start:start + 12 * acc["count"]], "<f4").reshape(-1, 3)
    strokes = {s.id: s for s in ses.strokes}

    def mean_on(k):
        s = strokes[k]
        return float((radiance[s.vertex_ids].mean(1) * s.weights).sum() / s.weights.sum())

    lit = np.array([mean_on(k) for k in keyed["lit"]])
    np.testing.assert_allclose(lit, [np.mean(keyed["rows"][k]["rendered"]) for k in keyed["lit"]], rtol=0.05)
    assert mean_on(keyed["shadow"]) < 0.2 * lit.min()


@pytest.mark.skipif(not blender.has_blender(), reason="Blender's bpy is not installed (make blender)")
def test_the_blender_scene_carries_the_sun(keyed):
    from ibrush.io.equirect import to_blender
    from ibrush.lighting.model import SharpLight

    want = SharpLight.from_dict(keyed["sun"])
    got = blender.inspect_blend(keyed["exported"] / "scene.blend")
    (sun,) = got["lights"]
    assert sun["type"] == "SUN"
    np.testing.assert_allclose(sun["direction"], to_blender(want.direction), atol=1e-5)
    np.testing.assert_allclose(sun["angle"], 2 * want.radius, rtol=1e-5)
    peak = want.radiance.max()
    np.testing.assert_allclose(sun["energy"], peak * np.pi * np.sin(want.radius) ** 2, rtol=1e-5)
    np.testing.assert_allclose(sun["color"], want.radiance / peak, rtol=1e-5)
    assert len(got["world_images"]) == 1  # the rest of the lighting lights the world
    rep = json.loads((keyed["exported"] / "export.json").read_text())
    assert rep["blender"]["suns"] == 1
