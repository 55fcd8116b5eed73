"""Importing a lat-long HDR environment map, fitting L-SRBFs to it, and editing it through a mask.

Fit (:func:`fit_lighting`): the map is area-resampled to ``fit_height x 2 fit_height`` (default
128 x 256), then the non-negative coefficients of ``count`` uniform L-SRBFs (on import 162, 642 or 2562,
chosen by :mod:`ibrush.lighting.lobe_count`) minimise the continuous
L2 error (:func:`ibrush.lighting.model.fit_latlong`: closed-form Gram matrix, active-set NNLS).

Mask (:func:`load_mask`): an image of the map's aspect whose flat colors (or integer labels) mark
regions; every L-SRBF joins the group its centre falls in. Editing from strokes then changes one
non-negative scale per group and RGB channel (:class:`GroupedEnvironment`), which keeps the
original structure of the map (paper Figure 13 c-d).

Loading (:func:`load_envmap_report`): the rule of :mod:`ibrush.lighting.lossy` (lossy-compression ringing
clamped to 0 with one message, a map refused only when its negative texels carry too much power).

Sharp lights (:func:`ibrush.lighting.split.split_sharp`, on by default): before the fit, the suns,
lamps and windows (a tree of bright components, each judged against its own surround) are taken out and
kept as disc lights (small round ones: a sun, the moon) or region lights at the map's own resolution
(:class:`ibrush.lighting.sharp.SharpLight`); the L-SRBFs are fitted to the remainder. On
studio_small_03 that keeps two softboxes (1.9 % of the pixels, 94 % of the power). With a mask, a
region is cut along the mask's groups so that each piece is scaled with its group (a disc joins the
group its centre falls in).

Export: :meth:`GroupedEnvironment.edited_original` is the original image at its own resolution with
each pixel multiplied by its group's scale (sharp where the mask is sharp: the detail of the
original survives), and :meth:`GroupedEnvironment.lighting` the scaled SRBF approximation. The
Mitsuba export of a session with an imported map uses the edited original (what the user sees
as "the map"); the PRT engine always uses the SRBF approximation.
"""
from __future__ import annotations

import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..core.cache import atomic_path
from ..core.cancel import checkpoint
from ..core.compat import moved_names
from ..core.errors import IbrushError
from ..core.threads import SOLVER_BLAS_THREADS, blas_threads
from ..core.tonemap import luminance
from ..geometry import sphere
from ..io.images import read_hdr_image, write_exr
from ..io.mitsuba_scene import reference_dict, render
from .lobe_count import COUNTS, choice_line, choose_count
from .lossy import LoadReport, check_map
from .model import Lighting, fit_latlong
from .sharp import SharpLight, latlong_pixel_of as _pixel_of
from .split import describe, split_sharp


def check_latlong(img, file=None) -> np.ndarray:
    """Validate an ``(H, W, 3)`` lat-long HDR image by the loading rule (:func:`ibrush.lighting.lossy.check_map`:
    2:1, finite, compression ringing clamped to 0 and logged, a map with too much negative power refused);
    returns the clean ``(H, 2H, 3)`` float32 map."""
    return check_map(img, file=file)[0]


def load_envmap_report(path) -> tuple[np.ndarray, LoadReport]:
    """Read a lat-long HDR map (EXR or Radiance HDR) and apply the loading rule: ``(clean (H, 2H, 3)
    float32, LoadReport)``; its ``message`` says what was clamped (the CLI, the app and the API show it)."""
    return check_map(read_hdr_image(path), file=path)


def load_envmap(path) -> np.ndarray:
    """Read and validate a lat-long HDR map (EXR or Radiance HDR), ``(H, 2H, 3)`` float32
    (:func:`load_envmap_report` without the report)."""
    return load_envmap_report(path)[0]


#: pixels one band of :func:`resample`'s anti-aliasing filter covers between two checkpoints (a
#: 4096 x 2048 map: 16 bands a pass, ~0.15 s each at load 1)
RESAMPLE_BAND_PIXELS = 1 << 19


def resample(img, height: int) -> np.ndarray:
    """Area-average a lat-long map down to ``height x 2 height`` (Mitsuba's row-at-vertex grid
    is respected only approximately: rows are resampled as cell averages).

    skimage's ``resize(order=1, anti_aliasing=True, preserve_range=True)``, its Gaussian prefilter
    run here in bands (columns for the pass along the rows' axis, rows for the pass along the
    columns': each line is filtered alone, so the result is the same to the bit) with a
    :func:`~ibrush.core.cancel.checkpoint` between bands: the prefilter is the import's longest
    step (4.4 s of 27 for a 4096 x 2048 map at load 1), and a stopped import stops within a band."""
    H, W = img.shape[:2]
    if height >= H:
        return np.asarray(img, np.float32)
    from scipy.ndimage import gaussian_filter1d  # deferred (tests/test_layering.DEFERRED)
    from skimage.transform import resize

    img = np.asarray(img)
    out = np.array(img, np.float64 if img.dtype == np.float64 else np.float32)   # resize's own copy
    for axis, n_out in ((0, height), (1, 2 * height)):
        sigma = max(0.0, (img.shape[axis] / n_out - 1) / 2)   # resize's anti_aliasing_sigma
        if sigma <= 1e-15:  # gaussian_filter skips such an axis
            continue
        other = out.shape[1 - axis]
        step = max(1, RESAMPLE_BAND_PIXELS // out.shape[axis])
        for s in range(0, other, step):
            checkpoint()
            band = (slice(None), slice(s, s + step)) if axis == 0 else (slice(s, s + step),)
            out[band] = gaussian_filter1d(out[band], sigma, axis=axis, mode="mirror")
    checkpoint()
    return resize(out, (height, 2 * height), order=1, anti_aliasing=False, preserve_range=True).astype(np.float32)


def fit_lighting(img, count: int = 2562, fit_height: int = 128) -> tuple[Lighting, dict]:
    """Non-negative L-SRBF fit of a lat-long map resampled to ``fit_height`` rows
    (:func:`ibrush.lighting.model.fit_latlong`, on one BLAS thread: 2.5 s instead of 3.3 s for 642 lobes at
    load 12 on the 2-core machine). Returns ``(lighting, info)``."""
    t0 = time.perf_counter()
    small = resample(img, fit_height)
    with blas_threads(SOLVER_BLAS_THREADS):   # small dense NNLS: one thread is faster on a busy machine
        L = fit_latlong(small, count, name="imported")
    h, w = small.shape[:2]
    fit = L.to_latlong(h, w)
    ww = sphere.latlong_pixel_solid_angles(h, w)[..., None]
    err = float(np.sqrt(((fit - small) ** 2 * ww).sum() / max((small.astype(np.float64) ** 2 * ww).sum(), 1e-30)))
    info = {"count": count, "fit_height": fit_height, "map_rel_rmse_resampled": err, "seconds": time.perf_counter() - t0}
    return L, info


def map_error(lighting: Lighting, img, height: int = 256) -> float:
    """Solid-angle-weighted relative RMSE of the SRBF map against the original, both at
    ``height x 2 height`` (the original area-resampled; evaluating 2562 lobes at every pixel of a
    1k map costs ~1.3 G exponentials, and the resampled comparison differs by < 1 %)."""
    img = resample(img, height)
    H, W = img.shape[:2]
    fit = lighting.to_latlong(H, W)
    ww = sphere.latlong_pixel_solid_angles(H, W)[..., None]
    return float(np.sqrt(((fit - img) ** 2 * ww).sum() / max((img.astype(np.float64) ** 2 * ww).sum(), 1e-30)))


# --------------------------------------------------------------------------- sharp lights and mask groups
def split_by_labels(light: SharpLight, labels) -> list[tuple[int, SharpLight]]:
    """A region light cut along a label image of its map's size: ``[(label, piece)]``; a disc (a sun)
    is not cut: it joins the group of the pixel its centre falls in."""
    if light.kind == "disc":
        lab = np.asarray(labels)
        return [(int(lab.reshape(-1)[_pixel_of(light.direction[None], *lab.shape)[0]]), light)]
    lab = np.asarray(labels).reshape(-1)[light.pixels]
    out = []
    for g in np.unique(lab):
        sel = lab == g
        out.append((int(g), SharpLight("region", radiance=light.radiance[sel], name=f"{light.name} (group {g})",
                                       height=light.height, width=light.width, pixels=light.pixels[sel],
                                       rotation=light.rotation)))
    return out


def regroup_sharp(env, labels) -> tuple[list, list]:
    """``(sharp, sharp_groups)`` of ``env``'s sharp lights cut along a new label image (each piece
    is scaled with its group; the pieces of an unmasked import are whole regions)."""
    sharp, groups = [], []
    for light in env.sharp:
        for g, piece in split_by_labels(light, labels):
            sharp.append(piece)
            groups.append(g)
    return sharp, groups


# --------------------------------------------------------------------------- masks and groups
def load_mask(path, shape) -> np.ndarray:
    """A label image for a map of ``shape (H, W)``: ``(H, W)`` int32 labels 0..G-1.

    Accepts an 8/16-bit single-channel image of integer labels or an RGB(A) image of a few flat
    colors (each distinct color one group, at most 64). The aspect must be 2:1; the size may differ
    from the map's (it is resized with nearest-neighbour).
    """
    try:
        with Image.open(path) as im:
            arr = np.asarray(im)
    except FileNotFoundError:
        raise IbrushError("mask file does not exist", file=path) from None
    except (UnidentifiedImageError, OSError) as exc:
        raise IbrushError(f"not a readable image ({exc})", file=path) from None
    if arr.ndim == 3:
        arr = arr[..., :3]
        keys = (arr[..., 0].astype(np.int64) << 16) | (arr[..., 1].astype(np.int64) << 8) | arr[..., 2]
    elif arr.ndim == 2:
        keys = arr.astype(np.int64)
    else:
        raise IbrushError(f"unsupported mask layout {arr.shape}", file=path)
    h, w = keys.shape
    if w != 2 * h:
        raise IbrushError(f"the mask must be 2:1 like the map, it is {w} x {h}", file=path)
    uniq, labels = np.unique(keys, return_inverse=True)
    if len(uniq) > 64:
        raise IbrushError(f"the mask has {len(uniq)} distinct values; use a few flat colors or integer labels "
                          "(at most 64 groups)", file=path)
    labels = labels.reshape(h, w).astype(np.int32)
    H, W = shape
    if (h, w) != (H, W):
        rows = np.minimum((np.arange(H) * h / H).astype(int), h - 1)
        cols = np.minimum((np.arange(W) * w / W).astype(int), w - 1)
        labels = labels[rows][:, cols]
    return labels


def srbf_groups(lighting: Lighting, labels) -> np.ndarray:
    """Group of each L-SRBF: the label of the mask pixel its centre falls in, ``(n,)`` int32."""
    H, W = labels.shape
    u, v = sphere.direction_to_latlong(lighting.centres)
    r = np.clip(np.round(v * (H - 1)).astype(int), 0, H - 1)
    c = np.clip((u * W).astype(int), 0, W - 1)
    return labels[r, c].astype(np.int32)


@dataclass
class GroupedEnvironment:
    """An imported map, its SRBF fit, its mask groups and the per-group RGB scales.

    ``original (H, W, 3)`` float32, ``labels (H, W)`` int32 (all zero without a mask),
    ``base: Lighting`` (the fit of the remainder), ``groups (n,)`` int32, ``scales (G, 3)``
    float64 >= 0, ``sharp`` the region lights split off the map (:func:`split_sharp`) and
    ``sharp_groups`` the group of each.
    """

    original: np.ndarray
    labels: np.ndarray
    base: Lighting
    groups: np.ndarray
    scales: np.ndarray
    source: str = ""
    sharp: list = field(default_factory=list)
    sharp_groups: list = field(default_factory=list)

    @property
    def n_groups(self) -> int:
        return int(self.scales.shape[0])

    def lighting(self) -> Lighting:
        """The SRBF approximation with the group scales applied."""
        L = self.base.copy()
        L.coeffs = self.base.coeffs * self.scales[self.groups]
        L.name = "imported (edited)"
        L.sharp = [s if np.all(self.scales[g] == 1) else s.scaled(self.scales[g])
                   for s, g in zip(self.sharp, self.sharp_groups)]
        return L

    def group_basis(self, channel: int) -> np.ndarray:
        """``B (n_l, G)``: column g is the base coefficients of group g's lobes in one channel, so
        that the lighting's coefficients are ``B @ scales[:, channel]``."""
        B = np.zeros((self.base.n, self.n_groups))
        B[np.arange(self.base.n), self.groups] = self.base.coeffs[:, channel]
        return B

    def edited_original(self) -> np.ndarray:
        """The original map at its resolution, each pixel times its group's scale."""
        return (self.original * self.scales[self.labels]).astype(np.float32)


#: the import's fixed L-SRBF count before it chose one (kept for callers that name it; ``count=None``, the
#: default, chooses 162 / 642 / 2562 by :func:`ibrush.lighting.lobe_count.choose_count`): after the split,
#: 642 lobes fit the remainder of every measured real map to within 1.4 % (the lighting alone)
IMPORT_COUNT = 642


def import_environment(map_path, mask_path=None, count: int | None = None, fit_height: int = 128, *,
                       split: bool = True, split_options: dict | None = None, counts=COUNTS):
    """Load (the loading rule of :mod:`ibrush.lighting.lossy`), split (:func:`split_sharp`, unless
    ``split=False``), fit and group an env map; returns ``(GroupedEnvironment, info)``; ``info["load"]``
    is the :class:`~ibrush.lighting.lossy.LoadReport` as a dict (``message``: what was clamped)."""
    img, rep = load_envmap_report(map_path)
    env, info = import_image(img, mask_path, count, fit_height, split=split, split_options=split_options,
                             source=str(map_path), counts=counts)
    info["load"] = rep.to_dict()
    return env, info


def import_image(img, mask_path=None, count: int | None = None, fit_height: int = 128, *, split: bool = True,
                 split_options: dict | None = None, source: str = "", counts=COUNTS):
    """:func:`import_environment` for a lat-long image ``(H, 2H, 3)`` (checked by :func:`check_latlong`).

    ``info``: the fit's (:func:`fit_lighting`), ``split`` (:func:`ibrush.lighting.split.split_sharp`'s
    info) and ``split_seconds``, ``map_rel_rmse_resampled`` (the L-SRBFs against the remainder they fit,
    at ``fit_height`` rows: what the fit is responsible for; the sharp lights are the map's own pixels, or
    a disc of the same power), ``map_rel_rmse_256`` (the whole lighting against the whole map at 256 rows; a
    sun's few hot pixels dominate it, so it says little about renders), ``power_ratio``, ``groups``,
    ``lobes_per_group``, ``summary`` (one line: what was kept), maybe ``warning``. ``count=None`` chooses
    the lobe count (:func:`ibrush.lighting.lobe_count.choose_count`: the first of ``counts`` (162 / 642 /
    2562) whose fit meets the shading-error bound; ``info["count_choice"]`` says which and what it cost)."""
    img = check_latlong(img)
    labels = load_mask(mask_path, img.shape[:2]) if mask_path else np.zeros(img.shape[:2], np.int32)
    t0 = time.perf_counter()
    lights, rem, sinfo = split_sharp(img, **(split_options or {})) if split else ([], img, None)
    t_split = time.perf_counter() - t0
    if count is None:
        L, info = choose_count(lambda r, n: fit_lighting(r, n, fit_height), rem, img, counts=counts,
                                resample=resample)
    else:
        L, info = fit_lighting(rem, count, fit_height)
    count = info["count"]
    if sinfo is not None:
        info["split"] = sinfo
        info["split_seconds"] = t_split
    groups = srbf_groups(L, labels)
    G = int(labels.max()) + 1
    sharp, sharp_groups = [], []
    for light in lights:
        for g, piece in (split_by_labels(light, labels) if G > 1 else [(0, light)]):
            sharp.append(piece)
            sharp_groups.append(g)
    env = GroupedEnvironment(img, labels, L, groups, np.ones((G, 3)), source=source, sharp=sharp,
                             sharp_groups=sharp_groups)
    full = env.lighting()
    info["map_rel_rmse_256"] = map_error(full, img)
    info["power_ratio"] = (full.total_power() / np.maximum(
        (img * sphere.latlong_pixel_solid_angles(*img.shape[:2])[..., None]).sum((0, 1)), 1e-30)).tolist()
    info["groups"] = G
    info["lobes_per_group"] = np.bincount(groups, minlength=G).tolist()
    info["summary"] = (describe(sinfo) if sinfo is not None else "no split (the whole map is fitted with L-SRBFs)") \
        + (f"; {choice_line(info['count_choice'])}" if "count_choice" in info else
           f"; {count} L-SRBFs fit the rest (relative RMSE {info['map_rel_rmse_resampled']:.1%} of it) in "
           f"{info['seconds']:.1f} s")
    if (np.bincount(groups, minlength=G) == 0).any():
        empty = np.nonzero(np.bincount(groups, minlength=G) == 0)[0].tolist()
        info["warning"] = f"mask groups {empty} contain no L-SRBF centre and cannot be edited"
    return env, info


def render_fit_error(scene, original, lighting: Lighting, *, spp: int = 256, height: int = 128, seed: int = 0) -> dict:
    """Relative RMSE over object pixels between Mitsuba ``direct`` renders of ``scene`` under the
    original map and under the SRBF fit (same camera, seed and spp), plus the reference's own noise
    (the original rendered again with another seed)."""
    orig = resample(original, height) if not getattr(lighting, "sharp", None) else np.asarray(original, np.float32)
    a = render(reference_dict(scene, orig, spp=spp, seed=seed))
    b = render(reference_dict(scene, lighting, spp=spp, seed=seed, env_height=height))
    c = render(reference_dict(scene, orig, spp=spp, seed=seed + 1))
    m = a[..., 3] > 0.99

    def rel(x, y):
        return float(np.linalg.norm(x[m, :3] - y[m, :3]) / max(np.linalg.norm(y[m, :3]), 1e-30))

    return {"render_rel_rmse": rel(b, a), "reference_noise": rel(c, a), "spp": spp, "env_height": height}


# --------------------------------------------------------------------------- files
ENV_NAME = "environment.npz"
ORIGINAL_NAME = "environment_original.exr"


def save_environment(env: GroupedEnvironment, folder) -> None:
    """Write the imported map (EXR at its resolution) and its fit, labels and scales (npz) into a
    session folder, atomically."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_exr(folder / ORIGINAL_NAME, env.original)
    with atomic_path(folder / ENV_NAME, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            extra = {}
            for i, x in enumerate(env.sharp):
                if x.kind == "disc":   # direction (3), radius (rad), radiance (3)
                    extra[f"sharp{i}_disc"] = np.concatenate([x.direction, [x.radius], x.radiance])
                else:
                    extra[f"sharp{i}_pixels"] = x.pixels
                    extra[f"sharp{i}_radiance"] = x.radiance
            np.savez_compressed(fh, labels=env.labels, centres=env.base.centres, bandwidths=env.base.bandwidths,
                                coeffs=env.base.coeffs, groups=env.groups, scales=env.scales,
                                source=np.array(env.source), sharp_groups=np.asarray(env.sharp_groups, np.int64),
                                sharp_names=np.array([x.name for x in env.sharp] or [""]), **extra)


def load_environment(folder) -> GroupedEnvironment | None:
    """The imported environment of a session folder, or None if it has none."""
    folder = Path(folder)
    if not (folder / ENV_NAME).exists():
        return None
    try:
        with np.load(folder / ENV_NAME, allow_pickle=False) as z:
            base = Lighting(z["centres"], z["bandwidths"], z["coeffs"], name="imported")
            original = read_hdr_image(folder / ORIGINAL_NAME)
            sg = [int(g) for g in z["sharp_groups"]] if "sharp_groups" in z.files else []
            h, w = original.shape[:2]
            sharp = [SharpLight("disc", z[f"sharp{i}_disc"][:3], float(z[f"sharp{i}_disc"][3]), z[f"sharp{i}_disc"][4:7],
                                str(z["sharp_names"][i])) if f"sharp{i}_disc" in z.files
                     else SharpLight("region", radiance=z[f"sharp{i}_radiance"], name=str(z["sharp_names"][i]), height=h,
                                     width=w, pixels=z[f"sharp{i}_pixels"]) for i in range(len(sg))]
            env = GroupedEnvironment(original, z["labels"].astype(np.int32), base,
                                     z["groups"].astype(np.int32), z["scales"].astype(np.float64), str(z["source"]),
                                     sharp, sg)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise IbrushError(f"the session's imported environment is unreadable ({exc})", file=folder / ENV_NAME) from None
    if env.labels.shape != env.original.shape[:2] or env.groups.max(initial=0) >= env.n_groups \
            or max(env.sharp_groups, default=0) >= env.n_groups:
        raise IbrushError("the session's imported environment is inconsistent (labels, groups and scales "
                          "do not fit together)", file=folder / ENV_NAME)
    return env


__getattr__ = moved_names(__name__, {n: "ibrush.solver.groups" for n in ("solve_groups", "GroupSolution", "GROUP_KAPPA",
                                                                        "_group_rows")})
