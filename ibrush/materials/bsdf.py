"""Materials: Mitsuba BSDF dicts, validated, and tabulated once for the PRT engine.

A material is a Mitsuba BSDF dict exactly as Mitsuba takes it (``{"type": "roughplastic",
"alpha": 0.3, ...}``); the reference renderer loads the same dict, so engine and reference
agree on the material by construction.

Tabulation (:func:`tabulate`): the isotropic BRDF ``R(w_i, w_o)`` (cosine EXCLUDED; Mitsuba's
``bsdf.eval`` includes ``cos(theta_o)`` and we divide it out) is sampled through Mitsuba's own
``bsdf.eval`` on the half/difference grid of :mod:`ibrush.materials.brdftable` (the module both this one
and :mod:`ibrush.materials.merl` build their :class:`~ibrush.materials.brdftable.BRDFTable` from). Measured lookup
error against ``bsdf.eval`` is measured by :func:`tabulation_error` and asserted in
``tests/test_engine.py`` (``test_tabulated_bsdf_matches_mitsuba_eval``).
"""
from __future__ import annotations

import copy
import hashlib
import importlib.metadata
import json

import numpy as np

from ..core.backend import mitsuba
from ..core.cache import memoize
from ..core.errors import IbrushError
from ..core.store import cached_arrays, content_key, derived_store
from .brdftable import (
    TABLE_SHAPE,
    BRDFTable,
    eval_mitsuba,
    local_from_half_diff,
    random_hemisphere_pairs,
)
from .merl import load_merl_table, register_plugin, validate_merl_spec

SUPPORTED_TYPES = ("diffuse", "roughconductor", "roughplastic", "principled", "twosided", "merl")


def bsdf_key(bsdf: dict) -> str:
    return hashlib.sha256(json.dumps(bsdf, sort_keys=True, default=str).encode()).hexdigest()[:16]


def validate_bsdf(bsdf, *, file=None, field="material") -> None:
    """Raise :class:`IbrushError` unless ``bsdf`` is a supported Mitsuba BSDF dict that loads."""
    if not isinstance(bsdf, dict) or "type" not in bsdf:
        raise IbrushError("a material must be a table with a 'type' (a Mitsuba BSDF)", file=file, field=field)
    t = bsdf["type"]
    if t not in SUPPORTED_TYPES:
        raise IbrushError(f"unknown material type '{t}' (supported: {', '.join(SUPPORTED_TYPES)})", file=file,
                          field=f"{field}.type")
    if t == "twosided":
        inner = {k: v for k, v in bsdf.items() if k != "type"}
        if len(inner) != 1:
            raise IbrushError("a twosided material wraps exactly one BSDF", file=file, field=field)
        if table_stored(bsdf):
            return
        validate_bsdf(next(iter(inner.values())), file=file, field=f"{field}.{next(iter(inner))}")
        return
    if t == "merl":
        validate_merl_spec(bsdf, file=file, field=field)
    elif table_stored(bsdf):
        return
    try:
        load_bsdf(bsdf)
    except IbrushError:
        raise
    except Exception as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise IbrushError(f"Mitsuba refused the material: {msg}", file=file, field=field) from None


def table_stored(bsdf: dict) -> bool:
    """Whether the BRDF table of ``bsdf`` (an analytic BSDF: no MERL inside) is in the content store, i.e. this
    Mitsuba has loaded exactly this dict before (:func:`tabulate` loads it to make the table, and the table's
    key holds the dict and Mitsuba's version). :func:`validate_bsdf` skips starting Mitsuba for such a dict:
    a warm start validates its materials without Mitsuba's start-up (issue 26); the table is verified when read."""
    if _contains_type(bsdf, "merl"):
        return False
    try:
        return derived_store().exists("brdf-table", _table_key(bsdf), "npz")
    except Exception:  # noqa: BLE001 - an unreadable cache folder: validate through Mitsuba as without one
        return False


def _table_key(bsdf: dict) -> str:
    return content_key({"brdf-table": TABLE_FORMAT, "bsdf": bsdf, "shape": TABLE_SHAPE, "mitsuba": _mitsuba_version()})


def load_bsdf(bsdf: dict):
    """The Mitsuba BSDF object for a dict (registering ibrush's Python plugins first)."""
    mi = mitsuba()
    if _contains_type(bsdf, "merl"):
        register_plugin()
    return mi.load_dict(copy.deepcopy(bsdf))


def _contains_type(d, t):
    if isinstance(d, dict):
        return d.get("type") == t or any(_contains_type(v, t) for v in d.values())
    return False


def eval_bsdf(bsdf: dict, wi, wo) -> np.ndarray:
    """Mitsuba's ``bsdf.eval`` (BRDF x cos(theta_o)) for local-frame pairs ``(n, 3)``."""
    return eval_mitsuba(load_bsdf(bsdf), wi, wo)


#: BRDF tables kept in memory (17 MB each; an engine keeps its own)
TABLES_CACHED = 16
#: the version of a BRDF table entry in the content store (part of its key)
TABLE_FORMAT = 2


@memoize(TABLES_CACHED, key=bsdf_key)
def tabulate(bsdf: dict) -> BRDFTable:
    """Tabulate a BSDF through Mitsuba's ``bsdf.eval``: computed once per BSDF dict on a machine (the
    entry ``brdf-table/<key>.npz`` of :func:`ibrush.core.store.derived_store`, keyed by the dict, the
    table's shape and Mitsuba's version) and kept in this process (the :data:`TABLES_CACHED` most
    recently used; callers share the table)."""
    if bsdf.get("type") == "merl":
        return load_merl_table(bsdf["filename"], bool(bsdf.get("clamp_negative", False)))
    arrays, _, _ = cached_arrays("brdf-table", _table_key(bsdf), lambda: _tabulate_arrays(bsdf))
    return BRDFTable(arrays["data"], cell_centred=bool(arrays["cell_centred"]), lambertian=bool(arrays["lambertian"]),
                     components=(arrays["component_tables"], arrays["component_colors"]))


def _mitsuba_version() -> str:
    """The installed Mitsuba's version (from its package metadata: Mitsuba itself is not started)."""
    try:
        return importlib.metadata.version("mitsuba")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _tabulate_arrays(bsdf: dict) -> dict:
    """The BRDF table of an analytic BSDF as arrays: ``data`` (90, 90, 180, 3) float32 1/sr, ``cell_centred``,
    ``lambertian`` (0-d bools) and its :meth:`~BRDFTable.color_components` (``component_tables``, ``component_colors``)."""
    nh, nd, npd = TABLE_SHAPE
    th = ((np.arange(nh) + 0.5) / nh) ** 2 * (np.pi / 2)
    td = (np.arange(nd) + 0.5) / nd * (np.pi / 2)
    pd = (np.arange(npd) + 0.5) / npd * np.pi
    TH, TD, PD = np.meshgrid(th, td, pd, indexing="ij")
    wi, wo = local_from_half_diff(TH.ravel(), TD.ravel(), PD.ravel())
    f = eval_mitsuba(load_bsdf(bsdf), wi, wo)
    cos_o = wo[:, 2]
    ok = (cos_o > 1e-6) & (wi[:, 2] > 1e-6)
    brdf = np.where(ok[:, None], f / np.where(ok, cos_o, 1.0)[:, None], 0.0)
    data = brdf.reshape(nh, nd, npd, 3).astype(np.float32)
    # fill below-horizon cells (only reachable through interpolation) from the nearest valid theta_d
    valid = ok.reshape(nh, nd, npd)
    for i in range(nh):
        for k in range(npd):
            col = valid[i, :, k]
            if not col.all() and col.any():
                last = np.nonzero(col)[0].max()
                data[i, last + 1:, k] = data[i, last, k]
    flat = data.reshape(-1, 3)
    lambertian = bsdf.get("type") == "diffuse" and bool(np.allclose(flat, flat[:1], rtol=1e-5, atol=0))
    tables, colors = BRDFTable(data).color_components()  # the engine's split, an SVD of the 17 MB table: kept too
    return {"data": data, "cell_centred": np.array(True), "lambertian": np.array(lambertian),
            "component_tables": tables, "component_colors": colors}


def tabulation_error(bsdf: dict, n: int = 200_000, seed: int = 0, min_cos: float = 0.05) -> dict:
    """Relative error of the table against ``bsdf.eval`` on random hemisphere pairs.

    Pairs with both cosines above ``min_cos`` (the grazing edge of the table is a known weak
    spot); the error is ``|table - eval|`` summed over pairs and channels divided by the sum
    of ``eval`` (an L1 relative error, what matters for integrated radiance), plus the RMS
    relative error over pairs whose value exceeds 1 % of the maximum.
    """
    wi, wo = random_hemisphere_pairs(n, seed, min_cos)
    ref = eval_bsdf(bsdf, wi, wo)
    tab = tabulate(bsdf).eval_local(wi, wo)
    l1 = float(np.abs(tab - ref).sum() / max(ref.sum(), 1e-30))
    big = ref.sum(1) > 0.01 * ref.sum(1).max()
    rms = float(np.sqrt(np.mean(((tab[big] - ref[big]).sum(1) / ref[big].sum(1)) ** 2)))
    return {"l1_relative": l1, "rms_relative": rms, "pairs": n}
