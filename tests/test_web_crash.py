"""Crash safety, short version of ``python -m validation.web_soak crash --kills 100``: the
server is killed with SIGKILL at random moments while a scripted session paints; every restart
opens the session with every stroke committed before the kill and no unreadable file."""
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")


def test_kill_9_while_painting_loses_no_committed_stroke():
    from validation.web_soak import run_crash

    res = run_crash(kills=2, scene="builtin:sphere", seed=3, max_seconds=240)
    assert res["kills"] == 2, res
    assert res["lost"] == [] and res["unreadable"] == [], res
    assert res["strokes_on_disk"] >= res["strokes_committed"] >= 1, res
