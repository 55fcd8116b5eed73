"""Screenshot of a lamp region's cast shadow in the page (docs/img/web-lamp-shadow.png): ``ibrush serve
statue``, headless Chromium (Playwright), *Env map…* given a dim sky with one small rectangular lamp
(about 8 x 6 degrees, behind the statue on the left, 46 degrees up: a region light, wider than the
2 degrees a shadow map took before, so its shadow was per vertex, blocky on the coarse ground), then a
screenshot at the page's auto exposure.

    python -m validation.lamp_screenshot [--out docs/img/web-lamp-shadow.png]
"""
from __future__ import annotations

import argparse
import json
import tempfile
import urllib.request
from pathlib import Path

import numpy as np

from ibrush.io.images import write_exr
from ibrush.lighting.model import Lighting
from ibrush.web.bench import served_page

from .page_shadows import shadow_check

ROOT = Path(__file__).resolve().parents[1]


def lamp_map(path) -> Path:
    """A 64 x 128 lat-long EXR: a dim bluish sky over a dim ground and one 3 x 3-pixel lamp at rows
    14-16, columns 110-112 (toward (-0.7, 0.72, -0.7))."""
    img = np.zeros((64, 128, 3), np.float32)
    img[:32] = (0.02, 0.03, 0.05)
    img[32:] = (0.01, 0.01, 0.01)
    img[14:17, 110:113] = (300.0, 280.0, 240.0)
    write_exr(path, img)
    return Path(path)


def run(out) -> dict:
    """Import the lamp map, screenshot to ``out``; returns ``{"sharp": the lighting's sharp lights
    [kind, radius (deg)], "shadow_mapped": the viewer's [direction, radius (deg)], "shadow":
    :func:`validation.page_shadows.shadow_check`, "errors": page errors}``."""
    with tempfile.TemporaryDirectory() as d, served_page("statue", ready_timeout_ms=300_000) as (pg, url, errors):
        pg.set_input_files("#envmap-file", str(lamp_map(Path(d) / "lamp.exr")))
        pg.wait_for_function("window.ibrushApp.st.env", timeout=300_000)
        pg.wait_for_function("document.getElementById('env-busy').hidden", timeout=300_000)
        pg.wait_for_function("performance.now() - window.ibrushStats.lastFrame > 1500", timeout=300_000)
        pg.click("#auto-exposure")
        pg.wait_for_timeout(2000)
        pg.screenshot(path=str(out))
        sid = pg.evaluate("window.ibrushApp.sid")
        with urllib.request.urlopen(f"{url}/api/sessions/{sid}/lighting", timeout=60) as r:
            L = Lighting.from_dict(json.loads(r.read()))
        return {"sharp": [[x.kind, float(np.rad2deg(x.radius))] for x in L.sharp],
                "shadow_mapped": pg.evaluate("window.ibrushViewer.suns.map(s => [Array.from(s.dir), s.radius * 180 / Math.PI])"),
                "shadow": shadow_check(pg), "errors": list(errors)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "web-lamp-shadow.png"))
    a = ap.parse_args(argv)
    print(json.dumps(run(a.out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
