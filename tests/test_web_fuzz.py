"""API fuzzing (issue 16): schemathesis over every operation of ``/openapi.json`` (bounded
examples), stateful through the schema's OpenAPI links until every operation has answered 2xx
(issue 27: paint, then extend / recolour / move / delete that stroke, and so on,
:mod:`ibrush.web.openapi_links`), and a hypothesis fuzz of the session WebSocket's messages. Zero
5xx, zero server exceptions, and the session unchanged after every refused request."""
from __future__ import annotations

import json
import tempfile
from types import SimpleNamespace

import pytest

schemathesis = pytest.importorskip("schemathesis")
hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from schemathesis.specs.openapi.checks import positive_data_acceptance, response_schema_conformance  # noqa: E402

from apptools import make_app, open_session, serving, session_state, wait_ready  # noqa: E402
from ibrush.web.models import EXAMPLE_STROKE  # noqa: E402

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
    # every check of a schemathesis run (no 5xx; status code, content type, headers and body as the
    # schema declares them) but the positive-data one, which also fails where the server refuses what no
    # JSON Schema can state (an unknown stroke id, a camera whose origin is its target, an unreadable
    # upload: python -m validation.schema_checks lists each such answer). An image's body is not JSON
    # (this module's deserializer hands it on as bytes for the links): its content type is checked
    excluded = [positive_data_acceptance]
    if not any(t.startswith("application/json") for t in response.headers.get("content-type", [])):
        excluded.append(response_schema_conformance)
    case.validate_response(response, excluded_checks=excluded)
    _check(client, sid, case, response, before)


@schemathesis.deserializer("image/png", "image/x-exr")
def _downloaded_file(ctx, response):
    """A downloaded image as its bytes: what the schema's links upload again (an exported map
    imported, the groups overlay as a mask, a render as the background)."""
    return response.content


def _start_plain(client, sid):
    """A session as opened (a new one for each scenario)."""


def _start_working(client, sid):
    """A session a minute in: its own map (64 rows) exported and imported again, as a user brings an
    HDR map; two strokes painted (a key light's lit and shadow strokes); a background photograph (its
    own 64-pixel render)."""
    exr = client.get(f"/api/sessions/{sid}/export/env.exr", params={"height": 64})
    assert exr.status_code == 200, exr.text
    r = client.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("env.exr", exr.content, "image/x-exr")})
    assert r.status_code == 200, r.text
    for p in ([-0.7, 0.0, 0.7], [0.7, 0.0, 0.7]):
        r = client.post(f"/api/sessions/{sid}/strokes", json={**EXAMPLE_STROKE, "points": [{"p": p}]})
        assert r.status_code == 200, r.text
    png = client.get(f"/api/sessions/{sid}/export/render.png", params={"long_side": 64})
    assert png.status_code == 200, png.text
    r = client.post(f"/api/sessions/{sid}/background", files={"file": ("photo.png", png.content, "image/png")})
    assert r.status_code == 200, r.text


#: the states a round starts from, alternately (a user's first seconds, and first minute): a new session
#: per scenario as opened, or one session per round brought to :func:`_start_working` (2.8 s to build)
#: that its scenarios share
STARTS = (_start_plain, _start_working)
#: the stateful run: rounds of :data:`STATEFUL_EXAMPLES` scenarios of at most :data:`STATEFUL_STEPS` steps,
#: round ``k`` drawn from seed ``STATEFUL_SEED + k``, until every operation has answered 2xx (at most
#: :data:`STATEFUL_RUNS` rounds). No round depends on what earlier rounds left (a session that reached
#: the painted-vertex limit refused every later stroke, and with it every stroke edit, in CI), so with
#: fixed seeds the run makes the same requests on any machine. The first round follows every link and
#: starts scenarios anywhere; each later one only the links that lead to an operation not yet answered
#: 2xx (:func:`_toward`), from the operations on no session (``/api/info``, ``/api/sessions``, ...):
#: rounds over all links met the deepest chains (export, import, groups overlay, mask; two strokes, then
#: the key light) by luck, in the 6th round or past the 10th
STATEFUL_EXAMPLES, STATEFUL_STEPS, STATEFUL_RUNS, STATEFUL_SEED = 8, 8, 10, 27


def _link_sources() -> dict[str, set[str]]:
    """Operation label (``"POST /api/sessions/{sid}/strokes"``) -> the labels whose 200 links to it
    (the schema's OpenAPI links, :mod:`ibrush.web.openapi_links`)."""
    doc = APP.openapi()
    label = {o["operationId"]: f"{m.upper()} {p}" for p, ops in doc["paths"].items() for m, o in ops.items()}
    sources: dict[str, set[str]] = {}
    for p, ops in doc["paths"].items():
        for m, o in ops.items():
            for link in o.get("responses", {}).get("200", {}).get("links", {}).values():
                sources.setdefault(label[link["operationId"]], set()).add(f"{m.upper()} {p}")
    return sources


def _toward(missing: set[str]) -> set[str]:
    """``missing`` and every operation a chain of links leads from to one of them."""
    sources, out, todo = _link_sources(), set(missing), list(missing)
    while todo:
        for s in sources.get(todo.pop(), ()):
            if s not in out:
                out.add(s)
                todo.append(s)
    return out


class _Only:
    """A schemathesis transition supervisor (``APIStateMachine.control.supervisor``) that lets a
    scenario call only the operations in ``labels``: a link or a root to any other is not taken."""

    def __init__(self, labels):
        from schemathesis.engine.supervisor import SchedulingDirective

        self.labels, self.run, self.skip = labels, SimpleNamespace(directive=SchedulingDirective.RUN), \
            SimpleNamespace(directive=SchedulingDirective.SKIP)

    def verdict(self, label):
        return self.run if label in self.labels else self.skip


def test_stateful_workflow_reaches_every_operation_with_a_2xx(fuzzed):
    """On sessions of the run's own (:data:`STARTS`), through the schema's links (a session's
    operations, a painted stroke's edits, the key light from its strokes, a map exported then
    imported and masked by its groups): no 5xx, the session unchanged after every 4xx, and every
    operation of the schema answered 2xx at least once."""
    from hypothesis.stateful import run_state_machine_as_test

    client, _ = fuzzed
    ops = {f"{m.upper()} {p}" for p, o in APP.openapi()["paths"].items() for m in o}
    answered = set()

    class Workflow(schema.as_state_machine()):
        only, shared = None, None

        def setup(self):
            if self.only is not None:
                self.control.supervisor = _Only(self.only)
            self.sid = self.shared or open_session(client, SCENE)[0]

        def before_call(self, case):
            if "sid" in (case.path_parameters or {}):
                case.path_parameters["sid"] = self.sid
            self._before = _state(client, self.sid)

        def get_call_kwargs(self, case):
            return {"timeout": 60}  # the server's own bound on an action is 30 s (App.action_seconds)

        def validate_response(self, response, case, additional_checks=None, **kwargs):
            _check(client, self.sid, case, response, self._before)
            if 200 <= response.status_code < 300:
                answered.add(f"{case.method.upper()} {case.operation.path}")

    for k in range(STATEFUL_RUNS):
        start, only = STARTS[k % len(STARTS)], (_toward(ops - answered) if k else None)
        shared = None
        if start is not _start_plain:  # one session brought to the start state for the whole round
            shared = open_session(client, SCENE)[0]
            start(client, shared)
        attrs = {"only": only, "shared": shared}
        if only is not None:  # aimed: scenarios start where a client does, not with a random body on a session
            attrs.update({name: None for name in Workflow.root_rules if "_sid_" in name})
        machine = type(f"Workflow{k}", (Workflow,), attrs)
        run_state_machine_as_test(hypothesis.seed(STATEFUL_SEED + k)(machine), settings=settings(
            max_examples=STATEFUL_EXAMPLES, stateful_step_count=STATEFUL_STEPS, deadline=None, database=None,
            suppress_health_check=list(HealthCheck)))
        print(f"stateful round {k + 1} ({start.__name__}, {len(only or ops)} operations): "
              f"{len(answered & ops)} of {len(ops)} operations answered 2xx")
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
