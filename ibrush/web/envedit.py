"""Imported environment maps in the web app (issue 6 part 1): *Env map…* fits L-SRBFs to an
uploaded EXR/HDR map with :func:`ibrush.lighting.envmap.import_environment`, *Mask…* groups them with
a label image, and from then on strokes solve one non-negative scale per group and channel
(:func:`ibrush.lighting.envmap.solve_groups`) instead of the free solver.

Storage: each imported (or re-masked) environment is written once into its own sub-folder
``env-<key>/`` of the session folder with :func:`ibrush.lighting.envmap.save_environment` (the original
map as EXR at its resolution, the fit, labels and groups) plus ``web.json`` (display name, group
colours, whether a mask was given). The undoable document only holds an :class:`EnvRef` (the key
and the current ``(G, 3)`` scales), so undo / redo across imports and edits is a document swap and
a restored session re-reads the environment with :func:`ibrush.lighting.envmap.load_environment`.
"""
from __future__ import annotations

import hashlib
import io
import json
import re
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..core.cache import atomic_write, bounded_cache
from ..core.cancel import Cancelled
from ..core.errors import IbrushError
from ..io.images import hdr_image_size
from ..lighting.envmap import (
    import_environment,
    load_environment,
    load_mask,
    regroup_sharp,
    save_environment,
    srbf_groups,
)

#: the web app's fit: 162 or 642 L-SRBFs (the first whose fit meets the shading-error bound,
#: :mod:`ibrush.lighting.lobe_count`) on a 64 x 128 resampling (642: 0.8 s for a 1k map on this machine;
#: 2562 lobes took 21 s, too slow for an interactive import; the CLI may choose 2562)
WEB_FIT_COUNTS = (162, 642)
WEB_FIT_HEIGHT = 64
KEY = re.compile(r"^[0-9a-f]{16}$")
OVERLAY_SIZE = (256, 128)  # the lat-long preview canvas
PALETTE = ["#e6194b", "#3cb44b", "#ffe119", "#4363d8", "#f58231", "#911eb4", "#46f0f0", "#f032e6",
           "#bcf60c", "#fabebe", "#008080", "#e6beff", "#9a6324", "#fffac8", "#800000", "#aaffc3"]


@dataclass(frozen=True)
class EnvRef:
    """What a document holds of an imported environment: its key and the group scales."""

    key: str
    scales: tuple  # G tuples of 3 floats

    def array(self) -> np.ndarray:
        return np.array(self.scales, float).reshape(-1, 3)

    def to_dict(self) -> dict:
        return {"key": self.key, "scales": [list(s) for s in self.scales]}

    @classmethod
    def from_dict(cls, d) -> "EnvRef":
        if not isinstance(d, dict) or not isinstance(d.get("key"), str) or not KEY.match(d["key"]):
            raise IbrushError("bad imported-environment reference", field="env")
        sc = np.asarray(d.get("scales"), float)
        if sc.ndim != 2 or sc.shape[1] != 3 or not np.isfinite(sc).all() or (sc < 0).any():
            raise IbrushError("bad group scales", field="env.scales")
        return cls.make(d["key"], sc)

    @classmethod
    def make(cls, key: str, scales) -> "EnvRef":
        return cls(key, tuple(tuple(float(x) for x in row) for row in np.asarray(scales, float).reshape(-1, 3)))


def _without_path(msg: str, path, name: str) -> str:
    """An error message about the temporary copy ``path`` of the upload ``name`` with neither the
    path nor the name in it (the caller puts the name in front, once)."""
    for s in (str(path), name):
        msg = re.sub("['\"]?" + re.escape(s) + "['\"]?", "the file", msg)
    msg = re.sub(r"^(field '[^']*': )?the file: ", "", msg)
    return msg


def import_map(data: bytes, suffix: str, name: str, max_pixels: int):
    """An uploaded EXR/HDR map, validated and fitted: ``(GroupedEnvironment, info)`` (one group)."""
    def run(p):
        W, H = hdr_image_size(p)  # before decoding anything
        if H < 4 or W < 8 or H * W > max_pixels:
            raise IbrushError(f"an environment map of {W} x {H} pixels is out of range: at least 8 x 4, at most "
                              f"{max_pixels:,} pixels (e.g. {int(np.sqrt(max_pixels / 2)) * 2} x "
                              f"{int(np.sqrt(max_pixels / 2))})")
        # the sun and lamps are split off as sharp lights, as ibrush import-env does (the session
        # stores each region's pixels once in its npz)
        return import_environment(p, None, counts=WEB_FIT_COUNTS, fit_height=WEB_FIT_HEIGHT)

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"upload{suffix}"
        p.write_bytes(data)
        try:
            env, info = run(p)
        except Cancelled:  # stopped (deadline, shutdown): the web app's 503, not the file's fault
            raise
        except IbrushError as exc:
            raise IbrushError(f"{name}: {_without_path(str(exc), p, name)}",
                              field="file") from None
        except (OSError, ValueError, RuntimeError):  # the library's words name its internals
            raise IbrushError(f"{name}: not a readable EXR / HDR image (damaged or cut short, or another kind "
                              "of file)", field="file") from None
    env.source = name
    env.base.name = Path(name).stem
    return env, info


def apply_mask(env, data: bytes, name: str, max_pixels: int):
    """``env`` grouped by an uploaded PNG mask: ``(GroupedEnvironment, colours, info)``."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.format != "PNG":
                raise IbrushError(f"{name}: the mask must be a PNG image (got {im.format})", field="file")
            if im.width * im.height > max_pixels:
                raise IbrushError(f"{name}: the mask of {im.width} x {im.height} pixels is too large", field="file")
            arr = np.asarray(im)
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError) as exc:
        raise IbrushError(f"{name}: not a readable PNG image ({exc})", field="file") from None
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "mask.png"
        p.write_bytes(data)
        try:
            labels = load_mask(p, env.original.shape[:2])
        except IbrushError as exc:
            raise IbrushError(f"{name}: {str(exc).replace(str(p), name).replace(name + ': ', '')}", field="file") from None
    G = int(labels.max()) + 1
    if arr.ndim == 3:  # flat colours: labels follow the sorted packed colours (load_mask's np.unique)
        a = arr[..., :3].astype(np.int64)
        keys = np.unique((a[..., 0] << 16) | (a[..., 1] << 8) | a[..., 2])
        colours = [f"#{int(k):06x}" for k in keys]
    else:
        colours = [PALETTE[i % len(PALETTE)] for i in range(G)]
    groups = srbf_groups(env.base, labels)
    counts = np.bincount(groups, minlength=G)
    info = {"groups": G, "lobes_per_group": counts.tolist()}
    if (counts == 0).any():
        info["warning"] = (f"mask groups {np.nonzero(counts == 0)[0].tolist()} contain no L-SRBF centre and cannot "
                           "be edited")

    sharp, sharp_groups = regroup_sharp(env, labels)
    new = replace(env, labels=labels, groups=groups, scales=np.ones((G, 3)), sharp=sharp, sharp_groups=sharp_groups)
    return new, colours, info


class EnvStore:
    """The imported environments of one session folder (``env-<key>/``), cached in memory."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self._cache = bounded_cache(5)

    def add(self, env, meta: dict) -> str:
        h = hashlib.sha1()
        for a in (env.original, env.labels, env.base.centres, env.base.coeffs):
            h.update(np.ascontiguousarray(a).tobytes())
        key = h.hexdigest()[:16]
        sub = self.folder / f"env-{key}"
        if not (sub / "web.json").exists():
            env1 = replace(env, scales=np.ones((env.n_groups, 3)))
            save_environment(env1, sub)
            atomic_write(sub / "web.json", json.dumps(meta))
        self._cache[key] = (replace(env, scales=np.ones((env.n_groups, 3))), dict(meta))
        return key

    def get(self, ref: "EnvRef"):
        """``(GroupedEnvironment with ref's scales, meta)``."""

        def load():
            if not KEY.match(ref.key):
                raise IbrushError("bad imported-environment reference", field="env")
            sub = self.folder / f"env-{ref.key}"
            env = load_environment(sub)
            if env is None:
                raise IbrushError(f"the session's imported environment {ref.key} is missing", file=sub)
            try:
                meta = json.loads((sub / "web.json").read_text())
            except (OSError, ValueError):
                meta = {"name": env.source, "masked": env.n_groups > 1, "colours": PALETTE[:env.n_groups]}
            return replace(env, scales=np.ones((env.n_groups, 3))), meta

        env, meta = self._cache.get_or_make(ref.key, load)
        sc = ref.array()
        if sc.shape != (env.n_groups, 3):
            raise IbrushError("the group scales do not fit the imported environment", field="env.scales")
        return replace(env, scales=sc), meta


def public(env, meta: dict, ref: EnvRef) -> dict:
    counts = np.bincount(env.groups, minlength=env.n_groups)
    cols = meta.get("colours") or PALETTE
    H, W = env.original.shape[:2]
    return {"key": ref.key, "name": meta.get("name", ""), "masked": bool(meta.get("masked")),
            "mask_name": meta.get("mask_name"), "size": [W, H], "n_lobes": int(env.base.n),
            "groups": [{"color": cols[g % len(cols)], "scale": [round(float(x), 4) for x in env.scales[g]],
                        "lobes": int(counts[g])} for g in range(env.n_groups)]}


def overlay_png(env, meta: dict) -> bytes:
    """The groups on the preview canvas: each group's colour translucent, boundaries opaque white
    (RGBA PNG, 256 x 128, nearest-neighbour labels)."""
    W, H = OVERLAY_SIZE
    h, w = env.labels.shape
    rows = np.minimum(((np.arange(H) + 0.5) * h / H).astype(int), h - 1)
    cols = np.minimum(((np.arange(W) + 0.5) * w / W).astype(int), w - 1)
    lab = env.labels[rows][:, cols]
    pal = meta.get("colours") or PALETTE
    rgb = np.array([[int(c[1:3], 16), int(c[3:5], 16), int(c[5:7], 16)] for c in pal], np.uint8)
    out = np.zeros((H, W, 4), np.uint8)
    out[..., :3] = rgb[lab % len(rgb)]
    out[..., 3] = 70
    edge = np.zeros((H, W), bool)
    edge[:, :-1] |= lab[:, :-1] != lab[:, 1:]
    edge[:, 1:] |= lab[:, :-1] != lab[:, 1:]
    edge[:-1] |= lab[:-1] != lab[1:]
    edge[1:] |= lab[:-1] != lab[1:]
    out[edge] = (255, 255, 255, 230)
    buf = io.BytesIO()
    Image.fromarray(out, "RGBA").save(buf, format="PNG")
    return buf.getvalue()
