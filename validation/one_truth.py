"""The long run of issue 23's stateful property test: random sequences of page operations (paint, toggle,
recolour, change brush, delete, rotate, undo, redo) through the HTTP API on ``builtin:sphere``, and after
every step the lighting and stroke list the saved session derives by ``ibrush solve SESSION``'s path
equal the page's (relative 1e-6), undo / redo give the previous state exactly, and reopening from disk
gives the same state (the machine of ``tests/test_one_truth.py``, which runs it bounded in the suite).

    python -m validation.one_truth [--sequences 200] [--steps 20]

Prints one line: sequences, steps, seconds and ``0 differences`` (or the failing sequence, which
hypothesis also keeps in ``tests/.hypothesis`` so the suite replays it)."""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from hypothesis.database import DirectoryBasedExampleDatabase

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the machine and the API helpers of the suite

from apptools import serve_app  # noqa: E402
from test_one_truth import SCENE, run_machine  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=200)
    ap.add_argument("--steps", type=int, default=20)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as root, serve_app(Path(root), SCENE) as client:
        run_machine(client, Path(root), a.sequences, a.steps, DirectoryBasedExampleDatabase(ROOT / "tests" / ".hypothesis"))
    print(f"{a.sequences} sequences of {a.steps} steps in {time.perf_counter() - t0:.0f} s: 0 differences")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
