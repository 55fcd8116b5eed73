"""Lighting: a set of L-SRBFs ``L(w) = sum_j c_j G(w; xi_j, lam_j)`` plus sharp lights.

``centres (n, 3)`` unit world-space directions (+Y up), ``bandwidths (n,)``, ``coeffs (n, 3)``
linear RGB radiance scale (the env map's radiance at ``xi_j`` from lobe j alone). ``L(w)`` is
radiance *arriving from* direction ``w`` (the ``envmap`` convention).

``sharp`` is a list of :class:`ibrush.lighting.sharp.SharpLight` (sun discs, lamp regions at the map's
own resolution) added on top of the smooth lobe sum: ``L(w) = sum_j c_j G(w) + sum_s L_s(w)``.
The SRBF attributes and methods that only concern lobes (``n``, ``with_lobe``, ``coeffs``) keep
their meaning; ``copy``, ``rotated``, ``evaluate``, ``to_latlong`` and ``total_power`` include the
sharp lights. Lighting JSON version 2 adds ``"sharp": [...]``; version 1 files (no sharp lights)
still load.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.cache import atomic_write, memoize
from ..core.cancel import checkpoint
from ..core.errors import IbrushError, check_format, read_user_json
from ..core.store import cached_arrays, content_key
from ..geometry import sphere
from ..io.images import write_exr
from . import srbf
from .sharp import SUN_RADIUS, SharpLight  # noqa: F401  (re-exported)

FORMAT = "ibrush-lighting"
VERSION = 2
#: the lighting file versions this ibrush reads (1: lobes only; 2: lobes + sharp lights)
READS = (1, 2)


@dataclass
class Lighting:
    centres: np.ndarray
    bandwidths: np.ndarray
    coeffs: np.ndarray
    name: str = ""
    #: number of leading lobes that form the uniform base grid (the rest were added, e.g. by
    #: specular strokes); kept so that the base can be re-identified after rotations
    n_base: int = field(default=-1)
    #: sharp lights on top of the lobe sum (:class:`ibrush.lighting.sharp.SharpLight`)
    sharp: list = field(default_factory=list)

    def __post_init__(self):
        self.centres = np.asarray(self.centres, np.float64).reshape(-1, 3)
        self.centres = self.centres / np.linalg.norm(self.centres, axis=1, keepdims=True)
        self.bandwidths = np.broadcast_to(np.asarray(self.bandwidths, np.float64), (len(self.centres),)).copy()
        self.coeffs = np.asarray(self.coeffs, np.float64).reshape(len(self.centres), 3)
        if self.n_base < 0:
            self.n_base = len(self.centres)
        self.sharp = list(self.sharp or [])

    @property
    def n(self) -> int:
        return len(self.centres)

    @property
    def n_grid(self) -> int:
        """The lobes of the base grid a solver takes from this lighting: ``n_base`` when it is in
        ``1..n``, else all ``n`` lobes (a lighting built without a grid, or a count out of range)."""
        return self.n_base if 0 < self.n_base <= self.n else self.n

    @classmethod
    def uniform(cls, count: int = 162, value=(0.0, 0.0, 0.0), name="") -> "Lighting":
        c = sphere.icosphere_directions(count)
        return cls(c, srbf.lighting_bandwidth(count), np.tile(np.asarray(value, float), (count, 1)), name=name)

    def copy(self) -> "Lighting":
        return Lighting(self.centres.copy(), self.bandwidths.copy(), self.coeffs.copy(), self.name, self.n_base,
                        [s.copy() for s in self.sharp])

    def evaluate_smooth(self, directions) -> np.ndarray:
        """Radiance of the lobe sum alone (no sharp lights) from ``directions (m, 3)``: ``(m, 3)``."""
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        out = np.empty((len(d), 3))
        nz = np.any(self.coeffs != 0, axis=1)  # zero lobes add nothing (a grid with few lit lobes)
        c, b, x = self.centres[nz], self.bandwidths[nz], self.coeffs[nz]
        for s in range(0, len(d), 65536):
            checkpoint()  # a large map is stoppable (ibrush.core.cancel)
            out[s:s + 65536] = srbf.evaluate(d[s:s + 65536], c, b) @ x
        return out

    def evaluate(self, directions) -> np.ndarray:
        """Radiance arriving from ``directions (m, 3)``: ``(m, 3)`` float64 (lobes + sharp lights,
        the sharp lights point-sampled)."""
        out = self.evaluate_smooth(directions)
        if self.sharp:
            d = np.asarray(directions, np.float64).reshape(-1, 3)
            for s in self.sharp:
                out += s.evaluate(d)
        return out

    def rotated(self, R) -> "Lighting":
        """The environment rotated by the (3, 3) matrix ``R`` (centres ``xi -> R xi``, sharp lights too)."""
        return Lighting(self.centres @ np.asarray(R, float).T, self.bandwidths, self.coeffs, self.name, self.n_base,
                        [s.rotated(R) for s in self.sharp])

    def with_lobe(self, centre, bandwidth, coeff=(0.0, 0.0, 0.0)) -> "Lighting":
        return Lighting(np.vstack([self.centres, centre]), np.append(self.bandwidths, bandwidth),
                        np.vstack([self.coeffs, coeff]), self.name, self.n_base, [s.copy() for s in self.sharp])

    def with_sharp(self, light: SharpLight) -> "Lighting":
        """A copy with the sharp ``light`` appended."""
        L = self.copy()
        L.sharp.append(light.copy())
        return L

    def smooth(self) -> "Lighting":
        """A copy of the lobe sum alone (no sharp lights)."""
        L = self.copy()
        L.sharp = []
        return L

    def sharp_latlong(self, height: int = 256, width: int | None = None) -> np.ndarray:
        """The sharp lights alone splatted power-preservingly (:meth:`SharpLight.rasterize`) into a
        lat-long image ``(H, W, 3)`` float64."""
        width = 2 * height if width is None else width
        img = np.zeros((height * width, 3))
        for s in self.sharp:
            px, rad = s.rasterize(height, width)
            img[px] += rad
        return img.reshape(height, width, 3)

    def to_latlong(self, height: int = 256, width: int | None = None) -> np.ndarray:
        """The env map as a Mitsuba-convention lat-long image ``(H, W, 3)`` float32: the lobe sum
        sampled at the pixel centres plus the sharp lights splatted with their power preserved (a
        region at its own resolution is copied pixel for pixel)."""
        width = 2 * height if width is None else width
        d = sphere.latlong_pixel_directions(height, width).reshape(-1, 3)
        img = self.evaluate_smooth(d).reshape(height, width, 3)
        if self.sharp:
            img = img + self.sharp_latlong(height, width)
        return img.astype(np.float32)

    def smooth_power(self) -> np.ndarray:
        """``int L dw`` of the lobe sum alone, ``(3,)``."""
        return srbf.single_integral(self.bandwidths) @ self.coeffs

    def total_power(self) -> np.ndarray:
        """``int L dw`` per channel (radiance x steradian), ``(3,)``: lobes plus sharp lights."""
        p = self.smooth_power()
        for s in self.sharp:
            p = p + s.power()
        return p

    def write_exr(self, path, height: int = 256) -> None:
        write_exr(path, self.to_latlong(height))

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict:
        return {"format": FORMAT, "version": VERSION, "name": self.name, "n_base": self.n_base,
                "centres": self.centres.tolist(), "bandwidths": self.bandwidths.tolist(),
                "coeffs": self.coeffs.tolist(), "sharp": [s.to_dict() for s in self.sharp]}

    @classmethod
    def from_dict(cls, d: dict, file=None) -> "Lighting":
        check_format(d, FORMAT, READS, "lighting", file)
        try:
            c = np.asarray(d["centres"], float)
            b = np.asarray(d["bandwidths"], float)
            k = np.asarray(d["coeffs"], float)
        except (KeyError, ValueError, TypeError) as exc:
            raise IbrushError(f"missing or malformed arrays ({exc})", file=file, field="centres") from None
        if c.ndim != 2 or c.shape[1] != 3 or b.shape != (len(c),) or k.shape != (len(c), 3):
            raise IbrushError("centres (n,3), bandwidths (n,) and coeffs (n,3) must agree", file=file, field="coeffs")
        for name, arr in (("centres", c), ("bandwidths", b), ("coeffs", k)):
            if not np.isfinite(arr).all():
                raise IbrushError("contains NaN or infinite values", file=file, field=name)
        if (b <= 0).any():
            raise IbrushError("bandwidths must be positive", file=file, field="bandwidths")
        if (k < 0).any():
            raise IbrushError("coefficients must be non-negative", file=file, field="coeffs")
        if (np.linalg.norm(c, axis=1) < 1e-9).any():
            raise IbrushError("centres must be non-zero directions", file=file, field="centres")
        sharp = d.get("sharp", []) if d.get("version") != 1 else []
        if not isinstance(sharp, list):
            raise IbrushError("must be a list of sharp lights", file=file, field="sharp")
        lights = [SharpLight.from_dict(s, file, f"sharp[{i}]") for i, s in enumerate(sharp)]
        return cls(c, b, k, str(d.get("name", "")), int(d.get("n_base", len(c))), lights)

    def save(self, path) -> None:
        atomic_write(path, json.dumps(self.to_dict()))

    @classmethod
    def load(cls, path) -> "Lighting":
        return cls.from_dict(read_user_json(path, "lighting"), file=path)


# --------------------------------------------------------------------------- presets
#: the version of a lat-long fit in the content store (part of its key): bump when the fit changes
FIT_FORMAT = 1


def fit_latlong(img, count: int = 162, name: str = "", blur: float = 4.0) -> "Lighting":
    """Non-negative fit of ``count`` uniform L-SRBFs to a lat-long image ``(h, 2h, 3)``.

    A plain L2 fit of small bright sources (a studio's light panels) by wider non-negative lobes
    matches their peak and so over-estimates their power (a single lobe fitted to a point light
    carries twice its power; 1.7x on the Poly Haven studio map), and every rendering under the
    fit comes out too bright. So the fit is L2 between the *band-limited* map and lobe sum: both
    convolved with a normalised Gaussian kernel of bandwidth ``lam_b = blur * lam_L``. With the
    small-angle rule ``G(lam) * K(lam_b) = (lam'/lam) G(lam')``, ``lam' = lam lam_b / (lam + lam_b)``,
    the normal equations keep closed forms: ``M = a'^2 A(lam', lam')`` and
    ``b_j = a'' int env G(xi_j, lam'') dw`` (``lam''`` for the kernel applied twice), solved per
    channel with scipy's active-set NNLS on the Cholesky factor of ``M`` (+1e-9 relative ridge:
    the Gram matrix is nearly singular). The result is finally scaled per channel to the map's
    total power ``int env dw``. Measured on the studio map at 642 lobes: the cosine-weighted
    irradiance over 42 normals is within 7.4 % of the map's for every blur from 0.5 to none, while
    a smooth preset map is fitted to 0.5 % at blur 4 (5 % at 1, 20 % at 0.5): blur 4 is the default.
    """
    img = np.asarray(img, np.float64)
    key = content_key({"fit_latlong": FIT_FORMAT, "count": count, "blur": blur}, img)
    coeffs = cached_arrays("latlong-fit", key, lambda: {"coeffs": _fit_latlong(img, count, blur)})[0]["coeffs"]
    return Lighting(sphere.icosphere_directions(count), srbf.lighting_bandwidth(count), coeffs, name=name)


def _fit_latlong(img, count, blur) -> np.ndarray:
    """:func:`fit_latlong`'s coefficients ``(count, 3)`` (computed once per image on a machine: the content store)."""
    from scipy.linalg import cholesky, solve_triangular
    from scipy.optimize import nnls

    h, w = img.shape[:2]
    d = sphere.latlong_pixel_directions(h, w).reshape(-1, 3)
    wts = sphere.latlong_pixel_solid_angles(h, w).ravel()
    c = sphere.icosphere_directions(count)
    lam = srbf.lighting_bandwidth(count)
    lb = blur * lam
    l1 = lam * lb / (lam + lb)
    l2 = lam * (lb / 2) / (lam + lb / 2)
    b = np.zeros((count, 3))
    flat = img.reshape(-1, 3)
    for s in range(0, len(d), 8192):
        checkpoint()
        b += srbf.evaluate(d[s:s + 8192], c, l2).T @ (flat[s:s + 8192] * wts[s:s + 8192, None])
    b *= l2 / lam
    M = (l1 / lam) ** 2 * srbf.product_integral(c, l1, c, l1)
    M += 1e-9 * np.trace(M) / count * np.eye(count)
    C = cholesky(M)
    cols = []
    for k in range(3):   # a checkpoint before each channel's NNLS (no stopping point inside scipy's)
        checkpoint()
        cols.append(nnls(C, solve_triangular(C, b[:, k], trans="T"), maxiter=100 * count)[0])
    coeffs = np.stack(cols, 1)
    power = flat.T @ wts
    have = srbf.single_integral(lam) * coeffs.sum(0)
    coeffs *= np.where(have > 0, power / np.maximum(have, 1e-300), 0.0)
    return coeffs


def _from_function(fn, count=162, name="", lobes=()) -> Lighting:
    """The lobe sum that best matches ``fn(directions) -> (m, 3)`` (:func:`fit_latlong` on a
    64 x 128 grid); ``lobes`` are extra ``(direction, bandwidth, rgb)`` L-SRBFs added on top of the
    uniform grid (key lights sharper than the grid can hold)."""
    d = sphere.latlong_pixel_directions(64, 128).reshape(-1, 3)
    L = fit_latlong(fn(d).reshape(64, 128, 3), count, name)
    for axis, lam, rgb in lobes:
        a = np.asarray(axis, float)
        L = L.with_lobe(a / np.linalg.norm(a), lam, rgb)
    return L


def _lobe(d, axis, sharp):
    a = np.asarray(axis, float)
    a /= np.linalg.norm(a)
    return np.exp(sharp * (d @ a - 1.0))


def _warm_key_cool_fill(d):
    fill = _lobe(d, (-0.85, 0.25, 0.45), 6.0)[:, None] * np.array([0.25, 0.4, 0.75])
    rim = _lobe(d, (-0.2, 0.5, -1.0), 20.0)[:, None] * np.array([0.8, 0.8, 0.9])
    amb = np.array([0.02, 0.025, 0.035])
    return fill + rim + amb


_WARM_KEY = [((0.75, 0.6, 0.35), 30.0, (16.0, 11.5, 6.5))]


def _sky(d):
    up = np.clip(d[:, 1], 0, 1)[:, None]
    sky = np.array([0.25, 0.45, 0.9]) * (0.4 + 0.6 * up) * (d[:, 1:2] > -0.05)
    ground = np.array([0.12, 0.1, 0.08]) * (d[:, 1:2] <= -0.05)
    return sky + ground


_SUN = [((0.5, 0.7, 0.5), 60.0, (12.0, 10.5, 8.0))]


def _studio(d):
    top = _lobe(d, (0.0, 1.0, 0.2), 6.0)[:, None] * np.array([2.0, 2.0, 2.0])
    left = _lobe(d, (-1.0, 0.3, 0.6), 10.0)[:, None] * np.array([1.5, 1.4, 1.3])
    right = _lobe(d, (1.0, 0.2, 0.3), 10.0)[:, None] * np.array([0.6, 0.65, 0.7])
    return top + left + right + 0.03


def _constant(d):
    return np.ones((len(d), 3))


PRESETS = {
    "warm_key_cool_fill": (_warm_key_cool_fill, _WARM_KEY),
    "sky": (_sky, _SUN),
    "studio": (_studio, ()),
}


def preset(name: str, count: int = 162) -> Lighting:
    """A named lighting (a fresh copy; the fit is cached per name and count)."""
    return _preset(name, int(count)).copy()


@memoize(32)
def _preset(name: str, count: int) -> Lighting:
    """A named lighting on ``count`` uniform L-SRBFs. ``"constant"`` is exactly radiance 1.

    Names: ``warm_key_cool_fill`` (warm key light upper right, cool fill left, rim behind),
    ``sky`` (blue sky, small warm sun, dark ground), ``studio`` (soft top and side boxes),
    ``constant``.
    """
    if name == "constant":
        L = Lighting.uniform(count, name=name)
        # exactly constant up to the ripple of the lobe sum: scale by the mean of the sum
        d = sphere.icosphere_directions(2562)
        s = srbf.evaluate(d, L.centres, L.bandwidths).sum(1).mean()
        L.coeffs[:] = 1.0 / s
        return L
    if name not in PRESETS:
        raise IbrushError(f"unknown lighting preset '{name}' (presets: {', '.join(sorted(PRESETS) + ['constant'])})")
    fn, lobes = PRESETS[name]
    return _from_function(fn, count, name, lobes)


def preset_names() -> list[str]:
    return sorted(PRESETS) + ["constant"]


def load_lighting(spec, count: int = 162) -> Lighting:
    """A preset name or a saved lighting JSON path."""
    spec = str(spec)
    if spec in PRESETS or spec == "constant":
        return preset(spec, count)
    if spec.endswith(".json") or Path(spec).exists():
        return Lighting.load(spec)
    raise IbrushError(f"'{spec}' is neither a lighting preset ({', '.join(preset_names())}) nor a lighting file")
