"""One truth across the page, the files and the command line (issue 23): every operation maps one
saved state to the next, the page shows it, and the saved session re-derives it by the path
``ibrush solve SESSION`` takes (:func:`ibrush.commands.solve.solve_saved_session`: load, solve unless the
lighting is held or an imported map is edited, stroke results).

``test_random_operation_sequences_agree`` is hypothesis's rule-based state machine over the HTTP API on
``builtin:sphere`` (paint, grow, drag, recolour, toggle, change brush, delete, rotate, key light,
solver switch, env-map import, mask-group edit, undo, redo), bounded for the suite (25 sequences of 8
steps); ``validation/one_truth.py`` runs the long form (docs/web-app.md has its result). Hypothesis keeps
its example database (``.hypothesis/``), so a failure it found is replayed first next time."""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import mask_png, on_model, open_session, paint, serve_app, sky_exr  # noqa: E402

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
    for a, b in zip(L.sharp, sharp):  # the sun (key light, imported map) as the page has it
        a = a.to_dict()
        assert a["kind"] == b["kind"]
        for k in ("direction", "radius", "radiance"):
            np.testing.assert_allclose(a[k], b[k], rtol=RTOL, atol=RTOL * float(np.abs(b[k]).max(initial=0.0)))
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
#: what the page may refuse (400; 503 for the time limit), the session left as it was: a mask without an
#: imported map, a turn of the lighting (rotation, key light) while mask groups edit an imported map, an
#: action over the server's time limit (a key light on a machine loaded 9 x over: stopped before it changed
#: anything)
REFUSALS = ("import an environment map first", "cannot be rotated while an imported map is edited",
            "was stopped before it changed anything")
#: the operations the machine drives (``validation.one_truth`` counts them)
OPERATIONS = ("paint", "grow", "drag", "recolor", "toggle", "brush", "delete", "rotate", "key light", "solver",
              "env map", "mask", "undo", "redo")


def machine(client, root, counts=None):
    """The rule-based state machine over the page's API (module docstring) for ``client`` / ``root``:
    paint (a new gesture) and grow (more points in its gesture, checked in between), drag (two moves in
    one gesture), recolour / toggle / change brush / delete, rotate (final), key light (the brightest and
    the darkest diffuse strokes as lit and shadow, painted where missing; once a sequence after three
    strokes, its search takes seconds), solver switch, env-map import (once a sequence after two strokes),
    mask-group edit, undo, redo. ``counts`` (a dict):
    each operation's successes and refusals are counted into it (``"mask"`` / ``"mask refused"``)."""
    from hypothesis import strategies as st
    from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

    colors = st.tuples(*[st.floats(0.05, 1.0, allow_nan=False)] * 3)
    frac = st.tuples(st.floats(0.38, 0.62), st.floats(0.38, 0.62))
    fracs = st.lists(frac, min_size=1, max_size=3)
    with tempfile.TemporaryDirectory() as d:
        sky = sky_exr(Path(d), 16, fill=lambda img: img.__setitem__((slice(2, 4), slice(10, 13)), 40.0))[0]
    mask = mask_png()
    counts = {} if counts is None else counts

    class Session(RuleBasedStateMachine):
        def __init__(self):
            super().__init__()
            self.sid, self.st = open_session(client, SCENE)
            self.stack = [self.lighting()]  # the page's lighting of each history state
            self.pos = 0
            self.n = 0
            self.open = None  # (stroke id, gesture) of the stroke being painted: the last operation painted it
            self.keyed = self.imported = False

        def lighting(self):
            L = client.get(f"/api/sessions/{self.sid}/lighting").json()
            return np.array(L["coeffs"]), L.get("sharp", [])

        def strokes(self):
            return page_state(client, self.sid)[3]["strokes"]

        def committed(self, op, gesture=None):
            """One more history entry (or the top one replaced: the same ``gesture`` as the last commit);
            ``op`` (None: a further step of a counted one) is counted."""
            if op is not None:
                counts[op] = counts.get(op, 0) + 1
            if gesture is not None and self.open is not None and gesture == self.open[1]:
                self.stack[self.pos] = self.lighting()
            else:
                del self.stack[self.pos + 1:]
                self.stack.append(self.lighting())
                self.pos = len(self.stack) - 1
            self.open = None

        def answered(self, op, r, gesture=None):
            """A request's reply: 200 commits; a refusal the page may give (:data:`REFUSALS`) leaves the
            session exactly as it was."""
            if r.status_code in (400, 503) and any(x in r.text for x in REFUSALS):
                counts[op + " refused"] = counts.get(op + " refused", 0) + 1
                self.open = None
                self.same_as(self.stack[self.pos])
                return False
            assert r.status_code == 200, r.text
            self.committed(op, gesture)
            return True

        def same_as(self, want):
            got = self.lighting()
            np.testing.assert_array_equal(got[0], want[0])
            assert got[1] == want[1]

        def pick(self, i):
            s = self.strokes()
            return s[i % len(s)] if s else None

        @rule(color=colors, brush=st.sampled_from(["diffuse", "diffuse", "specular"]), fr=fracs,
              more=st.lists(fracs, max_size=2))
        def paint(self, color, brush, fr, more):
            """A new stroke (its own gesture, so its own history entry, as the page's mouse gestures), then
            grown by ``more`` batches of points in that gesture (one entry with it), each checked first."""
            self.n += 1
            g = f"paint{self.n}"
            k = paint(client, self.sid, self.st, color=color, brush=brush, fracs=fr, gesture=g)
            self.committed("paint")
            for batch in more:
                self.one_truth()
                p, _, _ = on_model(client, self.st, batch)
                r = client.post(f"/api/sessions/{self.sid}/strokes/{k}/points",
                                json={"points": [{"p": q.tolist()} for q in p], "gesture": g})
                assert r.status_code == 200, r.text
                self.open = (k, g)
                self.committed("grow", g)

        @rule(i=st.integers(0, 5), via=frac, to=frac)
        def drag(self, i, via, to):
            """Two moves of one gesture (the page's drag): the stroke ends where the second put it."""
            x = self.pick(i)
            if x is None:
                return
            self.n += 1
            g = f"drag{self.n}"
            grab = x["points"][0]
            for step, fr in enumerate((via, to)):
                r = client.post(f"/api/sessions/{self.sid}/strokes/{x['id']}/move", json={
                    "grab": grab, "to": on_model(client, self.st, [fr])[0][0].tolist(), "camera": self.st["camera"],
                    "gesture": g})
                assert r.status_code == 200, r.text
                self.committed(None if step else "drag", g if step else None)
                self.open = (x["id"], g)
            self.open = None

        @rule(i=st.integers(0, 5), data=st.data())
        def edit(self, i, data):
            x = self.pick(i)
            if x is None:
                return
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
            self.committed(kind)

        @rule(deg=st.floats(-60, 60), axis=st.sampled_from([(0, 1, 0), (1, 0, 0), (0.3, 1, 0.2)]))
        def rotate(self, deg, axis):
            r = client.post(f"/api/sessions/{self.sid}/lighting/rotate", json={"matrix": _rotation(deg, axis),
                                                                              "final": True})
            self.answered("rotate", r)

        @precondition(lambda self: not self.keyed and self.n >= 3)
        @rule(where=st.sampled_from([((0.4, 0.42), (0.6, 0.58)), ((0.58, 0.4), (0.42, 0.6))]))
        def key_light(self, where):
            """The key light (once a sequence, after three strokes: its search takes seconds) from the
            brightest (lit) and the darkest (shadow) enabled diffuse strokes; where there are not two, a lit
            and a dark stroke are painted first (``where``: their canvas positions)."""
            self.keyed = True

            def usable():
                return sorted((x for x in self.strokes() if x["enabled"] and x["brush"] == "diffuse"
                               and x["n_vertices"]), key=lambda x: sum(x["hdr"]))
            s = usable()
            if len(s) < 2:
                for c, fr in zip(((0.95, 0.9, 0.85), (0.05, 0.05, 0.05)), where):
                    self.paint(c, "diffuse", [fr], [])
                    self.one_truth()
                s = usable()
            r = client.post(f"/api/sessions/{self.sid}/lighting/keylight",
                            json={"lit": [s[-1]["id"]], "shadow": [s[0]["id"]]})
            if self.answered("key light", r):
                assert len(self.stack[self.pos][1]) >= 1  # the sun is in the state

        @rule(solver=st.sampled_from(["paper", "multiscale"]))
        def solver(self, solver):
            r = client.post(f"/api/sessions/{self.sid}/solver", json={"solver": solver})
            assert r.status_code == 200, r.text
            self.committed("solver")

        @precondition(lambda self: not self.imported and self.n >= 2)
        @rule()
        def env_map(self):
            """Import an HDR map (a 16-row sky with a small bright window; once a sequence, after two
            strokes): it replaces the lighting and clears the strokes."""
            self.imported = True
            r = client.post(f"/api/sessions/{self.sid}/lighting/envmap",
                            files={"file": ("sky.exr", sky, "image/x-exr")})
            assert r.status_code == 200, r.text
            self.committed("env map")

        @rule()
        def mask(self):
            """Group the imported map's lobes by a two-colour mask (refused without an imported map)."""
            r = client.post(f"/api/sessions/{self.sid}/lighting/mask", files={"file": ("m.png", mask, "image/png")})
            self.answered("mask", r)

        @precondition(lambda self: self.pos > 0)
        @rule()
        def undo(self):
            assert client.post(f"/api/sessions/{self.sid}/undo").status_code == 200
            counts["undo"] = counts.get("undo", 0) + 1
            self.pos -= 1
            self.open = None
            self.same_as(self.stack[self.pos])  # exactly the previous state

        @precondition(lambda self: self.pos < len(self.stack) - 1)
        @rule()
        def redo(self):
            assert client.post(f"/api/sessions/{self.sid}/redo").status_code == 200
            counts["redo"] = counts.get("redo", 0) + 1
            self.pos += 1
            self.open = None
            self.same_as(self.stack[self.pos])

        @invariant()
        def one_truth(self):
            from ibrush.session.model import Session as S

            assert_agree(client, self.sid, root / self.sid)
            np.testing.assert_array_equal(S.load(root / self.sid).lighting.coeffs, self.lighting()[0])  # reopened

    return Session


def run_machine(client, root, examples: int, steps: int, database=None, counts=None):
    """``examples`` sequences of up to ``steps`` operations of :func:`machine` (``counts``: its tally)."""
    from hypothesis import HealthCheck, settings
    from hypothesis.stateful import run_state_machine_as_test

    run_state_machine_as_test(machine(client, root, counts), settings=settings(
        max_examples=examples, stateful_step_count=steps, deadline=None, database=database,
        suppress_health_check=list(HealthCheck)))


def test_an_undone_and_redone_multiscale_stroke_then_another_agree(client, session_root):
    """The sequence hypothesis found (and shrank) on 2026-12-22: the multi-scale solver warm-started each
    solve from the last one's working set, so after paint, undo, redo the next stroke's solve started
    elsewhere than the saved session's fresh solve and two neighbouring lobes differed by 0.1 % of the
    largest coefficient (the problem is flat: 13,608 columns, two strokes). Replayed step by step here so
    that it runs on every checkout, not only where hypothesis's example database kept it."""
    s = machine(client, session_root)()
    s.one_truth()
    s.mask()
    s.rotate(axis=(0, 1, 0), deg=-13.754062016885257)
    s.one_truth()
    s.solver(solver="multiscale")
    s.one_truth()
    s.paint(brush="diffuse", color=(0.7346236226181875, 0.8743106266746014, 0.5583742478504546),
            fr=[(0.5410514147746849, 0.48662953848489354), (0.6139742926036502, 0.5962540662732438)], more=[])
    s.one_truth()
    s.undo()
    s.one_truth()
    s.redo()
    s.one_truth()
    s.paint(brush="specular", color=(0.6126937283692161, 0.5, 0.5),
            fr=[(0.47219877238557717, 0.6160881535626617), (0.4728381474217065, 0.39144282881660664),
                (0.5512015320146932, 0.4974477738986346)], more=[])
    s.one_truth()


def test_random_operation_sequences_agree(client, session_root):
    from hypothesis.database import DirectoryBasedExampleDatabase

    run_machine(client, session_root, 25, 8, DirectoryBasedExampleDatabase(Path(__file__).parent / ".hypothesis"))
