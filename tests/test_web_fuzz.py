"""API fuzzing (issue 16): schemathesis over every operation of ``/openapi.json`` (bounded
examples), stateful through the schema's OpenAPI links (paint, then extend / recolour / move /
delete that stroke), and a hypothesis fuzz of the session WebSocket's messages. Zero 5xx, zero
server exceptions, and the session unchanged after every refused request."""
from __future__ import annotations

import json
import tempfile

import pytest

schemathesis = pytest.importorskip("schemathesis")
hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from apptools import make_app, open_session, serving, session_state  # noqa: E402

SCENE = "builtin:sphere"
EXAMPLES = 4  # per operation: bounded, the whole file stays well under a minute on 2 cores
# the image exports run under a small work budget (the server's own is 1.5e9 lobe evaluations,
# tens of seconds): what is over it is refused at once, what fits takes well under a second
EXPORT_WORK = 1e7

# the app exists at collection (schemathesis makes one test per operation of its schema); nothing of
# it runs until the module's fixture serves it, and its session folder goes when the run ends
_ROOT = tempfile.TemporaryDirectory(prefix="ibrush-fuzz-")
APP = make_app(_ROOT.name, SCENE, export_work=EXPORT_WORK)
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@pytest.fixture(scope="module")
def fuzzed():
    """``(client, sid)``: :data:`APP` served for this module only, with one ready session."""
    with serving(APP) as client:
        yield client, open_session(client, SCENE)[0]


def _state(client, sid):
    return session_state(client, sid, ("background",))


def test_the_schema_links_a_painted_stroke_to_its_edits():
    s = APP.openapi()
    links = s["paths"]["/api/sessions/{sid}/strokes"]["post"]["responses"]["200"]["links"]
    assert set(links) == {"ExtendStroke", "RecolorStroke", "MoveStroke", "DeleteStroke"}
    for link in links.values():
        assert link["parameters"]["stroke_id"] == "$response.body#/stroke/id"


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


def test_stateful_workflow(fuzzed):
    """Paint strokes on the one ready session, then act on them through the links."""
    from hypothesis.stateful import run_state_machine_as_test

    client, sid = fuzzed

    class Workflow(schema.as_state_machine()):
        def before_call(self, case):
            if "sid" in (case.path_parameters or {}):
                case.path_parameters["sid"] = sid
            self._before = _state(client, sid)

        def validate_response(self, response, case, additional_checks=None, **kwargs):
            _check(client, sid, case, response, self._before)

    run_state_machine_as_test(Workflow, settings=settings(max_examples=6, stateful_step_count=6, deadline=None,
                                                          derandomize=True, suppress_health_check=list(HealthCheck)))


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
