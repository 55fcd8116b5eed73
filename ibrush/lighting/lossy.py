"""The loading rule for lat-long maps: what is refused, and what lossy-compression ringing is clamped.

Web viewers ship HDRIs as half-float DWAB EXR, which is lossy: it rings around bright lights, and
every such file holds some negative texels (0.001-12 % of the luminous power on eighteen Poly Haven
maps; Blender, Mitsuba and three.js open them). :func:`check_map` is the one rule, used by
``ibrush import-env``, ``ibrush validate``, the web app's upload and the API:

* **refused** (:class:`~ibrush.core.errors.IbrushError`): not ``(H, W, 3)``; ``W != 2 H``; ``H < 4``;
  any NaN or infinite value (the message gives the count);
* **refused** when the negative texels carry more than :data:`REFUSE_SHARE` (10 %) of the luminous
  power: the map's own power is then uncertain by more than 2.5 x ibrush's 4 % accuracy target, so no
  comparison against it would mean anything (the largest share on the six maps of
  ``../shared/data/envmaps/web_*.exr`` is 6.4 %);
* **refused** when more than :data:`SCATTERED_SHARE` (1 %) is negative and less than
  :data:`MIN_NEAR_BRIGHT` (half) of it lies within :data:`NEAR_PIXELS` (8) pixels of a texel brighter
  than :data:`BRIGHT_FACTOR` (20) x the mean: that is not ringing (signed data, an offset, a wrong
  colour transform; on the real maps 74-100 % of it sits next to lights, signed noise scores 0 %);
* otherwise negative channel values are **clamped to 0** (what Mitsuba's and Blender's importance
  sampling effectively see) with one message naming the texels, the channel values and their share
  of the power, and, when the worst-hit light lost at least 5 % of its power to ringing around it,
  that light's share and damage (its power is uncertain by about that much). Below
  :data:`SILENT_SHARE` (0.1 %) the message is only logged (:attr:`LoadReport.shown` is False).

Shares are luminance x solid angle (Mitsuba's row-at-vertex pixel solid angles), relative to the
clamped map. The clamped map *is* "the original map" from then on: ibrush's fit and Mitsuba's
reference both see it.
"""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np

from ..core.errors import IbrushError
from ..core.tonemap import luminance
from ..geometry import sphere

#: refuse a map whose negative texels carry more than this share of its luminous power
REFUSE_SHARE = 0.10
#: below this share the clamp is only logged; at or above it the front ends show the warning
SILENT_SHARE = 0.001
#: refuse also when more than this share is negative and less than MIN_NEAR_BRIGHT of it is near lights
SCATTERED_SHARE = 0.01
MIN_NEAR_BRIGHT = 0.5
#: "near a light": within NEAR_PIXELS pixels of a texel brighter than BRIGHT_FACTOR x the mean luminance
NEAR_PIXELS = 8
BRIGHT_FACTOR = 20.0
#: a light's damage (negative power around it over its power) named in the message from this value on
DAMAGE_NAMED = 0.05
#: a bright neighbourhood counts as a light from this share of the power on
LIGHT_SHARE = 0.005

log = logging.getLogger("ibrush.lighting")


@dataclass
class LoadReport:
    """What :func:`check_map` found and did.

    ``negative_texels`` (texels with a negative channel), ``negative_values`` (negative channel
    values), ``negative_power_share`` (luminous power of the negative parts over the clamped map's,
    >= 0), ``near_bright_share`` (the share of that negative power within :data:`NEAR_PIXELS` of a
    bright texel), ``worst_light_damage`` / ``worst_light_share`` (over the bright neighbourhoods
    holding >= 0.5 % of the power: the largest ratio of negative power to the power there, and that
    neighbourhood's share of the power), ``action`` (``"ok"`` or ``"clamped"``), ``message`` (empty
    when nothing was done) and ``shown`` (whether front ends should show it as a warning).
    """

    negative_texels: int = 0
    negative_values: int = 0
    negative_power_share: float = 0.0
    near_bright_share: float = 1.0
    worst_light_damage: float = 0.0
    worst_light_share: float = 0.0
    action: str = "ok"
    message: str = ""
    shown: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


def check_shape(img, file=None) -> np.ndarray:
    """``img`` as float32 if it is an ``(H, 2H, 3)`` map with ``H >= 4`` and only finite values."""
    img = np.asarray(img, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise IbrushError(f"expected an RGB image, got shape {img.shape}", file=file)
    H, W = img.shape[:2]
    if W != 2 * H:
        raise IbrushError(f"a lat-long map must be 2:1 (width = 2 x height), this one is {W} x {H}", file=file)
    if H < 4:
        raise IbrushError(f"the map is too small ({W} x {H})", file=file)
    bad = ~np.isfinite(img)
    if bad.any():
        raise IbrushError(f"{int(bad.any(-1).sum())} texels of the map are NaN or infinite", file=file)
    return img


def _damage(bright, negY, posY, total) -> tuple[float, float]:
    """Worst ``(negative / positive power, positive share)`` over the connected bright neighbourhoods
    holding at least :data:`LIGHT_SHARE` of the power."""
    from scipy import ndimage

    lab, n = ndimage.label(bright, np.ones((3, 3), int))
    if n == 0:
        return 0.0, 0.0
    negp = np.bincount(lab.ravel(), negY.ravel(), n + 1)[1:]
    posp = np.bincount(lab.ravel(), posY.ravel(), n + 1)[1:]
    big = posp >= LIGHT_SHARE * total
    if not big.any():
        return 0.0, 0.0
    j = int(np.argmax(np.where(big, negp / np.maximum(posp, 1e-30), -1.0)))
    return float(negp[j] / posp[j]), float(posp[j] / total)


def check_map(img, file=None) -> tuple[np.ndarray, LoadReport]:
    """Apply the loading rule (module docstring) to a lat-long map: ``(clean (H, 2H, 3) float32,
    LoadReport)``; a refused map raises :class:`~ibrush.core.errors.IbrushError` (``file`` names it)."""
    from scipy import ndimage

    img = check_shape(img, file)
    rep = LoadReport()
    neg = img < 0
    if not neg.any():
        return img, rep
    H, W = img.shape[:2]
    om = sphere.latlong_pixel_solid_angles(H, W)
    clamped = np.maximum(img, 0.0)
    Yc = luminance(clamped.astype(np.float64))
    posY = Yc * om
    negY = -luminance(np.minimum(img, 0.0).astype(np.float64)) * om   # >= 0 per texel
    total = float(posY.sum())
    rep.negative_texels = int(neg.any(-1).sum())
    rep.negative_values = int(neg.sum())
    rep.negative_power_share = float(negY.sum() / total) if total > 0 else float("inf")
    what = f"{rep.negative_texels} texels ({rep.negative_values} channel values) of the map are negative"
    if total <= 0:
        raise IbrushError(f"{what} and the rest carries no light", file=file)
    mean = total / (4 * np.pi)
    bright = ndimage.binary_dilation(Yc > BRIGHT_FACTOR * mean, np.ones((3, 3), bool),
                                     iterations=NEAR_PIXELS)
    rep.near_bright_share = float(negY[bright].sum() / max(negY.sum(), 1e-300))
    share = rep.negative_power_share
    if share > REFUSE_SHARE:
        raise IbrushError(f"{what} and carry {share:.1%} of its luminous power (more than {REFUSE_SHARE:.0%}): "
                          "that is more than lossy-compression ringing; re-export the map without lossy "
                          "compression", file=file)
    if share > SCATTERED_SHARE and rep.near_bright_share < MIN_NEAR_BRIGHT:
        raise IbrushError(f"{what} ({share:.1%} of its luminous power) and only {rep.near_bright_share:.0%} of that "
                          f"lies next to bright lights: not compression ringing (signed data, an offset or a wrong "
                          "colour transform?)", file=file)
    rep.worst_light_damage, rep.worst_light_share = _damage(bright, negY, posY, total)
    rep.action = "clamped"
    rep.shown = share >= SILENT_SHARE
    rep.message = (f"{rep.negative_texels} texels ({rep.negative_values} channel values) were negative "
                   f"(lossy-compression ringing, {100 * share:.2g}% of the luminous power) and were set to 0"
                   + (f"; the light holding {rep.worst_light_share:.0%} of the power had {rep.worst_light_damage:.0%} "
                      "of its power in negative texels around it, so its power is uncertain by about that much"
                      if rep.worst_light_damage >= DAMAGE_NAMED else ""))
    log.info("%s: %s", file or "map", rep.message)
    return clamped, rep
