"""Importing a lat-long HDR environment map, fitting L-SRBFs to it, and editing it through a mask.

Fit (:func:`fit_lighting`): the map is area-resampled to ``fit_height x 2 fit_height`` (default
128 x 256), then the non-negative coefficients of ``count`` uniform L-SRBFs (default 2562) minimise the continuous
L2 error (:func:`ibrush.lighting.fit_latlong`: closed-form Gram matrix, active-set NNLS).

Mask (:func:`load_mask`): an image of the map's aspect whose flat colors (or integer labels) mark
regions; every L-SRBF joins the group its centre falls in. Editing from strokes then changes one
non-negative scale per group and RGB channel (:class:`GroupedEnvironment`), which keeps the
original structure of the map (paper Figure 13 c-d).

Export: :meth:`GroupedEnvironment.edited_original` is the original image at its own resolution with
each pixel multiplied by its group's scale (sharp where the mask is sharp: the detail of the
original survives), and :meth:`GroupedEnvironment.lighting` the scaled SRBF approximation. The
Mitsuba export of a session with an imported map uses the edited original (what the user sees
as "the map"); the PRT engine always uses the SRBF approximation.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import sphere, srbf
from .errors import IbrushError
from .lighting import Lighting


def check_latlong(img, file=None) -> np.ndarray:
    """Validate an ``(H, W, 3)`` lat-long HDR image (2:1, finite, non-negative)."""
    img = np.asarray(img, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise IbrushError(f"expected an RGB image, got shape {img.shape}", file=file)
    H, W = img.shape[:2]
    if W != 2 * H:
        raise IbrushError(f"a lat-long map must be 2:1 (width = 2 x height), this one is {W} x {H}", file=file)
    if H < 4:
        raise IbrushError(f"the map is too small ({W} x {H})", file=file)
    if not np.isfinite(img).all():
        raise IbrushError(f"{int((~np.isfinite(img)).any(-1).sum())} texels of the map are NaN or infinite", file=file)
    if (img < 0).any():
        raise IbrushError(f"{int((img < 0).any(-1).sum())} texels of the map are negative", file=file)
    return img


def load_envmap(path) -> np.ndarray:
    """Read and validate a lat-long HDR map (EXR or Radiance HDR), ``(H, 2H, 3)`` float32."""
    from .io.images import read_hdr_image

    return check_latlong(read_hdr_image(path), file=path)


def resample(img, height: int) -> np.ndarray:
    """Area-average a lat-long map down to ``height x 2 height`` (Mitsuba's row-at-vertex grid
    is respected only approximately: rows are resampled as cell averages)."""
    from skimage.transform import resize

    H, W = img.shape[:2]
    if height >= H:
        return np.asarray(img, np.float32)
    return resize(img, (height, 2 * height), order=1, anti_aliasing=True, preserve_range=True).astype(np.float32)


def fit_lighting(img, count: int = 2562, fit_height: int = 128) -> tuple[Lighting, dict]:
    """Non-negative L-SRBF fit of a lat-long map resampled to ``fit_height`` rows
    (:func:`ibrush.lighting.fit_latlong`). Returns ``(lighting, info)``."""
    from .lighting import fit_latlong

    t0 = time.perf_counter()
    small = resample(img, fit_height)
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


# --------------------------------------------------------------------------- masks and groups
def load_mask(path, shape) -> np.ndarray:
    """A label image for a map of ``shape (H, W)``: ``(H, W)`` int32 labels 0..G-1.

    Accepts an 8/16-bit single-channel image of integer labels or an RGB(A) image of a few flat
    colors (each distinct color one group, at most 64). The aspect must be 2:1; the size may differ
    from the map's (it is resized with nearest-neighbour).
    """
    from PIL import Image, UnidentifiedImageError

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
    ``base: Lighting`` (the fit), ``groups (n,)`` int32, ``scales (G, 3)`` float64 >= 0.
    """

    original: np.ndarray
    labels: np.ndarray
    base: Lighting
    groups: np.ndarray
    scales: np.ndarray
    source: str = ""

    @property
    def n_groups(self) -> int:
        return int(self.scales.shape[0])

    def lighting(self) -> Lighting:
        """The SRBF approximation with the group scales applied."""
        L = self.base.copy()
        L.coeffs = self.base.coeffs * self.scales[self.groups]
        L.name = "imported (edited)"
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


def import_environment(map_path, mask_path=None, count: int = 2562, fit_height: int = 128):
    """Load, validate, fit and group an env map; returns ``(GroupedEnvironment, info)``."""
    img = load_envmap(map_path)
    labels = load_mask(mask_path, img.shape[:2]) if mask_path else np.zeros(img.shape[:2], np.int32)
    L, info = fit_lighting(img, count, fit_height)
    groups = srbf_groups(L, labels)
    G = int(labels.max()) + 1
    env = GroupedEnvironment(img, labels, L, groups, np.ones((G, 3)), source=str(map_path))
    info["map_rel_rmse_256"] = map_error(L, img)
    info["power_ratio"] = (L.total_power() / np.maximum(
        (img * sphere.latlong_pixel_solid_angles(*img.shape[:2])[..., None]).sum((0, 1)), 1e-30)).tolist()
    info["groups"] = G
    info["lobes_per_group"] = np.bincount(groups, minlength=G).tolist()
    if (np.bincount(groups, minlength=G) == 0).any():
        empty = np.nonzero(np.bincount(groups, minlength=G) == 0)[0].tolist()
        info["warning"] = f"mask groups {empty} contain no L-SRBF centre and cannot be edited"
    return env, info


def render_fit_error(scene, original, lighting: Lighting, *, spp: int = 256, height: int = 128, seed: int = 0) -> dict:
    """Relative RMSE over object pixels between Mitsuba ``direct`` renders of ``scene`` under the
    original map and under the SRBF fit (same camera, seed and spp), plus the reference's own noise
    (the original rendered again with another seed)."""
    from .io.mitsuba_scene import reference_dict, render

    orig = resample(original, height)
    a = render(reference_dict(scene, orig, spp=spp, seed=seed))
    b = render(reference_dict(scene, lighting.to_latlong(height), spp=spp, seed=seed))
    c = render(reference_dict(scene, orig, spp=spp, seed=seed + 1))
    m = a[..., 3] > 0.99

    def rel(x, y):
        return float(np.linalg.norm(x[m, :3] - y[m, :3]) / max(np.linalg.norm(y[m, :3]), 1e-30))

    return {"render_rel_rmse": rel(b, a), "reference_noise": rel(c, a), "spp": spp, "env_height": height}


# --------------------------------------------------------------------------- editing from strokes
#: weight of the pull toward the original map (scale 1), relative to the mean diagonal of the data term
GROUP_KAPPA = 1e-3


@dataclass
class GroupSolution:
    scales: np.ndarray  # (G, 3)
    residuals: list  # per stroke: {"id", "target", "rendered", "relative", "status"}
    seconds: float
    warnings: list


def _group_rows(engine, eye, env: GroupedEnvironment, vertex_ids):
    """Per channel, the rows ``(len(ids), G)`` of ``T' B_c``: vertex radiance per unit group scale."""
    samples, colors, front = engine.transfer_samples(eye)
    pos = np.full(len(front), -1)
    pos[np.nonzero(front)[0]] = np.arange(int(front.sum()))
    K = engine.kernel(env.base.centres, env.base.bandwidths).astype(np.float64)  # (D, n_l)
    ids = np.asarray(vertex_ids)
    ok = pos[ids] >= 0
    out = np.zeros((3, len(ids), env.n_groups))
    for c in range(3):
        KB = K @ env.group_basis(c)  # (D, G)
        for k in range(samples.shape[0]):
            rows = samples[k][pos[ids[ok]]].astype(np.float64) @ KB
            out[c, ok] += colors[k, ids[ok], c][:, None] * rows
    return out, ok


def solve_groups(scene, env: GroupedEnvironment, strokes, *, engine=None, kappa: float = GROUP_KAPPA) -> GroupSolution:
    """One non-negative scale per mask group and RGB channel so that the edited map renders the
    painted colours (paper Figure 13 c-d).

    Per channel ``c``: ``min_x sum_s a_s sum_{v in s} w_v (I'_sc - r_vc . x)^2 + k |x - 1|^2``,
    ``x >= 0``, with ``r_vc`` the vertex's radiance per unit scale of each group seen from the
    stroke's camera, ``a_s = 1 / (S sum_v w_v)`` (each stroke counts the same, as the solver's
    default) and ``k = kappa * mean(diag)`` pulling unpainted groups toward the original map.
    Solved with the solver's block-principal-pivoting NNLS on the normal equations.
    """
    import time as _time

    from .pipeline import engine_for
    from .solve import nnls_gram

    t0 = _time.perf_counter()
    eng = engine or engine_for(scene, progress=False)
    active = [s for s in strokes if s.enabled and s.n_vertices]
    G = env.n_groups
    warnings = []
    if not active:
        return GroupSolution(env.scales.copy(), [], 0.0, ["no enabled strokes: the map is unchanged"])
    H = np.zeros((3, G, G))
    g = np.zeros((3, G))
    per = []
    for s in active:
        rows, ok = _group_rows(eng, np.asarray(s.eye), env, s.vertex_ids)
        w = np.asarray(s.weights, float) * ok
        if w.sum() <= 0:
            per.append((s, rows, w, "unreachable"))
            warnings.append(f"stroke '{s.id}': none of its vertices can be lit from its view")
            continue
        a = 1.0 / (len(active) * w.sum())
        for c in range(3):
            H[c] += a * (rows[c].T * w) @ rows[c]
            g[c] += a * s.color[c] * (w @ rows[c])
        per.append((s, rows, w, "ok" if ok.all() else "partial"))
    X = np.zeros((G, 3))
    for c in range(3):
        k = kappa * max(float(np.trace(H[c])) / G, 1e-30)
        X[:, c], _ = nnls_gram(H[c] + k * np.eye(G), g[c] + k)
    residuals = []
    for s, rows, w, status in per:
        if w.sum() > 0:
            rendered = np.array([(w @ (rows[c] @ X[:, c])) / w.sum() for c in range(3)])
        else:
            rendered = np.zeros(3)
        rel = float(np.linalg.norm(rendered - s.color) / max(np.linalg.norm(s.color), 1e-30))
        residuals.append({"id": s.id, "target": s.color.tolist(), "rendered": rendered.tolist(), "relative": rel,
                          "status": status})
    return GroupSolution(X, residuals, _time.perf_counter() - t0, warnings)


# --------------------------------------------------------------------------- files
ENV_NAME = "environment.npz"
ORIGINAL_NAME = "environment_original.exr"


def save_environment(env: GroupedEnvironment, folder) -> None:
    """Write the imported map (EXR at its resolution) and its fit, labels and scales (npz) into a
    session folder, atomically."""
    from pathlib import Path

    from .cache import atomic_path
    from .io.images import write_exr

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_exr(folder / ORIGINAL_NAME, env.original)
    with atomic_path(folder / ENV_NAME, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, labels=env.labels, centres=env.base.centres, bandwidths=env.base.bandwidths,
                                coeffs=env.base.coeffs, groups=env.groups, scales=env.scales,
                                source=np.array(env.source))


def load_environment(folder) -> GroupedEnvironment | None:
    """The imported environment of a session folder, or None if it has none."""
    import zipfile
    from pathlib import Path

    from .io.images import read_hdr_image

    folder = Path(folder)
    if not (folder / ENV_NAME).exists():
        return None
    try:
        with np.load(folder / ENV_NAME, allow_pickle=False) as z:
            base = Lighting(z["centres"], z["bandwidths"], z["coeffs"], name="imported")
            env = GroupedEnvironment(read_hdr_image(folder / ORIGINAL_NAME), z["labels"].astype(np.int32), base,
                                     z["groups"].astype(np.int32), z["scales"].astype(np.float64), str(z["source"]))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise IbrushError(f"the session's imported environment is unreadable ({exc})", file=folder / ENV_NAME) from None
    if env.labels.shape != env.original.shape[:2] or env.groups.max(initial=0) >= env.n_groups:
        raise IbrushError("the session's imported environment is inconsistent (labels, groups and scales "
                          "do not fit together)", file=folder / ENV_NAME)
    return env
