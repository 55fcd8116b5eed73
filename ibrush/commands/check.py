"""``ibrush check CHECKS.toml [--out DIR] [--cache DIR|URL]``: validation cases with error bounds,
for CI (docs/ci.md).

Each case (:mod:`validation.checkfile`) is validated like ``ibrush validate`` (PRT against Mitsuba,
:func:`validation.report.evaluate`) and its bounds checked (:mod:`validation.bounds`). Writes
``DIR/CASE/{compare.png,report.json,report.md}``, ``DIR/junit.xml`` and ``DIR/summary.md``
(:mod:`validation.cireport`); prints one line per case.

Exit codes: 0 every bound holds; 1 a bound is exceeded, not measurable, or the reference is too
noisy to decide it, or a case could not be run (reported as a JUnit ``<error>``; the other cases
still run); 2 bad input (nothing rendered, nothing written).

Mitsuba references are cached by content (:mod:`validation.refcache`) in ``--cache``, else
``$IBRUSH_REFERENCE_CACHE``, else ``references/`` under the ibrush cache folder; the folder is kept under
``$IBRUSH_CACHE_LIMIT`` (default 10 GiB) by deleting the least recently used references (:mod:`ibrush.core.store`).
"""
from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path


def _line(case, verdicts, seconds, made) -> str:
    from validation.bounds import fmt

    status = ("PASS" if all(v.holds for v in verdicts) else
              "NOISY" if all(v.status in ("pass", "noisy") for v in verdicts) else "FAIL")
    parts = []
    for v in verdicts:
        if v.status == "noisy":
            parts.append(f"{v.bound} {fmt(v.measured, v.unit)} vs {fmt(v.limit, v.unit)} NOISY (reference noise "
                         f"{fmt(v.noise, v.unit)} >= half the bound" + (f"; use spp >= {v.spp_needed}"
                                                                        if v.spp_needed else "") + ")")
        elif v.status == "unmeasured":
            parts.append(f"{v.bound} not measured ({v.details.get('reason', 'n/a')})")
        else:
            parts.append(f"{v.bound} {fmt(v.measured, v.unit)} {'<=' if v.holds else '>'} {fmt(v.limit, v.unit)}"
                         + (f" (noise {fmt(v.noise, v.unit)})" if v.noise is not None else ""))
    refs = "references cached" if made["rendered"] == 0 else f"{made['rendered']} Mitsuba renders"
    return f"{status:<5} {case.name}: " + "; ".join(parts) + f"  [{seconds:.1f} s, {refs}]"


def run_case(case, cache, out_dir: Path, figures=None):
    """Evaluate one case with the reference cache; returns ``(evaluation, verdicts, seconds, made, figure)``.
    ``figures``: an executor that draws the case's ``compare.png`` (:func:`validation.report.compare_figure`) while
    the caller goes on (``figure`` is its future); without one it is drawn here (``figure`` is ``None``)."""
    from validation import refcache
    from validation.bounds import check_bounds
    from validation.reference import RENDER_COUNTS
    from validation.report import compare_figure, evaluate, write_report

    from ..engine.pipeline import engine_for

    t0 = time.perf_counter()
    before = dict(cache.stats) if cache is not None else {}
    renders_before = sum(RENDER_COUNTS.values())
    p = case.prt
    eng = engine_for(case.scene, t_count=p.get("t_srbfs"), transfer_resolution=p.get("transfer_resolution"),
                     projection=p.get("projection"), visibility_resolution=p.get("visibility_resolution"),
                     progress=False)
    inp = case.inputs
    with refcache.use(cache):
        ev = evaluate(case.scene, inp.lighting, camera=case.camera, engine=eng, spp=case.spp, seeds=case.seeds,
                      vertex_spp=case.vertex_spp, tonemap=inp.tonemap, strokes=inp.strokes, source=inp.source,
                      stroke_spp=case.stroke_spp)
        verdicts = check_bounds(ev, case.bounds, strokes={"scene": case.scene, "lighting": inp.lighting,
                                                          "strokes": inp.strokes, "seeds": case.seeds,
                                                          "stroke_spp": case.stroke_spp})
    now = dict(cache.stats) if cache is not None else {}
    made = {"cached": now.get("hits", 0) - before.get("hits", 0),  # cache entries read
            "rendered": sum(RENDER_COUNTS.values()) - renders_before}  # Mitsuba renders made
    seconds = time.perf_counter() - t0
    ev.summary["input"] = {"kind": inp.kind, "source": inp.source}
    ev.summary["check"] = {"case": case.name, "description": case.description, "scene": case.scene_spec,
                           "lighting": case.lighting_spec, "settings": case.settings,
                           "passed": all(v.holds for v in verdicts), "bounds": [v.to_dict() for v in verdicts],
                           "references": made, "seconds": round(seconds, 3)}
    paths = write_report(ev, out_dir / case.name, figure=figures is None)
    figure = None if figures is None else figures.submit(compare_figure, ev, paths["compare"])
    return ev, verdicts, seconds, made, figure


def _warm_figures() -> None:
    """Import what :func:`validation.report.compare_figure` draws with (matplotlib: ~0.5 s), in the figure thread
    while the first case runs."""
    import matplotlib.figure  # noqa: F401
    import matplotlib.ticker  # noqa: F401


def _error(case, exc, seconds, out: Path, light):
    """The :class:`~validation.cireport.CaseResult` of a case that could not run (printed as an ERROR line)."""
    from validation.bounds import error_verdict
    from validation.cireport import CaseResult

    v = error_verdict(exc)
    print(f"ERROR {case.name}: {v.message}  [{seconds:.1f} s]", flush=True)
    return CaseResult(case.name, [v], seconds, out / case.name, case.description, case.scene_spec, light)


def cmd_check(args):
    from validation import refcache
    from validation.checkfile import load_checks
    from validation.cireport import CaseResult, junit_xml, summary_markdown

    from ..core.backend import start_in_background
    from ..core.cache import atomic_write
    from ..core.errors import IbrushError

    t0 = time.perf_counter()
    start_in_background()  # Mitsuba (every case renders through it) while the check file's scenes are read
    cases = load_checks(args.checks)
    if args.only:
        names = {c.name for c in cases}
        bad = [n for n in args.only if n not in names]
        if bad:
            raise IbrushError(f"no case named {bad[0]!r} (cases: {', '.join(sorted(names))})", field="--only")
        cases = [c for c in cases if c.name in set(args.only)]
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise IbrushError("exists and is not a folder", file=out, field="--out")
    cache = None
    if not args.no_cache:
        try:
            cache = refcache.ReferenceCache(args.cache)
        except Exception as exc:  # an unusable folder or URL
            raise IbrushError(f"cannot use the reference cache ({exc})", file=args.cache, field="--cache") from None
    results, drawing = [], []
    # each case's comparison figure is drawn in one thread while the next case runs (matplotlib holds the GIL,
    # the cases' Mitsuba renders and numpy mostly do not); a figure that fails makes its case an error
    with ThreadPoolExecutor(1, thread_name_prefix="check figures") as figures:
        figures.submit(_warm_figures)
        for case in cases:
            light = case.inputs.lighting.name or case.inputs.source
            t_case = time.perf_counter()
            try:
                ev, verdicts, seconds, made, figure = run_case(case, cache, out, figures)
            except Exception as exc:  # a case that cannot run is reported (JUnit <error>), the others still run
                seconds = time.perf_counter() - t_case
                results.append(_error(case, exc, seconds, out, light))
                continue
            print(_line(case, verdicts, seconds, made), flush=True)
            results.append(CaseResult(case.name, verdicts, seconds, out / case.name, case.description,
                                      case.scene_spec, light, made, ev.summary["reference"]["noise"]))
            drawing.append((len(results) - 1, case, figure, light))
        for i, case, job, light in drawing:
            try:
                job.result()
            except Exception as exc:  # noqa: BLE001 - as a case that cannot run
                results[i] = _error(case, exc, results[i].seconds, out, light)
    junit = Path(args.junit) if args.junit else out / "junit.xml"
    summary = Path(args.summary) if args.summary else out / "summary.md"
    title = Path(args.checks).name
    atomic_write(junit, junit_xml(results, title))
    cache_line = cache.summary() if cache is not None else "cache off"
    atomic_write(summary, summary_markdown(results, title=title, summary_dir=summary.parent, cache_line=cache_line))
    atomic_write(out / "results.json", json.dumps(
        {"checks": str(args.checks), "passed": all(r.status == "pass" for r in results),
         "cases": [{"name": r.name, "status": r.status, "seconds": round(r.seconds, 3), "references": r.references,
                    "bounds": [v.to_dict() for v in r.verdicts]} for r in results]}, indent=2, default=str))
    npass = sum(r.status == "pass" for r in results)
    print(f"{npass} of {len(results)} cases pass; Mitsuba references: {cache_line}; "
          f"{time.perf_counter() - t0:.1f} s. JUnit: {junit}, summary: {summary}")
    return 0 if npass == len(results) else 1


def register(sub):
    p = sub.add_parser("check", help="run validation cases with error bounds (CI: exit 1 when a bound is exceeded)",
                       description="Run the cases of CHECKS.toml (PRT vs Mitsuba with error bounds). Exit 0: every "
                                   "bound holds; 1: a bound is exceeded or the reference is too noisy to decide; "
                                   "2: bad input, nothing written. See docs/ci.md.")
    p.add_argument("checks", help="the CHECKS.toml file (docs/ci.md, scenes/checks.toml)")
    p.add_argument("--out", default="ibrush-check", help="output folder: one folder per case, junit.xml, summary.md "
                                                         "(default: ./ibrush-check)")
    p.add_argument("--cache", default=None, help="reference cache folder or fsspec URL (default: "
                                                 "$IBRUSH_REFERENCE_CACHE or references/ in the ibrush cache; "
                                                 "kept under $IBRUSH_CACHE_LIMIT, default 10G)")
    p.add_argument("--no-cache", action="store_true", help="render every reference, store nothing")
    p.add_argument("--junit", default=None, help="JUnit XML file (default: OUT/junit.xml)")
    p.add_argument("--summary", default=None, help="markdown summary file (default: OUT/summary.md)")
    p.add_argument("--only", nargs="+", metavar="CASE", help="run only these cases")
    p.set_defaults(func=cmd_check)
