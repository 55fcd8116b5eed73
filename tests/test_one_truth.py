"""One truth across the page, the files and the command line (issue 23): every operation maps one
saved state to the next, the page shows it, and the saved session re-derives it by the path
``ibrush solve SESSION`` takes (:func:`ibrush.commands.solve.solve_saved_session`: load, solve unless the
lighting is held or an imported map is edited, stroke results).

``test_random_operation_sequences_agree`` is hypothesis's rule-based state machine over the HTTP API on
``builtin:sphere``, bounded for the suite (25 sequences of 8 steps); ``validation/one_truth.py`` runs the
long form (docs/web-app.md has its result). Hypothesis keeps its example database
(``.hypothesis/``), so a failure it found is replayed first next time."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import open_session, paint, serve_app  # noqa: E402

SCENE = "builtin:sphere"
RTOL = 1e-6


def saved_state(folder):
    """``(lighting, {stroke id: rendered (3,)}, session)`` derived from the saved session at ``folder``
    the way ``ibrush solve SESSION`` derives them."""
    from ibrush.session.model import Session

    ses = Session.load(folder)
    if ses.extra.get("env") is None and not ses.held:
        ses.solve(commit=False)
    return ses.lighting, {k: r.rendered for k, r in ses.stroke_results().items()}, ses


def page_state(client, sid):
    """``(coeffs (n, 3), sharp lights (dicts), {stroke id: rendered}, state)`` as the page gets them."""
    L = client.get(f"/api/sessions/{sid}/lighting").json()
    st = client.get(f"/api/sessions/{sid}").json()
    return np.array(L["coeffs"]), L.get("sharp", []), {s["id"]: s.get("rendered") for s in st["strokes"]}, st


def assert_agree(client, sid, folder):
    """The page's lighting and stroke list equal what the saved session derives (relative 1e-6)."""
    coeffs, sharp, rendered, _ = page_state(client, sid)
    L, res, _ = saved_state(folder)
    scale = max(1e-12, float(np.abs(coeffs).max(initial=0.0)))
    np.testing.assert_allclose(L.coeffs, coeffs, rtol=RTOL, atol=RTOL * scale)
    assert len(L.sharp) == len(sharp)
    for k, r in rendered.items():
        if r is not None:
            np.testing.assert_allclose(res[k], r, rtol=RTOL, atol=RTOL * max(1e-12, float(np.abs(r).max())))


def _rotation(deg, axis=(0.0, 1.0, 0.0)):
    a = np.deg2rad(deg)
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return (np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K).tolist()


@pytest.fixture(scope="module")
def client(session_root):
    with serve_app(session_root, SCENE) as c:
        yield c


def test_a_rotated_session_solves_on_the_command_line_as_in_the_page(client, session_root):
    """The light-sphere rotation (35 degrees, final) keeps the turned lighting as the state's; the
    command line used to re-solve the re-targeted strokes into another lighting (124 % RMS apart)."""
    sid, st = open_session(client, SCENE)
    paint(client, sid, st, color=(1.0, 0.3, 0.1))
    paint(client, sid, st, color=(0.2, 0.4, 1.0), fracs=((0.3, 0.6), (0.35, 0.62)))
    r = client.post(f"/api/sessions/{sid}/lighting/rotate", json={"matrix": _rotation(35), "final": True})
    assert r.status_code == 200, r.text
    assert_agree(client, sid, session_root / sid)
    # and the next edit of the strokes solves it again, on both sides
    s1 = page_state(client, sid)[3]["strokes"][0]["id"]
    assert client.patch(f"/api/sessions/{sid}/strokes/{s1}", json={"enabled": False}).status_code == 200
    assert_agree(client, sid, session_root / sid)
    assert not saved_state(session_root / sid)[2].held


def test_the_command_line_itself_agrees(client, session_root, tmp_path):
    """One real ``ibrush solve SESSION`` subprocess on a rotated session: its lighting.json is the page's."""
    import json

    sid, st = open_session(client, SCENE)
    paint(client, sid, st, color=(1.0, 0.3, 0.1))
    assert client.post(f"/api/sessions/{sid}/lighting/rotate", json={"matrix": _rotation(-20, (1, 0, 0)),
                                                                     "final": True}).status_code == 200
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "ibrush.cli", "solve", str(session_root / sid), "--out", str(out),
                        "--quiet", "--env-height", "16", "--spp", "4"], capture_output=True, text=True, timeout=600,
                       cwd=Path(__file__).parent.parent)
    assert p.returncode == 0, p.stderr
    coeffs = page_state(client, sid)[0]
    got = np.array(json.loads((out / "lighting.json").read_text())["coeffs"])
    np.testing.assert_allclose(got, coeffs, rtol=RTOL, atol=RTOL * np.abs(coeffs).max())


# ----------------------------------------------------------------------------- the state machine
def machine(client, root):
    """The rule-based state machine over the page's API (module docstring) for ``client`` / ``root``."""
    from hypothesis import strategies as st
    from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

    colors = st.tuples(*[st.floats(0.05, 1.0, allow_nan=False)] * 3)
    fracs = st.lists(st.tuples(st.floats(0.38, 0.62), st.floats(0.38, 0.62)), min_size=1, max_size=3)

    class Session(RuleBasedStateMachine):
        def __init__(self):
            super().__init__()
            self.sid, self.st = open_session(client, SCENE)
            self.stack = [self.coeffs()]  # the page's lighting of each history state
            self.pos = 0
            self.n = 0

        def coeffs(self):
            return page_state(client, self.sid)[0]

        def strokes(self):
            return page_state(client, self.sid)[3]["strokes"]

        def committed(self):
            del self.stack[self.pos + 1:]
            self.stack.append(self.coeffs())
            self.pos = len(self.stack) - 1

        @rule(color=colors, brush=st.sampled_from(["diffuse", "diffuse", "specular"]), fr=fracs)
        def paint(self, color, brush, fr):
            self.n += 1  # each stroke its own gesture, so its own history entry (as the page's mouse gestures)
            paint(client, self.sid, self.st, color=color, brush=brush, fracs=fr, gesture=f"paint{self.n}")
            self.committed()

        @precondition(lambda self: len(self.stack) > 0)
        @rule(i=st.integers(0, 5), data=st.data())
        def edit(self, i, data):
            s = self.strokes()
            if not s:
                return
            x = s[i % len(s)]
            kind = data.draw(st.sampled_from(["toggle", "recolor", "brush", "delete"]))
            url = f"/api/sessions/{self.sid}/strokes/{x['id']}"
            if kind == "delete":
                r = client.delete(url)
            else:
                body = {"toggle": {"enabled": not x["enabled"]},
                        "recolor": {"color": {"srgb": list(data.draw(colors))}},
                        "brush": {"brush": "specular" if x["brush"] == "diffuse" else "diffuse"}}[kind]
                r = client.patch(url, json=body)
            assert r.status_code == 200, r.text
            self.committed()

        @rule(deg=st.floats(-60, 60), axis=st.sampled_from([(0, 1, 0), (1, 0, 0), (0.3, 1, 0.2)]))
        def rotate(self, deg, axis):
            r = client.post(f"/api/sessions/{self.sid}/lighting/rotate", json={"matrix": _rotation(deg, axis),
                                                                              "final": True})
            assert r.status_code == 200, r.text
            self.committed()

        @precondition(lambda self: self.pos > 0)
        @rule()
        def undo(self):
            assert client.post(f"/api/sessions/{self.sid}/undo").status_code == 200
            self.pos -= 1
            np.testing.assert_array_equal(self.coeffs(), self.stack[self.pos])  # exactly the previous state

        @precondition(lambda self: self.pos < len(self.stack) - 1)
        @rule()
        def redo(self):
            assert client.post(f"/api/sessions/{self.sid}/redo").status_code == 200
            self.pos += 1
            np.testing.assert_array_equal(self.coeffs(), self.stack[self.pos])

        @invariant()
        def one_truth(self):
            from ibrush.session.model import Session as S

            assert_agree(client, self.sid, root / self.sid)
            np.testing.assert_array_equal(S.load(root / self.sid).lighting.coeffs, self.coeffs())  # reopened

    return Session


def run_machine(client, root, examples: int, steps: int, database=None):
    from hypothesis import HealthCheck, settings
    from hypothesis.stateful import run_state_machine_as_test

    run_state_machine_as_test(machine(client, root), settings=settings(
        max_examples=examples, stateful_step_count=steps, deadline=None, database=database,
        suppress_health_check=list(HealthCheck)))


def test_random_operation_sequences_agree(client, session_root):
    from hypothesis.database import DirectoryBasedExampleDatabase

    run_machine(client, session_root, 25, 8, DirectoryBasedExampleDatabase(Path(__file__).parent / ".hypothesis"))
