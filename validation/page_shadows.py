"""The page's shadow maps on their own (``ibrush serve statue`` in headless Chromium, Playwright):
what each shadow-mapped sun darkens, and what a lighting change costs with and without them.

    python -m validation.page_shadows [--frames 3] [--rounds 5]

The suns are handed to the viewer directly (``viewer.setSuns``) with a unit unshadowed radiance on
every vertex facing them (``U = max(n . l, 0)``, ``I = 0``), so each one's shadow is the map's alone,
independent of the server's per-vertex visibility. Prints one JSON object (see :func:`run`).
"""
from __future__ import annotations

import argparse
import json

import imageio.v3 as iio
import numpy as np

from ibrush.web.bench import served_page

#: two suns (toward them, angular radius): a small one from the upper right, a wider one from the left
SUNS = (((0.45, 0.62, 0.55), 0.0047), ((-0.7, 0.55, 0.3), 0.026))

_SET_SUNS = """(suns) => {
  const v = window.ibrushViewer, n = v.normals, N = n.length / 3;
  v.setSuns(suns.map(([d, r]) => {
    const l = Math.hypot(...d), U = new Float32Array(3 * N);
    for (let i = 0; i < N; i++) {
      const c = Math.max((n[3 * i] * d[0] + n[3 * i + 1] * d[1] + n[3 * i + 2] * d[2]) / l, 0) * 0.6;
      U[3 * i] = c; U[3 * i + 1] = c; U[3 * i + 2] = c;
    }
    return { dir: d.map((x) => x / l), radius: r, U, I: new Float32Array(3 * N) };
  }));
  return v.nextFrame();
}"""

# a lighting change as the page makes it: a new radiance (and, with suns, their U and I) uploaded and
# drawn; gl.readPixels waits for the draw to finish. Milliseconds per change, median of `frames`.
_TIME_CHANGES = """async ([frames, moveSuns]) => {
  const v = window.ibrushViewer, gl = v.renderer.getContext(), px = new Uint8Array(4);
  const rad = Float32Array.from(v.radiance), suns = v.suns, out = [];
  for (let f = 0; f < frames; f++) {
    const t0 = performance.now();
    for (let i = 0; i < rad.length; i++) rad[i] *= (f % 2 ? 1.01 : 0.99);
    v.setRadiance(rad);
    if (suns.length) v.setSuns(suns.map((s) => ({ ...s, dir: moveSuns ? s.dir.map((x, i) => x + (i === 0 ? 1e-3 * (f + 1) : 0)) : s.dir })));
    await v.nextFrame();
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
    out.push(performance.now() - t0);
  }
  out.sort((a, b) => a - b);
  return out[Math.floor(out.length / 2)];
}"""


def _luma(pg) -> np.ndarray:
    rgb = iio.imread(pg.locator("#view3d").screenshot(), extension=".png")[..., :3].astype(np.float64)
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def _draw(pg, suns, bias=None) -> np.ndarray:
    v = "window.ibrushViewer"
    if bias is not None:
        pg.evaluate(f"{v}.uniforms.uShadowBias.value = {bias}")
    pg.evaluate(_SET_SUNS, [[list(d), r] for d, r in suns])
    pg.evaluate(f"{v}.nextFrame()")
    pg.wait_for_timeout(200)
    return _luma(pg)


#: the timed configurations: (name, suns, whether they move every change)
TIMED = (("per_vertex", (), False), ("one_sun", SUNS[:1], False), ("two_suns", SUNS, False),
         ("four_suns", SUNS * 2, False), ("four_suns_moving", SUNS * 2, True))


def run(frames: int = 3, rounds: int = 5, timings: bool = True) -> dict:
    """``{"cast": [per sun alone: fraction of the view it darkens by > 20 levels], "both": the fraction
    darkened by >= 3 levels with both suns on, "union": the fraction either darkens so alone, "acne": [per sun: fraction darkened by >= 3
    levels farther than 8 px from its cast shadow], "penumbra_px": [per sun: pixels darkened by 3-20
    levels over those darkened by > 20: the penumbra's share], "ms": {"per_vertex", "one_sun", "two_suns",
    "four_suns", "four_suns_moving"}: a lighting change, median ms (``frames`` per round, ``rounds``
    rounds interleaved; only with ``timings``), "ratio_to_per_vertex": the median over rounds of each one's ratio to the
    per-vertex draw of the same round, "software_gl", "errors"}``."""
    from scipy.ndimage import binary_dilation

    out: dict = {"cast": [], "acne": [], "penumbra_px": []}
    with served_page("statue", ready_timeout_ms=300_000) as (pg, _url, errors):
        bias = pg.evaluate("window.ibrushViewer.uniforms.uShadowBias.value")
        dark = []
        for s in SUNS:
            a = _draw(pg, [s])
            b = _draw(pg, [s], bias=1.0)   # nothing shadowed
            pg.evaluate(f"window.ibrushViewer.uniforms.uShadowBias.value = {bias}")
            d = b - a
            umbra = d > 20
            far = ~binary_dilation(umbra, iterations=8)
            out["cast"].append(float(umbra.mean()))
            out["acne"].append(float(((d >= 3) & far).mean()))
            out["penumbra_px"].append(float(((d >= 3) & (d <= 20)).sum() / max(umbra.sum(), 1)))
            dark.append(d >= 3)
        a = _draw(pg, list(SUNS))
        b = _draw(pg, list(SUNS), bias=1.0)
        pg.evaluate(f"window.ibrushViewer.uniforms.uShadowBias.value = {bias}")
        out["both"] = float(((b - a) >= 3).mean())
        out["union"] = float((dark[0] | dark[1]).mean())
        ms = {name: [] for name, _, _ in TIMED}
        for _ in range(rounds if timings else 0):   # interleaved: the machine's load drifts between configurations
            for name, suns, move in TIMED:
                pg.evaluate(_SET_SUNS, [[list(d), r] for d, r in suns])
                pg.evaluate(_TIME_CHANGES, [1, move])   # warm-up (and the maps of a new direction)
                ms[name].append(pg.evaluate(_TIME_CHANGES, [frames, move]))
        if timings:
            out["ratio_to_per_vertex"] = {k: float(np.median(np.array(v) / np.array(ms["per_vertex"])))
                                          for k, v in ms.items()}
            out["ms"] = {k: float(np.median(v)) for k, v in ms.items()}
        out["software_gl"] = pg.evaluate("window.ibrushViewer.software")
        out["errors"] = list(errors)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args(argv)
    print(json.dumps(run(a.frames, a.rounds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
