"""The long run of issue 23's stateful property test: random sequences of page operations (paint, grow,
drag, recolour, toggle, change brush, delete, rotate, key light, solver switch, env-map import, mask-group
edit, undo, redo) through the HTTP API on ``builtin:sphere``, and after every step the lighting (smooth
lobes and sharp lights) and stroke list the saved session derives by ``ibrush solve SESSION``'s path
equal the page's (relative 1e-6), undo / redo give the previous state exactly, and reopening from disk
gives the same state (the machine of ``tests/test_one_truth.py``, which runs it bounded in the suite).

    python -m validation.one_truth [--sequences 200] [--steps 20] [--database DIR] [--seed N]

Prints one line: sequences, steps, seconds and ``0 differences`` (or the failing sequence, which
hypothesis keeps in ``--database``, default ``tests/.hypothesis``, so the suite replays it), then how
often each operation ran (and how often the page refused it, leaving the session as it was).
``--seed`` fixes hypothesis's random stream (then hypothesis neither reads nor writes the database:
the seed itself replays a failure); runs split over processes take distinct seeds or databases."""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import hypothesis.core
from hypothesis.database import DirectoryBasedExampleDatabase

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the machine and the API helpers of the suite

from apptools import serve_app  # noqa: E402
from test_one_truth import OPERATIONS, SCENE, run_machine  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=200)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--database", type=Path, default=ROOT / "tests" / ".hypothesis",
                    help="hypothesis's example database (default: the suite's, tests/.hypothesis)")
    ap.add_argument("--seed", type=int, help="fix hypothesis's random stream (the database is then not used)")
    a = ap.parse_args(argv)
    if a.seed is not None:
        hypothesis.core.global_force_seed = a.seed
    counts: dict = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as root, serve_app(Path(root), SCENE) as client:
        run_machine(client, Path(root), a.sequences, a.steps, DirectoryBasedExampleDatabase(a.database), counts)
    seed = "" if a.seed is None else f" (seed {a.seed})"
    print(f"{a.sequences} sequences of {a.steps} steps{seed} in {time.perf_counter() - t0:.0f} s: 0 differences")
    print("operations: " + ", ".join(f"{op} {counts.get(op, 0)}" + (f" (+{counts[op + ' refused']} refused)"
                                                                    if counts.get(op + " refused") else "")
                                     for op in OPERATIONS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
