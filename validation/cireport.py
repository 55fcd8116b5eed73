"""Files for CI systems from ``ibrush check`` results: JUnit XML and a markdown summary.

A result is a :class:`CaseResult`: the case name, its verdicts (:class:`validation.bounds.Verdict`),
the seconds it took, where its report folder is, and what the reference cache did.

* JUnit XML (:func:`junit_xml`, Python's ``xml.etree``): one ``<testsuite>`` named after the
  CHECKS file, one ``<testcase classname=CASE name=BOUND>`` per case and bound; a bound that does
  not hold has a ``<failure>`` whose message carries the measured number and the bound
  (``type`` is ``bound-exceeded``, ``noisy-reference`` or ``unmeasured``).
* Markdown (:func:`summary_markdown`): a table of every case and bound, then per case its compare
  image (linked relative to the summary file) and reference noise. GitHub Actions shows it as the
  job summary when it is appended to ``$GITHUB_STEP_SUMMARY``.
"""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from .bounds import fmt

FAILURE_TYPES = {"fail": "bound-exceeded", "noisy": "noisy-reference", "unmeasured": "unmeasured", "error": "error"}


@dataclass
class CaseResult:
    name: str
    verdicts: list
    seconds: float
    folder: Path
    description: str = ""
    scene: str = ""
    lighting: str = ""
    references: dict = field(default_factory=dict)  # {"cached": cache entries read, "rendered": Mitsuba renders}
    noise: float | None = None

    @property
    def status(self) -> str:
        st = [v.status for v in self.verdicts]
        if "error" in st:
            return "error"
        return "pass" if all(s == "pass" for s in st) else "noisy" if "fail" not in st and "noisy" in st else "fail"


def junit_xml(results: list[CaseResult], suite_name: str) -> bytes:
    """JUnit XML of ``results`` (module docstring), UTF-8 bytes."""
    n = sum(len(r.verdicts) for r in results)
    nfail = sum(not v.holds and v.status != "error" for r in results for v in r.verdicts)
    nerr = sum(v.status == "error" for r in results for v in r.verdicts)
    total = sum(r.seconds for r in results)
    root = ET.Element("testsuites", name="ibrush check", tests=str(n), failures=str(nfail), errors=str(nerr),
                      time=f"{total:.3f}")
    suite = ET.SubElement(root, "testsuite", name=suite_name, tests=str(n), failures=str(nfail), errors=str(nerr),
                          skipped="0", time=f"{total:.3f}")
    for r in results:
        share = r.seconds / max(len(r.verdicts), 1)
        for v in r.verdicts:
            tc = ET.SubElement(suite, "testcase", classname=r.name, name=v.bound, time=f"{share:.3f}")
            if not v.holds:
                f = ET.SubElement(tc, "error" if v.status == "error" else "failure", type=FAILURE_TYPES[v.status],
                                  message=f"{r.name}: {v.message}")
                f.text = (f"case {r.name} ({r.scene} under {r.lighting}): {v.message}\n"
                          f"measured {fmt(v.measured, v.unit)}, bound {fmt(v.limit, v.unit)}, reference noise "
                          f"{fmt(v.noise, v.unit)}\nreport: {r.folder / 'report.json'}")
            out = ET.SubElement(tc, "system-out")
            out.text = f"{v.message}\nreport: {r.folder / 'report.md'}"
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def _cell(text: str) -> str:
    """Text safe inside a markdown table cell."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def _rel(path: Path, start: Path) -> str:
    try:
        return os.path.relpath(path, start).replace(os.sep, "/")
    except ValueError:
        return str(path)


def summary_markdown(results: list[CaseResult], *, title: str, summary_dir: Path, cache_line: str = "") -> str:
    """The markdown summary (module docstring); image links relative to ``summary_dir``."""
    npass = sum(r.status == "pass" for r in results)
    mark = {"pass": "✅ pass", "fail": "❌ FAIL", "noisy": "⚠️ noisy", "unmeasured": "❌ unmeasured",
            "error": "💥 error"}
    lines = [f"# ibrush check: {title}", "",
             f"**{npass} of {len(results)} cases pass** ({sum(r.seconds for r in results):.1f} s"
             + (f"; Mitsuba references: {cache_line}" if cache_line else "") + ").", "",
             "| case | measure | measured | bound | reference noise | result |", "|---|---|---:|---:|---:|---|"]
    for r in results:
        for k, v in enumerate(r.verdicts):
            lines.append(f"| {r.name if k == 0 else ''} | {_cell(v.label)} (`{v.bound}`) | {fmt(v.measured, v.unit)} | "
                         f"{fmt(v.limit, v.unit)} | {fmt(v.noise, v.unit)} | {mark[v.status]}"
                         + (f": spp ≥ {v.spp_needed} needed" if v.status == "noisy" and v.spp_needed else "") + " |")
    lines.append("")
    for r in results:
        lines += [f"## {r.name}: {mark[r.status]}", ""]
        if r.description:
            lines += [r.description, ""]
        lines += [f"{r.scene} under {r.lighting}; {r.seconds:.1f} s; references "
                  f"{r.references.get('cached', 0)} read from the cache, {r.references.get('rendered', 0)} Mitsuba renders. "
                  f"[report]({_rel(r.folder / 'report.md', summary_dir)}), "
                  f"[report.json]({_rel(r.folder / 'report.json', summary_dir)})", ""]
        for v in r.verdicts:
            if not v.holds:
                lines.append(f"- {v.message}")
        if r.status != "error":
            lines += ["", f"![{r.name}: PRT, Mitsuba, error]({_rel(r.folder / 'compare.png', summary_dir)})"]
        lines.append("")
    return "\n".join(lines)
