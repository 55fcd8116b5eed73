"""API fuzzing (issue 16): schemathesis over every operation of ``/openapi.json`` (bounded
examples), stateful through the schema's OpenAPI links until every operation has answered 2xx
(issue 27: paint, then extend / recolour / move / delete that stroke, and so on,
:mod:`ibrush.web.openapi_links`), and a hypothesis fuzz of the session WebSocket's messages. Zero
5xx, zero server exceptions, and the session unchanged after every refused request."""
from __future__ import annotations

import json
import tempfile

import pytest

schemathesis = pytest.importorskip("schemathesis")
hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from apptools import make_app, open_session, serving, session_state, wait_ready  # noqa: E402

SCENE = "builtin:sphere"
EXAMPLES = 4  # per operation: bounded, the whole file stays well under a minute on 2 cores
# the image exports run under a small work budget (the server's own is 1.5e9 lobe evaluations,
# tens of seconds): what is over it is refused at once, what fits takes well under a second
EXPORT_WORK = 1e7

# the app exists at collection (schemathesis makes one test per operation of its schema); nothing of
# it runs until the module's fixture serves it, and its session folder goes when the run ends
_ROOT = tempfile.TemporaryDirectory(prefix="ibrush-fuzz-")
# an action's time bound well above what the slowest one (a key-light search, ~3 s) takes on a loaded
# 2-core machine: a fuzz run checks the answers, not the machine's speed (the bound's own 503 is
# tested in test_web_bounded)
APP = make_app(_ROOT.name, SCENE, export_work=EXPORT_WORK, action_seconds=300)
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@pytest.fixture(scope="module")
def fuzzed():
    """``(client, sid)``: :data:`APP` served for this module only, with one ready session."""
    with serving(APP) as client:
        yield client, open_session(client, SCENE)[0]


def _state(client, sid):
    # the stateful run opens sessions of its own: past MAX_SESSIONS_IN_MEMORY this one is evicted and
    # loads again from its folder (wait_ready: one GET while it is in memory)
    wait_ready(client, sid)
    return session_state(client, sid, ("background",))


def test_the_schema_links_a_painted_stroke_to_its_edits():
    s = APP.openapi()
    links = s["paths"]["/api/sessions/{sid}/strokes"]["post"]["responses"]["200"]["links"]
    edits = {"ExtendStroke", "RecolorStroke", "MoveStroke", "DeleteStroke"}
    assert set(links) == edits | {"PaintAnother", "SessionAfterPaint", "UndoStroke", "ViewFromItsCamera",
                                  "ExposeForItsView"}
    for name in edits:
        assert links[name]["parameters"]["stroke_id"] == "$response.body#/stroke/id"
    assert links["MoveStroke"]["requestBody"]["camera"] == "$request.body#/camera"  # the camera it was painted in


def _check(client, sid, case, response, before):
    assert response.status_code < 500, (case.method, case.path, response.status_code, response.text[:300])
    if 400 <= response.status_code < 500:
        if "application/json" in response.headers.get("content-type", ""):
            assert "error" in response.json()
        assert _state(client, sid) == before, (case.method, case.path, response.status_code, response.text[:200])


@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck), phases=[hypothesis.Phase.explicit, hypothesis.Phase.generate])
def test_every_operation_answers_without_5xx(case, fuzzed):
    client, sid = fuzzed
    if "sid" in (case.path_parameters or {}):
        case.path_parameters["sid"] = sid
    before = _state(client, sid)
    response = case.call()
    _check(client, sid, case, response, before)


@schemathesis.deserializer("image/png", "image/x-exr")
def _downloaded_file(ctx, response):
    """A downloaded image as its bytes: what the schema's links upload again (an exported map
    imported, the groups overlay as a mask, a render as the background)."""
    return response.content


#: the stateful run: examples of a few steps each, repeated (at most :data:`STATEFUL_RUNS` times) until
#: every operation has answered 2xx, and no longer; measured: 36 of 36 in the 6th round of one run, past
#: the 6th of another (246 s with 10 allowed): the deepest chain (a map exported, imported, its groups
#: overlay read and posted as a mask) comes last, so 6 rounds left no margin
STATEFUL_EXAMPLES, STATEFUL_STEPS, STATEFUL_RUNS = 20, 15, 10


def test_stateful_workflow_reaches_every_operation_with_a_2xx(fuzzed):
    """On the one ready session, through the schema's links (a session's operations, a painted
    stroke's edits, the key light from its strokes, a map exported then imported and masked by its
    groups): no 5xx, the session unchanged after every 4xx, and every operation of the schema
    answered 2xx at least once."""
    from hypothesis.stateful import run_state_machine_as_test

    client, sid = fuzzed
    ops = {f"{m.upper()} {p}" for p, o in APP.openapi()["paths"].items() for m in o}
    answered = set()

    class Workflow(schema.as_state_machine()):
        def before_call(self, case):
            if "sid" in (case.path_parameters or {}):
                case.path_parameters["sid"] = sid
            self._before = _state(client, sid)

        def get_call_kwargs(self, case):
            return {"timeout": 60}  # the server's own bound on an action is 30 s (App.action_seconds)

        def validate_response(self, response, case, additional_checks=None, **kwargs):
            _check(client, sid, case, response, self._before)
            if 200 <= response.status_code < 300:
                answered.add(f"{case.method.upper()} {case.operation.path}")

    for _ in range(STATEFUL_RUNS):
        try:
            run_state_machine_as_test(Workflow, settings=settings(
                max_examples=STATEFUL_EXAMPLES, stateful_step_count=STATEFUL_STEPS, deadline=None, database=None,
                suppress_health_check=list(HealthCheck)))
        except hypothesis.errors.FlakyStrategyDefinition:
            # hypothesis replaying a choice sequence against a server whose state moved on (the links'
            # preconditions follow it): its bookkeeping, not an answer of the server (a failed check is
            # an AssertionError, a FlakyFailure when it does not replay)
            pass
        print(f"stateful round {_ + 1}: {len(answered & ops)} of {len(ops)} operations answered 2xx")
        if answered >= ops:
            break
    assert len(ops) == 36 and not ops - answered, f"never answered 2xx: {sorted(ops - answered)}"


# ----------------------------------------------------------------------------- the WebSocket
_json = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=20),
                     lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                     max_leaves=12)
_messages = st.one_of(
    st.builds(lambda d: json.dumps(d), st.fixed_dictionaries({"type": st.sampled_from(["ping", "dtype", "view", "x"])},
                                                             optional={"value": st.sampled_from(["f32", "f16", "f64", 3]),
                                                                       "t": _json})),
    st.builds(json.dumps, _json),
    st.text(max_size=200),
    st.binary(max_size=300),
    st.just("x" * 5000),  # over the message limit
)


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@hypothesis.given(msgs=st.lists(_messages, min_size=1, max_size=6))
def test_websocket_messages_never_break_the_server(fuzzed, msgs):
    client, sid = fuzzed
    before = _state(client, sid)
    with client.websocket_connect(f"/api/sessions/{sid}/ws") as ws:
        first = json.loads(ws.receive_text())
        assert first["type"] == "state"
        ws.receive_bytes()  # the first radiance frame
        for m in msgs:
            if isinstance(m, bytes):
                ws.send_bytes(m)
            else:
                ws.send_text(m)
        ws.send_text(json.dumps({"type": "ping", "t": 1}))
        for _ in range(len(msgs) + 2):  # replies (errors or pongs) until the pong of our ping
            msg = ws.receive()
            if msg.get("text") is None:
                continue
            reply = json.loads(msg["text"])
            assert reply.get("type") in ("pong", "error", "state", "dtype", "solve", "progress"), reply
            if reply.get("type") == "pong" and reply.get("t") == 1:
                break
    assert _state(client, sid) == before
    assert client.get(f"/api/sessions/{sid}").status_code == 200
