"""Bounded image downloads (issue 16): ``export/env.exr``, ``env.png`` and ``render.png`` are
refused before any work when they would cost more than the server's budget (the message names
the largest size that fits, and that size is served), the sizes the schema states are enforced,
and an export that cannot get its turn is answered 503 with ``Retry-After``. A small budget keeps
every request here well under a second."""
from __future__ import annotations

import io
import re
import time

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from apptools import serve_app  # noqa: E402
from ibrush.web.models import MAX_EXPORT_HEIGHT, MAX_RENDER_SIDE  # noqa: E402

SCENE = "builtin:sphere"
BUDGET = 1e7  # lobe evaluations: a 350 x 175 map of 162 lobes


@pytest.fixture(scope="module")
def client(session_root):
    with serve_app(session_root, SCENE, raise_server_exceptions=False, export_work=BUDGET,
                   export_wait=0.5) as c:
        yield c


def _fits(r, name):
    assert r.status_code == 400, r.text
    e = r.json()["error"]
    assert "over this server's budget of 1e+07 per request" in e and "lobe evaluations" in e, e
    return int(re.search(rf"ask for {name} <= (\d+)", e).group(1))


def _png_size(data):
    from PIL import Image

    return Image.open(io.BytesIO(data)).size


@pytest.mark.parametrize("kind", ["exr", "png"])
def test_env_map_over_the_budget_is_refused_and_the_named_height_is_served(client, session, kind, monkeypatch):
    from ibrush.lighting.model import Lighting

    sid, _ = session
    n = client.app.state.ibrush.sessions[sid].doc.lighting.n
    url = f"/api/sessions/{sid}/export/env.{kind}"
    maps = []  # every lat-long map the server evaluates (the full one takes minutes)
    to_latlong = Lighting.to_latlong
    monkeypatch.setattr(Lighting, "to_latlong", lambda self, h, *a, **k: maps.append(h) or to_latlong(self, h, *a, **k))
    fits = _fits(client.get(url, params={"height": MAX_EXPORT_HEIGHT}), "height")
    assert maps == []  # refused before any work
    assert 2 * fits * fits * n <= BUDGET < 2 * (fits + 1) ** 2 * n
    assert client.get(url, params={"height": fits + 1}).status_code == 400
    r = client.get(url, params={"height": fits})
    assert r.status_code == 200, r.text
    assert maps == [fits]
    if kind == "png":
        assert _png_size(r.content) == (2 * fits, fits)
    else:
        assert r.content[:4] == b"\x76\x2f\x31\x01"  # the OpenEXR magic number


def test_sizes_past_the_schema_limits_are_422_and_the_schema_states_them(client, session):
    sid, _ = session
    for url, q, top in [("env.exr", "height", MAX_EXPORT_HEIGHT), ("env.png", "height", MAX_EXPORT_HEIGHT),
                        ("render.png", "long_side", MAX_RENDER_SIDE)]:
        r = client.get(f"/api/sessions/{sid}/export/{url}", params={q: top + 1})
        assert r.status_code == 422 and q in r.json()["error"], r.text
        op = client.get("/openapi.json").json()["paths"][f"/api/sessions/{{sid}}/export/{url}"]["get"]
        p = next(p for p in op["parameters"] if p["name"] == q)
        schema = p["schema"] if "maximum" in p["schema"] else next(a for a in p["schema"]["anyOf"] if "maximum" in a)
        assert schema["maximum"] == top and schema["minimum"] == 8
        assert "budget" in op["description"] and "503" in op["description"]


def test_render_over_the_budget_is_refused_and_the_named_long_side_is_served(client, session):
    sid, st = session
    url = f"/api/sessions/{sid}/export/render.png"
    cam = dict(st["camera"])
    fits = _fits(client.get(url, params={"long_side": MAX_RENDER_SIDE}), "long_side")
    r = client.get(url, params={"long_side": fits})
    assert r.status_code == 200, r.text
    w, h = _png_size(r.content)
    assert max(w, h) == fits and abs(w / h - cam["width"] / cam["height"]) < 0.02
    assert client.get(url, params={"long_side": fits + 8}).status_code == 400
    # a page camera larger than a render may be: refused, naming the limit
    big = {**cam, "width": 8192, "height": 8192}
    assert client.put(f"/api/sessions/{sid}/camera", json={"camera": big}).status_code == 200
    try:
        r = client.get(url)
        assert r.status_code == 400 and f"long_side <= {MAX_RENDER_SIDE}" in r.json()["error"], r.text
    finally:
        assert client.put(f"/api/sessions/{sid}/camera", json={"camera": cam}).status_code == 200


def test_an_export_that_cannot_get_its_turn_is_503_with_retry_after(client, session):
    sid, _ = session
    slot = client.app.state.ibrush.export_slot
    client.portal.call(slot.semaphore.acquire)  # another export holds the slot (on the server's loop)
    try:
        t0 = time.perf_counter()
        r = client.get(f"/api/sessions/{sid}/export/env.png", params={"height": 16})
        waited = time.perf_counter() - t0
    finally:
        client.portal.call(slot.semaphore.release)
    assert r.status_code == 503, r.text
    assert r.headers["retry-after"] == "5" and "busy with another image export" in r.json()["error"]
    assert 0.5 <= waited < 5
    assert client.get(f"/api/sessions/{sid}/export/env.png", params={"height": 16}).status_code == 200


def test_a_waiting_export_gets_the_turn_as_soon_as_it_is_free():
    """Turns one at a time: the second export goes in on the loop's next steps after the first comes
    out (not at a polling tick), and a third, whose wait runs out while the second holds the slot,
    is :class:`Busy` without taking a turn from anyone."""
    import asyncio

    from ibrush.web.exportbudget import Busy, ExportSlot

    async def main():
        slot, log = ExportSlot(1, wait=0.3), []

        async def export(name, hold):
            async with slot.turn():
                log.append((name, "in"))
                await asyncio.sleep(hold)
            log.append((name, "out"))
            for _ in range(3):  # a few steps of the loop, no time
                await asyncio.sleep(0)
            log.append((name, "after"))

        first = asyncio.create_task(export("a", 0.1))
        await asyncio.sleep(0)
        second = asyncio.create_task(export("b", 0.6))
        await asyncio.sleep(0.01)
        with pytest.raises(Busy):
            await export("c", 0.0)  # b holds the slot from 0.1 s to 0.7 s, past c's 0.3 s
        await asyncio.gather(first, second)
        return log, slot

    log, slot = asyncio.run(main())
    assert log == [("a", "in"), ("a", "out"), ("b", "in"), ("a", "after"), ("b", "out"), ("b", "after")]
    assert not slot.semaphore.locked()
