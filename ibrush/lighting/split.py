"""Finding a map's sharp lights: a tree of bright components, each judged against its own surround.

A lat-long map ``(H, 2H, 3)`` (Mitsuba's convention, linear RGB) is split into sharp lights
(:class:`~ibrush.lighting.sharp.SharpLight`: suns, the moon, lamps, windows) and a smooth remainder
that the L-SRBFs fit; light + remainder = the map exactly. :func:`split_sharp`:

1. **Tree** (:func:`component_tree`). ``Y`` is the luminance, ``mu`` the map's mean luminance
   (luminous power over 4 pi). For the levels ``t_k = 2 x 2^k x mu`` (k = 0, 1, ... while below the
   peak) the 8-connected components of ``Y > t_k`` (joined across the seam; each pole row is one
   direction) nest into a tree; only nodes holding at least ``min_share`` (0.5 %) of the power are
   kept, since a light's excess cannot exceed its node's power.
2. **Judging** (:func:`node_stats`, :func:`select_lights`). Each node is compared with its own
   surround ring: the pixels within ``w = max(2, 0.25 sqrt(pixels))`` of it (wide enough to reach
   past a light's blurred rim at any size) that are not above its own level (a neighbouring light is
   not surround). Contrast ``C`` = the node's mean over the ring's mean; excess ``E`` = its power
   minus the ring's mean times its area. Top-down from each root, the outermost node with
   ``C >= min_contrast`` (2, one level step), ``E >= min_share`` of the power and an area of at most
   ``max_area`` (a quarter of the sphere: beyond that a bright area is sky) is a light; a node that
   fails is replaced by its children. Inside a kept light that is not itself a small disc, its
   children are searched once more for **peaks** no larger than a ``disc_max_radius`` cap (a sun
   inside its glow, the sun through a glass roof).
3. **Peeling** (deepest first). A light takes all of its pixels grown by ``grow`` (1) pixel (the
   blurred rim; the remainder is 0 there). A peak takes only its excess over the harmonic fill of its
   own surround (:func:`harmonic_fill`), so a sun does not take its glow with it; a peak that is not
   disc-like goes back to its parent light. A light left with less than ``min_share`` after its peaks
   goes back to the remainder.
4. **Disc or region** (:func:`disc_fit`, :func:`is_disc`). A light whose second-moment radius is
   at most ``max(disc_max_radius, 2 pixels)`` (1.5 degrees) and that is round (minor / major second
   moment >= 0.3), or smaller than two pixels, becomes a ``disc`` (direction, radius, power kept: an
   editable sun, 16 quadrature directions); the others are ``region`` lights at the map's resolution.
5. At most ``max_lights`` (16), the largest power first; the others go back to the remainder.

Every threshold is a ratio (to the mean, to the ring, to the total power) or an angle, so exposure
does not change the split; pixel counts follow the map's resolution. Measured on the six real web maps
of ``../shared/data/envmaps/`` and studio_small_03 (``docs/accuracy.md``, "Every real HDRI"): rolling
a map across the seam or doubling its resolution keeps the same lights and power share.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..core.cancel import checkpoint
from ..core.tonemap import LUMINANCE_WEIGHTS, luminance
from ..geometry import sphere
from .sharp import SharpLight

#: the first level, in multiples of the map's mean luminance, and the factor between levels
LEVEL_BASE = 2.0
LEVEL_FACTOR = 2.0
#: a light's mean luminance over its surround ring's (one level step)
MIN_CONTRAST = 2.0
#: a light's excess power over its ring, as a share of the map's luminous power
MIN_SHARE = 0.005
#: a light covers at most this share of the sphere
MAX_AREA = 0.25
MAX_LIGHTS = 16
#: surround ring width, pixels: max(RING_MIN, RING_SCALE * sqrt(pixels of the node))
RING_MIN = 2
RING_SCALE = 0.25
#: a light's pixels are its component grown by this many pixels
GROW = 1
#: a round light at most this wide (or two map pixels) becomes a disc; minor / major second moment
DISC_MAX_RADIUS = float(np.deg2rad(1.5))
DISC_MIN_ROUNDNESS = 0.3

_LUMA = np.asarray(LUMINANCE_WEIGHTS, np.float64)
_EIGHT = np.ones((3, 3), bool)


@dataclass
class Node:
    """One connected component of ``Y > level``: ``k`` (level index), ``level`` (luminance),
    ``pixels`` (flat indices, sorted), ``area`` (sr), ``power`` (luminance x sr), ``parent`` (index
    into the node list, -1 for a root), ``children``; the ring statistics once judged."""

    k: int
    level: float
    pixels: np.ndarray
    area: float
    power: float
    parent: int = -1
    children: list = field(default_factory=list)
    ring_mean: float | None = None
    contrast: float | None = None
    excess: float | None = None


def wrap_labels(lab: np.ndarray, top_pole: bool = True, bottom_pole: bool = True) -> np.ndarray:
    """Merge 8-connected labels ``(h, W)`` across the seam (column 0 ~ column W-1, diagonals
    included) and within each pole row (``top_pole`` / ``bottom_pole``: whether row 0 / the last row
    is a pole); relabelled 1..n, 0 = background."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    n = int(lab.max())
    if n == 0:
        return lab
    pairs = []
    a = lab[:, 0]
    for dr in (-1, 0, 1):
        b = np.roll(lab[:, -1], -dr)
        if dr == -1:
            b[-1] = 0
        elif dr == 1:
            b[0] = 0
        m = (a > 0) & (b > 0)
        pairs.append(np.stack([a[m], b[m]], 1))
    for row in ([lab[0]] if top_pole else []) + ([lab[-1]] if bottom_pole else []):
        ids = np.unique(row[row > 0])
        if len(ids) > 1:
            pairs.append(np.stack([np.full(len(ids) - 1, ids[0]), ids[1:]], 1))
    pairs = np.concatenate(pairs)
    if len(pairs) == 0:
        return lab
    g = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n + 1, n + 1))
    _, comp = connected_components(g, directed=False)
    # the background's component becomes 0, the others keep their (dense) numbers
    z = comp[0]
    swap = comp.copy()
    swap[comp == z] = 0
    swap[comp == 0] = z
    return swap[lab]


def component_tree(Y, om, *, min_share: float = MIN_SHARE) -> list[Node]:
    """Nested components of ``Y > LEVEL_BASE x LEVEL_FACTOR^k x mean`` (module docstring, step 1) for a
    luminance ``Y (H, W)`` and pixel solid angles ``om (H, W)``; level k+1 is labelled only inside
    the kept nodes of level k. Returns the nodes, parents before children."""
    from scipy import ndimage

    H, W = Y.shape
    P = Y * om
    total = float(P.sum())
    mean = total / (4 * np.pi)
    ymax = float(Y.max())
    Yf = Y.ravel()
    nodes: list[Node] = []
    node_of = np.full(H * W, -1, np.int64)   # node of each pixel at the previous level
    cand = None                              # flat pixels of the previous level's kept nodes
    k = 0
    while True:   # a level: a labelling of the previous level's pixels (~0.1 s at 4096 x 2048)
        checkpoint()
        level = mean * LEVEL_BASE * LEVEL_FACTOR ** k
        if level >= ymax:
            break
        if cand is None:
            r0, r1 = 0, H
            m = Y > level
        else:
            rows = cand // W
            r0, r1 = int(rows.min()), int(rows.max()) + 1
            mf = np.zeros(H * W, bool)
            mf[cand] = Yf[cand] > level
            m = mf.reshape(H, W)[r0:r1]
        lab, n = ndimage.label(m, structure=_EIGHT)
        if n == 0:
            break
        lab = wrap_labels(lab, top_pole=r0 == 0, bottom_pole=r1 == H)
        n = int(lab.max())
        flat = lab.ravel()
        pw = np.bincount(flat, weights=P[r0:r1].ravel(), minlength=n + 1)
        ar = np.bincount(flat, weights=om[r0:r1].ravel(), minlength=n + 1)
        big = np.nonzero(pw[1:] >= min_share * total)[0] + 1
        slices = ndimage.find_objects(lab)
        new_of = np.full(H * W, -1, np.int64)
        kept = []
        for lbl in big:
            sl = slices[lbl - 1]
            rr, cc = np.nonzero(lab[sl] == lbl)
            px = np.sort((rr + sl[0].start + r0) * W + cc + sl[1].start)
            parent = int(node_of[px[0]]) if cand is not None else -1
            if cand is not None and parent < 0:
                continue
            nodes.append(Node(k, level, px, float(ar[lbl]), float(pw[lbl]), parent))
            if parent >= 0:
                nodes[parent].children.append(len(nodes) - 1)
            new_of[px] = len(nodes) - 1
            kept.append(px)
        if not kept:
            break
        node_of = new_of
        cand = np.concatenate(kept)
        k += 1
    return nodes


def _crop(H, W, rows, cols, pad):
    """Row range and (wrapped) column indices of a crop around some pixels, padded by ``pad``: the
    columns start after the widest empty arc, so a light across the seam is not cut."""
    r0, r1 = max(int(rows.min()) - pad, 0), min(int(rows.max()) + pad + 1, H)
    c = np.unique(cols)
    gaps = np.diff(np.concatenate([c, [c[0] + W]]))
    j = int(np.argmax(gaps))
    start = c[(j + 1) % len(c)]
    span = (c[j] - start) % W + 1
    cc = (start - pad + np.arange(min(span + 2 * pad, W))) % W
    return r0, r1, cc


def node_stats(node: Node, Y, om, above) -> Node:
    """Judge a node against its surround ring (module docstring, step 2), in place: ``ring_mean``,
    ``contrast``, ``excess``. ``above (H, W)``: the pixels above the node's level."""
    from scipy import ndimage

    H, W = Y.shape
    rows, cols = np.divmod(node.pixels, W)
    w = int(max(RING_MIN, round(RING_SCALE * np.sqrt(len(node.pixels)))))
    r0, r1, cc = _crop(H, W, rows, cols, w + 1)
    colpos = np.full(W, -1)
    colpos[cc] = np.arange(len(cc))
    sub = np.zeros((r1 - r0, len(cc)), bool)
    sub[rows - r0, colpos[cols]] = True
    ring = ndimage.binary_dilation(sub, _EIGHT, iterations=w) & ~sub & ~above[r0:r1][:, cc]
    Ys, oms = Y[r0:r1][:, cc], om[r0:r1][:, cc]
    node.ring_mean = float((Ys * oms)[ring].sum() / oms[ring].sum()) if ring.any() else 0.0
    mean_in = node.power / max(node.area, 1e-30)
    node.contrast = mean_in / max(node.ring_mean, 1e-30 * mean_in + 1e-300)
    node.excess = node.power - node.ring_mean * node.area
    return node


def select_lights(Y, om, nodes, *, min_contrast: float = MIN_CONTRAST, min_share: float = MIN_SHARE,
                  max_area: float = MAX_AREA, peaks: bool = True, disc_max_radius: float = DISC_MAX_RADIUS,
                  grow: int = GROW) -> list[int]:
    """The nodes that become lights (module docstring, step 2): indices, each light followed by the
    peaks found inside it."""
    total = float((Y * om).sum())
    above = {}

    def passes(i, area_cap):
        nd = nodes[i]
        if nd.power < min_share * total or nd.area > area_cap:
            return False
        if nd.contrast is None:
            if nd.k not in above:
                above[nd.k] = Y > nd.level
            node_stats(nd, Y, om, above[nd.k])
        return nd.contrast >= min_contrast and nd.excess >= min_share * total

    def find(i, area_cap, acc):
        if passes(i, area_cap):
            acc.append(i)
            return
        for c in nodes[i].children:
            find(c, area_cap, acc)

    lights = []
    for r in (i for i, n in enumerate(nodes) if n.parent < 0):
        find(r, max_area * 4 * np.pi, lights)
    H, W = Y.shape
    cap = 2 * np.pi * (1 - np.cos(disc_max_radius))
    out = []
    for i in lights:
        out.append(i)
        if not peaks or nodes[i].area <= cap:
            continue
        m = np.zeros(H * W, bool)   # judged on the pixels it will take (grown), as the disc test after peeling is
        m[nodes[i].pixels] = True
        px = np.flatnonzero(grow_mask(m.reshape(H, W), grow))
        _, rad, rnd, _ = disc_fit(px, np.repeat(Y.ravel()[px, None], 3, 1), H, W)
        if is_disc(rad, rnd, H, max_radius=disc_max_radius):  # a small round light has no peaks
            continue
        for c in nodes[i].children:
            find(c, cap, out)
    return out


def harmonic_fill(img, mask) -> np.ndarray:
    """The discrete harmonic interpolation of ``img (H, W, C)``'s surround over ``mask (H, W)``
    (4-neighbour Laplace equation, columns wrapped, nothing beyond the poles; one sparse LU):
    ``(n_mask, C)`` float64 in ``np.flatnonzero(mask)`` order."""
    from scipy import sparse
    from scipy.sparse.linalg import splu

    H, W = mask.shape
    idx = np.flatnonzero(mask)
    n = len(idx)
    if n == H * W:
        return np.zeros((n, img.shape[2]))
    pos = np.full(H * W, -1)
    pos[idx] = np.arange(n)
    r, c = np.divmod(idx, W)
    rows, cols = [], []
    diag = np.zeros(n)
    rhs = np.zeros((n, img.shape[2]))
    flat = img.reshape(H * W, -1).astype(np.float64)
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        rr, c2 = r + dr, (c + dc) % W
        ok = (rr >= 0) & (rr < H)
        diag[ok] += 1
        nb = rr[ok] * W + c2[ok]
        inside = pos[nb] >= 0
        src = np.nonzero(ok)[0]
        rows.append(src[inside])
        cols.append(pos[nb[inside]])
        np.add.at(rhs, src[~inside], flat[nb[~inside]])
    rows.append(np.arange(n))
    cols.append(np.arange(n))
    vals = np.concatenate([-np.ones(len(np.concatenate(rows[:-1]))), diag])
    A = sparse.csc_matrix((vals, (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    return splu(A).solve(rhs)


def grow_mask(m, grow: int = GROW) -> np.ndarray:
    """Dilate a lat-long mask ``(H, W)`` by ``grow`` pixels (8-neighbourhood), wrapping across the seam."""
    from scipy import ndimage

    if not grow or not m.any():
        return m
    H, W = m.shape
    rows = np.nonzero(m.any(1))[0]
    r0, r1 = max(rows[0] - grow, 0), min(rows[-1] + grow + 1, H)
    sub = m[r0:r1]
    pad = np.concatenate([sub[:, -grow:], sub, sub[:, :grow]], 1)
    pad = ndimage.binary_dilation(pad, _EIGHT, iterations=grow)
    out = m.copy()
    out[r0:r1] = pad[:, grow:-grow]
    return out


def disc_fit(pixels, radiance, H: int, W: int):
    """Second-moment fit of a light's pixels: ``(direction (3,), radius (rad), roundness, power (3,))``.

    ``c`` is the luminance x solid angle weighted mean direction; the weighted second moments of the
    pixel directions in the tangent plane at ``c`` plus a pixel's own footprint ``d^2 / 12`` per axis
    (``d = sqrt(pi / (H-1) x 2 pi sin(theta) / W)``: a sub-pixel sun gets about half a pixel) give the
    radius ``2 sqrt(mean eigenvalue)`` (exact for a uniform disc) and the roundness ``min / max``.
    ``power`` is the pixels' radiance x solid angle per channel."""
    row, col = np.divmod(np.asarray(pixels), W)
    d = sphere.latlong_to_direction((col + 0.5) / W, row / (H - 1))
    om = sphere.latlong_pixel_solid_angles(H, W)[row, 0]
    wgt = (np.asarray(radiance, np.float64) @ _LUMA) * om
    c = (d * wgt[:, None]).sum(0)
    c = c / np.linalg.norm(c) if np.linalg.norm(c) > 1e-12 else d[int(np.argmax(wgt))]
    a = np.array([0.0, 1.0, 0.0]) if abs(c[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(c, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(c, e1)
    x, y = d @ e1, d @ e2
    C = np.cov(np.stack([x, y]), aweights=wgt, bias=True) if len(x) > 1 and wgt.sum() > 0 else np.zeros((2, 2))
    theta = np.arccos(np.clip(c[1], -1, 1))
    dpx = np.sqrt((np.pi / (H - 1)) * (2 * np.pi * max(np.sin(theta), 1e-3) / W))
    ev = np.sort(np.linalg.eigvalsh(C)) + dpx ** 2 / 12
    power = (np.asarray(radiance, np.float64) * om[:, None]).sum(0)
    return c, float(2 * np.sqrt(ev.mean())), float(ev[0] / ev[1]), power


def is_disc(radius: float, roundness: float, H: int, *, max_radius: float = DISC_MAX_RADIUS) -> bool:
    """A light of a map with ``H`` rows is a disc when its radius is at most ``max(max_radius, 2
    pixels)`` and it is round, or so small (at most two pixels) that the map cannot show its shape."""
    px = np.pi / (H - 1)
    return radius <= max(max_radius, 2 * px) and (roundness >= DISC_MIN_ROUNDNESS or radius <= 2 * px)


def _peel(cur, pixels, grow):
    """A peak's excess over the harmonic fill of its surround, taken out of ``cur (H, W, 3)`` in place:
    ``(flat pixels, excess (k, 3))`` where it is non-zero."""
    H, W = cur.shape[:2]
    m = np.zeros(H * W, bool)
    m[pixels] = True
    m = grow_mask(m.reshape(H, W), grow)
    bg = harmonic_fill(cur, m)
    idx = np.flatnonzero(m)
    flat = cur.reshape(H * W, 3)
    ex = np.maximum(flat[idx] - np.maximum(bg, 0.0), 0.0)
    keep = (ex @ _LUMA) > 0
    flat[idx] -= ex
    return idx[keep], ex[keep]


def _take(cur, pixels, grow):
    """All of a light's pixels (grown), taken out of ``cur`` in place: ``(flat pixels, radiance (k, 3))``."""
    H, W = cur.shape[:2]
    m = np.zeros(H * W, bool)
    m[pixels] = True
    idx = np.flatnonzero(grow_mask(m.reshape(H, W), grow))
    flat = cur.reshape(H * W, 3)
    ex = flat[idx].copy()
    keep = (ex @ _LUMA) > 0
    flat[idx[keep]] = 0.0
    return idx[keep], ex[keep]


def split_sharp(img, *, min_contrast: float = MIN_CONTRAST, min_share: float = MIN_SHARE, max_area: float = MAX_AREA,
                max_lights: int = MAX_LIGHTS, grow: int = GROW, peaks: bool = True, discs: bool = True,
                disc_max_radius: float = DISC_MAX_RADIUS):
    """Split the sharp lights off a lat-long map ``img (H, 2H, 3)`` (module docstring).

    Returns ``(lights [SharpLight], remainder (H, W, 3) float32, info)``, largest power first;
    light + remainder = ``img`` (a disc keeps its pixels' power). ``info``: ``lights`` (per light:
    ``name``, ``kind``, ``pixels``, ``power_share``, ``solid_angle_sr``, ``radius_deg``,
    ``roundness``, ``direction``, ``contrast``, ``level_x_mean``), ``n_discs``, ``n_regions``,
    ``regions`` (the same list, its name before discs), ``sharp_power_share``, ``sharp_pixel_share``, ``dropped`` (lights beyond ``max_lights``, left in
    the remainder), ``seconds``.
    """
    t0 = time.perf_counter()
    img = np.asarray(img, np.float32)
    H, W = img.shape[:2]
    om = sphere.latlong_pixel_solid_angles(H, W)
    omf = om.ravel()
    Y = luminance(img.astype(np.float64))
    total = float((Y * om).sum())
    info = {"lights": [], "regions": [], "n_discs": 0, "n_regions": 0, "sharp_power_share": 0.0, "sharp_pixel_share": 0.0,
            "dropped": 0}
    if total <= 0:
        info["seconds"] = time.perf_counter() - t0
        return [], img.copy(), info
    nodes = component_tree(Y, om, min_share=min_share)
    sel = select_lights(Y, om, nodes, min_contrast=min_contrast, min_share=min_share, max_area=max_area,
                        peaks=peaks, disc_max_radius=disc_max_radius, grow=grow)
    peak = {i for i in sel if any(j != i and _is_ancestor(nodes, j, i) for j in sel)}
    cur = img.astype(np.float64)
    found = []   # (share, idx, radiance, node, is a disc)
    for i in sorted(sel, key=lambda i: -nodes[i].k):   # innermost first
        checkpoint()
        nd = nodes[i]
        idx, ex = (_peel if i in peak else _take)(cur, nd.pixels, grow)
        if len(idx) == 0:
            continue
        share = float((ex @ _LUMA * omf[idx]).sum() / total)
        d, radius, rnd, power = disc_fit(idx, ex, H, W)
        disc = is_disc(radius, rnd, H, max_radius=disc_max_radius)
        if share < min_share or (i in peak and not disc):
            cur.reshape(-1, 3)[idx] += ex   # too little left, or a peak that stays part of its light
            continue
        found.append((share, idx, ex, nd, discs and disc, (d, radius, rnd, power)))
    found.sort(key=lambda f: -f[0])
    for f in found[max_lights:]:
        cur.reshape(-1, 3)[f[1]] += f[2]
    info["dropped"] = max(0, len(found) - max_lights)
    lights = []
    for share, idx, ex, nd, disc, (d, radius, rnd, power) in found[:max_lights]:
        n = len(lights) + 1
        if disc:
            light = SharpLight.disc(d, radius=radius, power=power, name=f"disc {n}")
        else:
            order = np.argsort(idx)
            light = SharpLight("region", radiance=ex[order], name=f"region {n}", height=H, width=W, pixels=idx[order])
        lights.append(light)
        info["lights"].append({"name": light.name, "kind": light.kind, "pixels": int(len(idx)), "power_share": share,
                               "solid_angle_sr": float(omf[idx].sum()), "radius_deg": float(np.rad2deg(radius)),
                               "roundness": rnd, "direction": [round(float(x), 4) for x in d],
                               "contrast": float(nd.contrast), "level_x_mean": float(nd.level * 4 * np.pi / total)})
    info["regions"] = info["lights"]   # 0.1's name for the list (then all lights were regions)
    info["n_discs"] = sum(x.kind == "disc" for x in lights)
    info["n_regions"] = len(lights) - info["n_discs"]
    info["sharp_power_share"] = float(sum(e["power_share"] for e in info["lights"]))
    info["sharp_pixel_share"] = float(sum(e["pixels"] for e in info["lights"]) / (H * W))
    info["seconds"] = time.perf_counter() - t0
    return lights, np.maximum(cur, 0.0).astype(np.float32), info


def _is_ancestor(nodes, a: int, b: int) -> bool:
    """Node ``a`` is an ancestor of node ``b``."""
    p = nodes[b].parent
    while p >= 0:
        if p == a:
            return True
        p = nodes[p].parent
    return False


def describe(info: dict) -> str:
    """One line for a person: what :func:`split_sharp` kept (count by kind, power share, pixel share)."""
    if not info.get("lights"):
        return "no sharp light (the whole map is fitted with L-SRBFs)"
    return (f"{info['n_regions']} region(s) and {info['n_discs']} disc(s) holding {100 * info['sharp_power_share']:.1f} % "
            f"of the power, {100 * info['sharp_pixel_share']:.2f} % of the pixels")


def light_line(e: dict) -> str:
    """One line for one light of ``info["lights"]`` (its kind, share of the power and size)."""
    size = (f"radius {e['radius_deg']:.2f} deg" if e["kind"] == "disc"
            else f"{e['pixels']} pixels, {e['solid_angle_sr']:.4f} sr ({100 * e['solid_angle_sr'] / (4 * np.pi):.2f} % "
                 "of the sphere)")
    return f"{e['name']}: {100 * e['power_share']:.1f} % of the power, {size}, direction {e['direction']}"
