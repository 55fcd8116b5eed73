"""Error bounds on a validation (:class:`validation.report.Evaluation`) and their verdicts.

Used by ``ibrush check`` (bounds from a CHECKS.toml) and ``ibrush validate`` (``--max-error``
and the like). A bound is a name from :data:`KINDS` and a limit; the measured number it limits:

==============================  ===========  ================================================
bound                           unit         measured number (``report.json`` path)
==============================  ===========  ================================================
``rel_rmse``                    fraction     object-pixel relRMSE (``image.rel_rmse``)
``rel_rmse_noise_corrected``    fraction     the same with the reference noise taken out
``shadow_rel_rmse``             fraction     relRMSE over the shadow region (``image.shadow``)
``highlight_rel_rmse``          fraction     relRMSE over the highlight region
``vertex_rel_rmse``             fraction     relRMSE over the visible vertices (``vertices``)
``vertex_rel_rmse_noise_corrected`` fraction the same with the reference noise taken out
``shadow_ratio``                fraction     ``|ratio_prt / ratio_ref - 1|`` of the shadow check
``highlight_offset_px``         pixels       highlight position offset of the highlight check
``highlight_peak``              fraction     ``|peak_prt / peak_ref - 1|`` of the highlight check
``stroke_delta_e``              CIEDE2000    max over the consistent strokes, painted vs Mitsuba
==============================  ===========  ================================================

Fractions are written ``"3%"`` or ``0.03``. A bound holds when ``measured <= limit``.

**Honest bounds.** Every bound carries the reference's own noise on the same measure: the noise
of the averaged two-seed reference over the same pixels / vertices for the relRMSE bounds; for
the shadow-ratio and highlight checks half the value the check gives between the reference's two
renders; for ``stroke_delta_e`` the largest, over the consistent strokes, of half the CIEDE2000
between the stroke colours of the two seeds (given the ``strokes`` context of
:func:`check_bounds`; the per-seed colours come from the reference cache when one is in use) (the check of the reference against itself; half, because the
averaged reference has 1/sqrt 2 of one render's noise and the difference of two renders sqrt 2 of
it). When ``noise >= limit / 2`` the measurement cannot tell a pass from a fail: the verdict is
``noisy`` (it counts as not holding) and :func:`spp_needed` suggests the spp at which the noise
is a third of the limit, from ``noise ~ 1 / sqrt(spp)``.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ibrush.core.errors import IbrushError

from . import checks
from .boundkinds import KINDS  # noqa: F401  (re-exported: name -> (what is measured, unit))
from .report import GROUND_PARTS, ciede2000_display, stroke_colors

#: ``shadow_ratio = true`` / ``highlight = true`` in a CHECKS.toml mean these limits
DEFAULT_SHADOW_RATIO = 0.10
DEFAULT_HIGHLIGHT = {"highlight_offset_px": 2.0, "highlight_peak": 0.10}
#: a measurement is inconclusive when the reference noise is at least this fraction of the limit
NOISE_FRACTION = 0.5
#: spp_needed aims at a noise of this fraction of the limit
TARGET_NOISE_FRACTION = 1 / 3


@dataclass
class Bound:
    name: str
    limit: float

    @property
    def label(self) -> str:
        return KINDS[self.name][0]

    @property
    def unit(self) -> str:
        return KINDS[self.name][1]

    def needs_vertices(self) -> bool:
        return self.name.startswith("vertex_")


@dataclass
class Verdict:
    """One bound checked: ``status`` is ``pass``, ``fail``, ``noisy`` (reference too noisy to
    decide), ``unmeasured`` (the measure does not apply, e.g. no shadow region) or ``error`` (the
    case could not be run: :func:`error_verdict`)."""

    bound: str
    label: str
    unit: str
    limit: float
    measured: float | None
    noise: float | None
    status: str
    message: str
    spp_needed: int | None = None
    details: dict = field(default_factory=dict)

    @property
    def holds(self) -> bool:
        return self.status == "pass"

    def to_dict(self) -> dict:
        return asdict(self)


def fmt(value, unit: str) -> str:
    """``2.41%`` / ``1.3 px`` / ``2.05`` (CIEDE2000); ``n/a`` for missing or NaN."""
    if value is None or not np.isfinite(value):
        return "n/a"
    if unit == "fraction":
        return f"{value:.2%}"
    if unit == "px":
        return f"{value:.2f} px"
    return f"{value:.2f}"


# --------------------------------------------------------------------------- parsing
def parse_limit(name: str, value, *, file=None, field=None) -> float:
    """A limit from a TOML / command-line value: ``"3%"``, ``0.03`` (fractions), ``2`` (px, ΔE)."""
    field = field or name
    unit = KINDS[name][1]
    if isinstance(value, bool):
        raise IbrushError("must be a number" + (" or a percentage like \"3%\"" if unit == "fraction" else ""),
                          file=file, field=field)
    if isinstance(value, str):
        s = value.strip()
        if unit == "fraction" and s.endswith("%"):
            try:
                v = float(s[:-1]) / 100.0
            except ValueError:
                raise IbrushError(f"not a percentage: {value!r}", file=file, field=field) from None
        else:
            try:
                v = float(s)
            except ValueError:
                raise IbrushError(f"not a number: {value!r}" + (" (write a percentage like \"3%\")"
                                                                if unit == "fraction" else ""),
                                  file=file, field=field) from None
    elif isinstance(value, (int, float)):
        v = float(value)
    else:
        raise IbrushError(f"must be a number, got {type(value).__name__}", file=file, field=field)
    if not math.isfinite(v) or v <= 0:
        raise IbrushError(f"must be positive and finite, got {value!r}", file=file, field=field)
    if unit == "fraction" and not (isinstance(value, str) and value.strip().endswith("%")) and v >= 1:
        raise IbrushError(f"{value!r} is not a fraction below 1: write \"{v:g}%\" for a percentage",
                          file=file, field=field)
    return v


def parse_bounds(table, *, file=None, prefix: str = "bounds") -> list[Bound]:
    """The bounds of a ``[case.bounds]`` table. ``shadow_ratio = true`` means 10 %;
    ``highlight = true`` (or ``{max_offset_px = 2, peak_tolerance = "10%"}``) means the two
    highlight bounds."""
    if not isinstance(table, dict) or not table:
        raise IbrushError("give at least one bound (known: " + ", ".join(list(KINDS) + ["highlight"]) + ")",
                          file=file, field=prefix)
    out = []
    for k, v in table.items():
        f = f"{prefix}.{k}"
        if k == "highlight":
            if v is True:
                out += [Bound(n, lim) for n, lim in DEFAULT_HIGHLIGHT.items()]
            elif isinstance(v, dict):
                extra = set(v) - {"max_offset_px", "peak_tolerance"}
                if extra:
                    raise IbrushError(f"unknown key {sorted(extra)[0]!r} (known: max_offset_px, peak_tolerance)",
                                      file=file, field=f)
                out.append(Bound("highlight_offset_px", parse_limit(
                    "highlight_offset_px", v.get("max_offset_px", DEFAULT_HIGHLIGHT["highlight_offset_px"]),
                    file=file, field=f"{f}.max_offset_px")))
                out.append(Bound("highlight_peak", parse_limit(
                    "highlight_peak", v.get("peak_tolerance", DEFAULT_HIGHLIGHT["highlight_peak"]),
                    file=file, field=f"{f}.peak_tolerance")))
            else:
                raise IbrushError("must be true or a table {max_offset_px = 2, peak_tolerance = \"10%\"}",
                                  file=file, field=f)
            continue
        if k not in KINDS:
            raise IbrushError(f"unknown bound (known: {', '.join(list(KINDS) + ['highlight'])})", file=file,
                              field=f)
        if k == "shadow_ratio" and v is True:
            v = DEFAULT_SHADOW_RATIO
        out.append(Bound(k, parse_limit(k, v, file=file, field=f)))
    names = [b.name for b in out]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise IbrushError(f"bound {sorted(dup)[0]!r} given twice", file=file, field=prefix)
    return out


# --------------------------------------------------------------------------- measuring
def spp_needed(spp: int, noise: float, limit: float) -> int:
    """spp (a power of two) at which ``noise ~ 1/sqrt(spp)`` falls to a third of ``limit``."""
    target = TARGET_NOISE_FRACTION * limit
    need = spp * (noise / target) ** 2
    return int(2 ** math.ceil(math.log2(max(need, 1.0))))


def _stroke_noise(ev, context):
    """Half the largest CIEDE2000 between the two seeds' colours of a consistent stroke, and the spp."""
    st = ev.summary["strokes"]
    strokes = [k for k in context["strokes"] if getattr(k, "enabled", True)]
    seeds, spp = context["seeds"], context["stroke_spp"]
    runs = [stroke_colors(context["scene"], context["lighting"], strokes, spp=spp, seeds=(sd, sd)) for sd in seeds]
    worst = 0.0
    for rec, a, b in zip(st["per_stroke"], runs[0], runs[1]):
        if rec.get("consistent") and "delta_e" in rec and a[0] is not None and b[0] is not None:
            worst = max(worst, float(ciede2000_display(a[0][None], b[0][None], ev.tonemap)[0]) / 2)
    return worst, spp


def _measure(ev, b: Bound, context=None):
    """``(measured, noise, spp, details)`` of bound ``b`` on an evaluation."""
    s = ev.summary
    im = s["image"]
    ref_spp = s["reference"]["spp"]
    noise = s["reference"]["noise"]
    n = b.name
    if n == "rel_rmse":
        return im["rel_rmse"], noise, ref_spp, {}
    if n == "rel_rmse_noise_corrected":
        return im["rel_rmse_noise_corrected"], noise, ref_spp, {}
    if n in ("shadow_rel_rmse", "highlight_rel_rmse"):
        reg = im.get(n.split("_")[0])
        if not reg or not reg.get("n_pixels"):
            return None, None, ref_spp, {"reason": f"no {n.split('_')[0]} region in this image"}
        return reg["rel_rmse"], reg.get("reference_noise"), ref_spp, {"n_pixels": reg["n_pixels"]}
    if n.startswith("vertex_rel_rmse"):
        v = s.get("vertices")
        if not v:
            return None, None, None, {"reason": "no per-vertex reference (vertex_spp = 0)"}
        key = "rel_rmse_noise_corrected" if n.endswith("noise_corrected") else "rel_rmse"
        return v[key], v["reference"]["noise"], v["reference"]["spp"], {"n_visible": v["reference"]["n_visible"]}
    if n == "shadow_ratio":
        c = _shadow_check(ev)
        if c is None or not c["applicable"]:
            why = "the scene has no ground part (plane / ground / floor)" if c is None else (
                f"no clear cast shadow ({c['shadow_pixels']} shadow, {c['surround_pixels']} surround pixels)")
            return None, None, ref_spp, {"reason": why, **(c or {})}
        return abs(c["relative_difference"]), c["noise"], ref_spp, c
    if n in ("highlight_offset_px", "highlight_peak"):
        c = _highlight_check(ev)
        if n == "highlight_offset_px":
            return c["offset_px"], c["noise_offset_px"], ref_spp, c
        return abs(c["peak_ratio"] - 1), c["noise_peak"], ref_spp, c
    if n == "stroke_delta_e":
        st = s.get("strokes")
        if not st or not st.get("n_measured"):
            return None, None, None, {"reason": "no consistent stroke was measured (the lighting is not a session "
                                                "with strokes, or every stroke is inconsistent / faces away)"}
        noise, spp = _stroke_noise(ev, context) if context else (None, None)
        return st["max_delta_e"], noise, spp, {k: st[k] for k in ("n_measured", "n_inconsistent", "mean_delta_e")}
    raise KeyError(n)


def _ground_index(ev):
    names = list(ev.summary.get("materials", {}))  # the scene's parts, in order
    gi = next((i for i, nm in enumerate(names) if nm in GROUND_PARTS), None)
    return gi if gi is not None and len(names) > 1 else None


def _shadow_check(ev):
    if "shadow_ratio_check" in ev.arrays:
        return ev.arrays["shadow_ratio_check"]
    gi = _ground_index(ev)
    if gi is None:
        return None
    geo, blocked = ev.arrays["geometry"], ev.arrays["blocked"]
    c = checks.shadow_ratio_check(ev.prt_rgb, ev.ref.rgb, geo, blocked, ev.obj, gi)
    shadow, surround = checks.shadow_regions(geo, blocked, ev.obj, gi)
    r0, r1 = (checks.shadow_ratio(r[..., :3], shadow, surround) for r in ev.ref.renders)
    c["noise"] = float(abs(r0 / r1 - 1) / 2) if np.isfinite(r0) and np.isfinite(r1) and r1 > 0 else float("nan")
    ev.arrays["shadow_ratio_check"] = c
    return c


def _highlight_check(ev):
    if "highlight_check" in ev.arrays:
        return ev.arrays["highlight_check"]
    c = checks.highlight_check(ev.prt_rgb, ev.ref.rgb, ev.obj)
    self_c = checks.highlight_check(ev.ref.renders[0][..., :3], ev.ref.renders[1][..., :3], ev.obj)
    c["noise_offset_px"] = self_c["offset_px"] / 2
    c["noise_peak"] = abs(self_c["peak_ratio"] - 1) / 2
    ev.arrays["highlight_check"] = c
    return c


def check_bounds(ev, bounds: list[Bound], strokes: dict | None = None) -> list[Verdict]:
    """A :class:`Verdict` per bound (module docstring). ``strokes``: ``{"scene", "lighting",
    "strokes", "seeds", "stroke_spp"}`` of the evaluation, for the noise of ``stroke_delta_e``."""
    out = []
    for b in bounds:
        measured, noise, spp, details = _measure(ev, b, strokes)
        u = b.unit
        measured = None if measured is None or not np.isfinite(measured) else float(measured)
        noise = None if noise is None or not np.isfinite(noise) else float(noise)
        need = None
        if measured is None:
            status = "unmeasured"
            msg = f"{b.label}: not measured ({details.get('reason', 'n/a')}); bound {fmt(b.limit, u)}"
        elif noise is not None and noise >= NOISE_FRACTION * b.limit:
            status = "noisy"
            need = spp_needed(spp, noise, b.limit) if spp else None
            msg = (f"{b.label} {fmt(measured, u)} vs bound {fmt(b.limit, u)}: inconclusive, the reference noise "
                   f"{fmt(noise, u)} is at least half the bound"
                   + (f"; render the reference with spp >= {need} (now {spp})" if need else ""))
        elif measured <= b.limit:
            status = "pass"
            msg = f"{b.label} {fmt(measured, u)} <= bound {fmt(b.limit, u)}" + (
                f" (reference noise {fmt(noise, u)})" if noise is not None else "")
        else:
            status = "fail"
            msg = f"{b.label} {fmt(measured, u)} > bound {fmt(b.limit, u)}" + (
                f" (reference noise {fmt(noise, u)})" if noise is not None else "")
        out.append(Verdict(b.name, b.label, u, b.limit, measured, noise, status, msg, need,
                           {k: v for k, v in details.items() if isinstance(v, (int, float, str, bool, list))}))
    return out


def error_verdict(exc: BaseException) -> Verdict:
    """The verdict of a case that raised ``exc`` instead of running (bound name ``run``)."""
    msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else ""
    return Verdict("run", "case run", "", float("nan"), None, None, "error",
                   f"could not run the case: {type(exc).__name__}" + (f": {msg}" if msg else ""),
                   details={"exception": type(exc).__name__})


def own_check_verdicts(summary: dict) -> list[Verdict]:
    """The report's own checks (``summary["checks"]``: shadow ratio, highlight, with their default
    tolerances) as verdicts; checks that do not apply are left out."""
    out = []
    for c in summary.get("checks", []):
        if c.get("passed") is None:
            continue
        if c["check"] == "shadow_ratio":
            m = abs(c["relative_difference"])
            out.append(Verdict("shadow_ratio", KINDS["shadow_ratio"][0], "fraction", c["tolerance"], m, None,
                               "pass" if c["passed"] else "fail",
                               f"shadow ratio check: {fmt(m, 'fraction')} {'<=' if c['passed'] else '>'} tolerance "
                               f"{fmt(c['tolerance'], 'fraction')}"))
        elif c["check"] == "highlight":
            msg = (f"highlight check: offset {c['offset_px']:.2f} px (bound {c['max_offset_px']:g} px), peak ratio "
                   f"{c['peak_ratio']:.3f} (tolerance {c['peak_tolerance']:.0%})")
            out.append(Verdict("highlight", "highlight check", "px", c["max_offset_px"], c["offset_px"], None,
                               "pass" if c["passed"] else "fail", msg))
    return out
