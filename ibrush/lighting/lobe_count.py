"""How many L-SRBFs an imported map's smooth remainder needs (issue 21): the import tries 162, 642,
2,562 in turn and keeps the first whose fit meets a stated bound on a map-space proxy of the
lighting-alone error (Mitsuba under the approximation against Mitsuba under the original map).

The proxy (:func:`shading_error`) is what a render's shading sees of the fit's misfit, without a
render: the difference ``D = fit - remainder`` (the sharp lights are exact, so all of the lighting's
error is the smooth fit's) shaded at 642 uniform normals by two kernels over the sphere,

* diffuse: ``E(n) = int D(w) max(0, n.w) dw`` (irradiance);
* glossy: ``int D(w) exp(lam (n.w - 1)) dw`` with ``lam`` = :data:`GLOSSY_BANDWIDTH` (the GGX
  alpha 0.3 rough plastic's BRDF lobe, as a prefiltered map),

each as an RMS over the normals relative to the same kernel applied to the whole map (sharp lights
included); the proxy is the larger of the two. Both maps are area-resampled to
:data:`PROXY_HEIGHT` rows (the kernels are far wider than a pixel there). Units: ratios (1 = 100 %).
"""
from __future__ import annotations

import time

import numpy as np

from ..core.cache import memoize
from ..core.cancel import checkpoint
from ..geometry import sphere

#: the lobe counts the import chooses from (the uniform L-SRBF grids)
COUNTS = (162, 642, 2562)
#: the stated bound on the proxy: the first count whose fit is within it is kept (docs/accuracy.md,
#: "Every real HDRI": measured against the lighting-alone error on the real maps)
PROXY_BOUND = 0.01
#: glossy kernel bandwidth: the BRDF lobe of GGX alpha 0.3 rough plastic (docs/accuracy.md, issue 13)
GLOSSY_BANDWIDTH = 6.2
#: rows the proxy's maps are resampled to
PROXY_HEIGHT = 64
#: normals the proxy shades at (an icosphere grid)
PROXY_NORMALS = 642


def _kernels(height: int):
    """``(diffuse, glossy)`` kernels ``(normals, pixels)`` float32 at ``height x 2 height``, solid angles folded in."""
    d = sphere.latlong_pixel_directions(height, 2 * height).reshape(-1, 3)
    w = sphere.latlong_pixel_solid_angles(height, 2 * height).reshape(-1)
    c = sphere.icosphere_directions(PROXY_NORMALS) @ d.T
    return ((np.maximum(c, 0.0) * w).astype(np.float32),
            (np.exp(GLOSSY_BANDWIDTH * (c - 1.0)) * w).astype(np.float32))


@memoize(4)
def kernels(height: int = PROXY_HEIGHT):
    """:func:`_kernels`, cached (about 40 MB at 64 rows)."""
    return _kernels(height)


def shading_error(fit_img, remainder, full, height: int = PROXY_HEIGHT) -> dict:
    """The proxy of the module docstring for lat-long maps ``(h, 2h, 3)`` already at ``height`` rows:
    ``fit_img`` (the lobe sum), ``remainder`` (what it fits), ``full`` (the whole map; all ``(height,
    2 height, 3)``). Returns
    ``{"diffuse", "glossy", "proxy"}``, ratios."""
    out = {}
    diff = (np.asarray(fit_img, np.float64) - remainder).reshape(-1, 3).astype(np.float32)
    ref = np.asarray(full, np.float32).reshape(-1, 3)
    for name, K in zip(("diffuse", "glossy"), kernels(height)):
        num = np.linalg.norm(K @ diff)
        den = np.linalg.norm(K @ ref)
        out[name] = float(num / den) if den > 0 else 0.0
    out["proxy"] = max(out["diffuse"], out["glossy"])
    return out


def choose_count(fit, remainder, full, *, bound: float = PROXY_BOUND, counts=COUNTS, resample=None):
    """Fit ``remainder`` with each of ``counts`` lobes in turn (``fit(remainder, count) -> (Lighting,
    info)``) until the proxy against ``full`` is within ``bound``; the last count is kept when none is.
    ``resample(img, height)`` area-resamples a map (the caller's). Returns ``(lighting, info)``: the kept
    fit's info plus ``count_choice`` ``{"bound", "tried": [{"count", "proxy", "diffuse", "glossy",
    "seconds"}], "chosen", "met", "seconds"}``."""
    t0 = time.perf_counter()
    h = min(PROXY_HEIGHT, np.shape(remainder)[0])  # a smaller map is shaded at its own rows
    rem_s = resample(remainder, h)
    full_s = resample(full, h)
    tried = []
    for count in counts:
        checkpoint()
        L, info = fit(remainder, count)
        e = shading_error(L.to_latlong(h, 2 * h), rem_s, full_s, h)
        tried.append({"count": int(count), **e, "seconds": float(info["seconds"])})
        if e["proxy"] <= bound:
            break
    info["count_choice"] = {"bound": float(bound), "tried": tried, "chosen": int(tried[-1]["count"]),
                            "met": bool(tried[-1]["proxy"] <= bound), "seconds": time.perf_counter() - t0}
    return L, info


def choice_line(choice: dict) -> str:
    """One line: which count was chosen, why, and what it cost."""
    steps = ", ".join(f"{t['count']}: {100 * t['proxy']:.2f} %" for t in choice["tried"])
    verdict = "within" if choice["met"] else "none within"
    return (f"{choice['chosen']} L-SRBFs chosen ({verdict} the {100 * choice['bound']:.0f} % shading-error bound; "
            f"{steps}; {choice['seconds']:.1f} s)")
