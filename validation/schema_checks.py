"""schemathesis's own checks on every operation of the web app's schema (issue 27): no 5xx, the status
codes, content types, headers and response bodies the schema declares, and its positive-data check
(a request the schema allows is not refused).

    python -m validation.schema_checks [--examples 10] [--scene builtin:sphere]

Each operation gets ``--examples`` generated requests (hypothesis, derandomized: the same requests on
every run) on one ready session of ``--scene``, with the image exports under a 1e7 work budget as in
``tests/test_web_fuzz.py``. Prints one JSON object: the requests made, and per check (schemathesis's
code and title) the operations it failed on with the server's answer to the first failing request.
The positive-data check (ST202) also fails where the server refuses what no JSON Schema can state
(a stroke id that does not exist, a face outside this mesh, a camera whose origin is its target, an
unreadable upload, an export over the budget); those answers are listed so that a reader can tell
them from a schema that is looser than the server. Exits 1 when any other check fails.
"""
from __future__ import annotations

import argparse
import collections
import json
import re
import sys
import tempfile
import time
import warnings

import schemathesis
from hypothesis import HealthCheck, given, settings

from ibrush.web.catalog import SceneCatalog
from ibrush.web.server import create_app

with warnings.catch_warnings():  # starlette's notice about httpx vs httpx2
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

#: the positive-data check: it also fails where the server refuses what no JSON Schema can state (the
#: module docstring), so its failures are listed with the server's answers and do not fail the run
SEMANTIC = "ST202"


def _check_operation(op, sid: str, examples: int, calls, failures) -> None:
    """``examples`` generated requests of ``op`` on session ``sid``, every check of schemathesis's run
    on each; the first failing request's answer per check code kept in ``failures``."""

    @settings(max_examples=examples, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(op.as_strategy())
    def check(case):
        if "sid" in (case.path_parameters or {}):
            case.path_parameters["sid"] = sid
        calls[op.label] += 1
        try:
            case.call_and_validate()
        except BaseException as exc:  # schemathesis's FailureGroup is an exception group
            text = str(exc)
            answer = re.findall(r"`(\{.*?)`", text)
            for code in re.findall(r"- (ST\d+ [^\n]+)", text) or [type(exc).__name__]:
                failures[code].setdefault(op.label, answer[0][:300] if answer else text[:300])

    check()


def run(examples: int = 10, scene: str = "builtin:sphere") -> dict:
    failures: dict[str, dict[str, str]] = collections.defaultdict(dict)
    calls = collections.Counter()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ibrush-schema-") as root:
        app = create_app(SceneCatalog(), root, scene, export_work=1e7, action_seconds=300)
        schema = schemathesis.openapi.from_asgi("/openapi.json", app)
        with TestClient(app) as client:
            sid = client.post("/api/sessions", json={"scene": scene}).json()["id"]
            for _ in range(3000):
                st = client.get(f"/api/sessions/{sid}").json()
                if st.get("ready") and not (st.get("scene") or {}).get("refining"):
                    break
                if (st.get("progress") or {}).get("error"):
                    raise SystemExit(f"error: {scene}: {st['progress']['error']}")
                time.sleep(0.1)
            for result in schema.get_all_operations():
                _check_operation(result.ok(), sid, examples, calls, failures)
    other = {k: v for k, v in failures.items() if not k.startswith(SEMANTIC)}
    return {"scene": scene, "examples": examples, "operations": len(calls), "requests": sum(calls.values()),
            "seconds": round(time.perf_counter() - t0, 1), "failures": failures, "ok": not other}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=10)
    ap.add_argument("--scene", default="builtin:sphere")
    args = ap.parse_args(argv)
    res = run(args.examples, args.scene)
    print(json.dumps(res, indent=1, ensure_ascii=False))
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
