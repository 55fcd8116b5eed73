"""The page against Mitsuba (issue 22): the 3-D view's linear frame read back from headless Chromium
(float, before the tone map: :meth:`Viewer.readLinear`, per-vertex radiance plus the shadow-mapped suns)
against Mitsuba's render of the scene the page exports (``/export/mitsuba.zip``) at the same camera
and resolution.

    python -m validation.page_mitsuba [--cases keylight,multiscale,glossy] [--long-side 256] [--spp 64]

Cases (each in its own ``ibrush serve`` and page):

* ``keylight``: the statue, six strokes on the ground (validation/keylight_screenshot.py) and the key
  light from them (``POST /lighting/keylight`` with the roles the page's button sends there: a sun,
  shadow-mapped in the page);
* ``multiscale``: the statue, 48 small lit / shadowed strokes on the ground (validation/solver_screenshot.py)
  solved with the *Solver* menu set to "multiscale" (fine lobes that cast the statue's shadow);
* ``glossy``: the gold teapot (rough conductor, GGX alpha 0.3) under ``web_esplanade.exr`` imported with
  *Env map…* (no stroke: the export carries the original map, so its fit error is in the figure).

The exported ``scene.xml`` is rendered as written except its film: ``width`` x ``height`` set to the
page camera's aspect at ``long_side`` pixels and ``pixel_format`` ``rgba`` (for the coverage), twice
with seeds 1 and 2 at ``spp``. Errors: relRMSE over the object pixels (alpha >= 0.999 in both images,
:func:`validation.metrics.object_mask`), all channels, linear, and noise-corrected by the two renders'
difference (:mod:`validation.reference`). Prints one JSON object per case (see :func:`measure`).
"""
from __future__ import annotations

import argparse
import base64
import io
import json
import tempfile
import time
import urllib.request
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np

from ibrush.core.backend import mitsuba
from ibrush.geometry.camera import Camera, to_request
from ibrush.io.mitsuba_scene import render
from ibrush.web.bench import served_page

from .keylight_screenshot import STROKES
from .metrics import noise_corrected, object_mask, rel_rmse
from .refimage import ReferenceImage
from .solver_screenshot import ground_points

ROOT = Path(__file__).resolve().parents[1]
ENVMAP = ROOT.parent / "shared" / "data" / "envmaps" / "web_esplanade.exr"
CASES = ("keylight", "multiscale", "glossy")
SCENE_OF = {"keylight": "statue", "multiscale": "statue", "glossy": "gold_teapot"}


def _post(url, body):
    req = urllib.request.Request(url, json.dumps(body).encode(), {"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=300) as r:
        return json.loads(r.read())


def _settle(pg, ms: int = 1500, timeout_ms: int = 300_000) -> None:
    """Wait until no radiance frame has arrived for ``ms`` (the server has caught up)."""
    pg.wait_for_function(f"performance.now() - window.ibrushStats.lastFrame > {ms}", timeout=timeout_ms)


def _paint(pg, api, strokes) -> None:
    """Paint ``[(point, srgb, radius)]`` through the API into the page's session at its camera."""
    cam = pg.evaluate("JSON.parse(JSON.stringify(window.ibrushApp.st.camera))")
    for p, c, r in strokes:
        _post(api + "/strokes", {"brush": "diffuse", "color": {"srgb": list(c)}, "radius": r,
                                 "points": [{"p": [float(x) for x in p]}], "camera": cam})
    pg.wait_for_function(f"window.ibrushApp.st.strokes.length === {len(strokes)}", timeout=120_000)


def setup(case: str, pg, api) -> None:
    """Bring the page's session to ``case``'s lighting (module docstring)."""
    if case == "keylight":
        _paint(pg, api, [(p, c, 14) for p, c in STROKES])
        ids = pg.evaluate("window.ibrushApp.st.strokes.map(s => s.id)")
        # what the page's button posts once the sixth stroke is marked as shadow (keylight_screenshot.py)
        _post(api + "/lighting/keylight", {"lit": ids[2:5], "shadow": ids[:2] + ids[5:], "radius_deg": 0.25,
                                           "fit_size": True})
    elif case == "multiscale":
        pts, shadow = ground_points()
        _paint(pg, api, [(p, (0.3, 0.3, 0.36) if s else (0.95, 0.85, 0.7), 5) for p, s in zip(pts, shadow)])
        pg.select_option("#solver", "multiscale")
        pg.wait_for_function("window.ibrushApp.st.solver === 'multiscale' && "
                             "(window.ibrushApp.st.undo || []).some(l => l.startsWith('solver multiscale'))",
                             timeout=300_000)
    elif case == "glossy":
        pg.set_input_files("#envmap-file", str(ENVMAP))
        pg.wait_for_function("window.ibrushApp.st.env", timeout=300_000)
        pg.wait_for_function("document.getElementById('env-busy').hidden", timeout=300_000)
    else:
        raise ValueError(f"unknown case {case!r} (one of {', '.join(CASES)})")
    _settle(pg)


def page_linear(pg, cam: Camera) -> np.ndarray:
    """The page's linear frame at ``cam``, ``(H, W, 4)`` float32 (RGB, coverage), row 0 at the top."""
    r = pg.evaluate("(c) => window.ibrushViewer.readLinear(c)", to_request(cam))
    px = np.frombuffer(base64.b64decode(r["rgba"]), "<f4").reshape(r["height"], r["width"], 4)
    return px.copy()


def exported_camera(folder: Path, long_side: int) -> Camera:
    return Camera.from_dict(json.loads((folder / "camera.json").read_text())).with_long_side(long_side)


def render_exported(folder: Path, cam: Camera, spp: int, seeds=(1, 2)) -> ReferenceImage:
    """The exported ``scene.xml`` rendered as written but its film (``cam``'s size, RGBA), twice."""
    mi = mitsuba()
    tree = ET.parse(folder / "scene.xml")
    film = tree.getroot().find(".//film")
    for el in film:
        if el.get("name") == "width":
            el.set("value", str(cam.width))
        elif el.get("name") == "height":
            el.set("value", str(cam.height))
        elif el.get("name") == "pixel_format":
            el.set("value", "rgba")
    path = folder / "scene_rgba.xml"
    tree.write(path)
    t0 = time.perf_counter()
    sc = mi.load_file(str(path))
    imgs = [render(sc, spp=spp, seed=int(s)) for s in seeds]
    mean = 0.5 * (imgs[0] + imgs[1])
    return ReferenceImage(mean[..., :3], np.clip(mean[..., 3], 0, 1), imgs, "direct", spp, tuple(seeds),
                          time.perf_counter() - t0)


def compare(page: np.ndarray, ref: ReferenceImage) -> dict:
    """relRMSE of the page's linear frame against the reference over the object pixels."""
    mask = object_mask(ref.alpha, page[..., 3])
    ref.measure_noise(mask)
    err = rel_rmse(page[..., :3], ref.rgb, mask)
    ratio = page[..., :3][mask].sum(0) / np.maximum(ref.rgb[mask].sum(0), 1e-30)
    return {"rel_rmse": err, "noise": ref.noise, "rel_rmse_corrected": noise_corrected(err, ref.noise),
            "object_pixels": int(mask.sum()), "mean_ratio_rgb": [float(x) for x in ratio]}


def measure(case: str, long_side: int = 256, spp: int = 64, save=None) -> dict:
    """``case`` in the page and in Mitsuba: ``{"case", "scene", "resolution", "spp", "rel_rmse",
    "noise", "rel_rmse_corrected", "object_pixels", "mean_ratio_rgb" (page / Mitsuba, summed over the
    object), "shadow_mapped" (the viewer's shadow-mapped lights: [direction, angular radius]), "software_gl",
    "errors" (page errors), "seconds" {"page", "mitsuba"}}``; with ``save`` (a
    folder) the images as ``<case>.npz`` (``page`` (H, W, 4), ``mitsuba`` (H, W, 3), ``alpha``, ``renders``)."""
    t0 = time.perf_counter()
    with served_page(SCENE_OF[case], ready_timeout_ms=300_000) as (pg, url, errors):
        api = f"{url}/api/sessions/{pg.evaluate('window.ibrushApp.sid')}"
        setup(case, pg, api)
        with urllib.request.urlopen(api + "/export/mitsuba.zip", timeout=600) as r:
            data = r.read()
        with tempfile.TemporaryDirectory(prefix="ibrush-page-mitsuba-") as tmp:
            with zipfile.ZipFile(io.BytesIO(data)) as z:
                z.extractall(tmp)
            folder = next(Path(tmp).glob("*/scene.xml")).parent
            cam = exported_camera(folder, long_side)
            page = page_linear(pg, cam)
            software = pg.evaluate("window.ibrushViewer.software")
            suns = pg.evaluate("window.ibrushViewer.suns.map(s => [Array.from(s.dir), s.radius])")
            t_page = time.perf_counter() - t0
            ref = render_exported(folder, cam, spp)
    out = {"case": case, "scene": SCENE_OF[case], "resolution": list(cam.resolution), "spp": spp,
           **compare(page, ref), "shadow_mapped": suns, "software_gl": software, "errors": list(errors),
           "seconds": {"page": round(t_page, 1), "mitsuba": round(ref.seconds, 1)}}
    if save is not None:
        save = Path(save)
        save.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(save / f"{case}.npz", page=page, mitsuba=ref.rgb, alpha=ref.alpha,
                            renders=np.stack(ref.renders))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--long-side", type=int, default=256)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--save", default=None, help="a folder for the images of each case (<case>.npz)")
    a = ap.parse_args(argv)
    for case in a.cases.split(","):
        print(json.dumps(measure(case, a.long_side, a.spp, a.save)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
