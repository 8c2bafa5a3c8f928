"""``sampo play`` without a browser: message checks, rate limit, one session (tiny shipped
model, real gym-pusht beside it), and the server over a real websocket (aiohttp's test server)."""

from __future__ import annotations

import asyncio
import json
import math

import numpy as np
import pytest
from aiohttp import WSMsgType, WSServerHandshakeError
from aiohttp.test_utils import TestClient, TestServer

from sampo.apps.play import load_play_world
from sampo.apps.play.messages import BadMessage, RateLimit, parse
from sampo.apps.play.server import make_app
from sampo.apps.play.session import PlaySession
from tests.helpers.shipped import tiny_shipped

LOW, HIGH = [-100.0, -100.0], [100.0, 100.0]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return load_play_world(tiny_shipped(tmp_path_factory.mktemp("play")))


@pytest.mark.parametrize(
    "text, error",
    [
        ('{"type": "target", "x": 1e999, "y": 3}', "x: must be finite"),
        ('{"type": "target", "x": 600, "y": 3}', "outside"),
        ('{"type": "target", "x": true, "y": 3}', "expected a number"),
        ('{"type": "action", "values": [1]}', "list of 2"),
        ('{"type": "action", "values": [1, 101]}', r"values\[1\]"),
        ('{"type": "reset", "seed": -1}', "seed"),
        ('{"type": "record"}', "'on'"),
        ('{"type": "open", "path": "/etc/passwd"}', "unknown message type"),
        ("[1, 2]", "object with a 'type'"),
        ("{nope", "not valid JSON"),
        ('{"type": "target", "x": 1, "y": 1, "pad": "' + "x" * 1100 + '"}', "longer than"),
    ],
)
def test_bad_messages_are_refused(text, error):
    with pytest.raises(BadMessage, match=error):
        parse(text, LOW, HIGH, pusht=True)


def test_good_messages_parse():
    assert parse('{"type": "target", "x": 10, "y": 500.5}', LOW, HIGH, True).target == (10, 500.5)
    assert parse('{"type": "action", "values": [-100, 3]}', LOW, HIGH, False).values == [-100, 3]
    assert parse('{"type": "reset", "seed": 7}', LOW, HIGH, True).seed == 7
    with pytest.raises(BadMessage, match="not PushT targets"):
        parse('{"type": "target", "x": 1, "y": 1}', LOW, HIGH, pusht=False)


def test_rate_limit_is_a_token_bucket():
    now = [0.0]
    lim = RateLimit(rate=10, burst=5, clock=lambda: now[0])
    assert [lim.allow() for _ in range(7)] == [True] * 5 + [False] * 2
    now[0] += 0.35  # 3.5 tokens back
    assert [lim.allow() for _ in range(4)] == [True] * 3 + [False]
    assert lim.refused == 3


def test_session_steps_the_model_and_the_real_simulator(world):
    s = PlaySession(world, real=True)
    r0 = s.reset(seed=3)
    assert r0.imagined.shape == (64, 64, 3) and r0.real is not None
    agent0 = np.asarray(r0.agent)
    a = s.action_for(target=(agent0[0] + 500, agent0[1]))
    assert a[0] == 100.0 and abs(a[1]) < 1e-3  # target - agent, clipped to the bounds
    s.start_recording()
    for _ in range(3):
        r = s.step(target=(agent0[0] + 60, agent0[1]))
    assert r.step == 3 and r.latency_ms > 0 and math.isfinite(r.reward)
    # the real simulator went towards the target (right)
    assert s.sim.unwrapped.agent.position[0] > agent0[0] + 20
    data, n = s.stop_recording()
    assert n == 4 and data[4:8] == b"ftyp"  # an mp4
    again = PlaySession(world).reset(seed=3)
    assert np.array_equal(again.real, r0.real) and np.array_equal(again.imagined, r0.imagined)
    s.close()


async def _client(world, **options) -> TestClient:
    client = TestClient(TestServer(make_app(world, **options)))
    await client.start_server()
    return client


async def _frames(ws, n: int) -> list[dict]:
    out = []
    while len(out) < n:
        m = await ws.receive_json(timeout=60)
        if m["type"] == "frame":
            out.append(m)
    return out


async def _until_closed(ws) -> None:
    while (await ws.receive(timeout=60)).type not in (WSMsgType.CLOSE, WSMsgType.CLOSED):
        pass


def test_server_serves_the_page_and_streams_frames(world):
    async def go():
        client = await _client(world)
        try:
            page = await (await client.get("/")).text()
            assert "sampo play" in page and "frames/s" in page
            assert (await client.get("/../pyproject.toml")).status == 404
            ws = await client.ws_connect("/ws")
            spec = await ws.receive_json(timeout=60)
            assert spec["type"] == "spec" and spec["mode"] == "pusht"
            assert "/" not in json.dumps({k: v for k, v in spec.items() if k != "type"})
            await ws.send_str('{"type": "target", "x": 400, "y": 250}')
            await ws.send_str('{"type": "target", "x": "left", "y": 250}')
            frames, error = [], None
            while len(frames) < 3 or error is None:
                m = await ws.receive_json(timeout=60)
                if m["type"] == "frame":
                    frames.append(m)
                elif m["type"] == "error":
                    error = m["error"]
            assert "expected a number" in error
            assert frames[-1]["imagined"].startswith("data:image/png;base64,")
            assert frames[-1]["real"].startswith("data:image/png;base64,")
            assert frames[-1]["latency_ms"] > 0
            await ws.send_str('{"type": "record", "on": true}')
            await _frames(ws, 2)
            await ws.send_str('{"type": "record", "on": false}')
            while True:
                msg = await ws.receive(timeout=60)
                if msg.type == WSMsgType.BINARY:
                    assert msg.data[4:8] == b"ftyp"
                    break
            await ws.close()
        finally:
            await client.close()

    asyncio.run(go())


def test_server_refuses_other_origins_floods_and_oversized_messages(world):
    async def go():
        client = await _client(world, rate=5.0, burst=5.0)
        try:
            with pytest.raises(WSServerHandshakeError) as exc:
                await client.ws_connect("/ws", headers={"Origin": "http://elsewhere.example"})
            assert exc.value.status == 403
            ws = await client.ws_connect("/ws")
            for _ in range(400):
                await ws.send_str('{"type": "pause"}')
            await _until_closed(ws)
            assert ws.close_code == 1008
            ws = await client.ws_connect("/ws")
            await ws.send_str("x" * 5000)
            await _until_closed(ws)
            assert ws.close_code == 1009  # message too big
        finally:
            await client.close()

    asyncio.run(go())


def test_other_action_spaces_play_from_held_out_episodes(tmp_path):
    from tests.helpers.task_world import tiny_world

    model, tok, store = tiny_world(tmp_path)
    model.save_pretrained(tmp_path / "ckpt", tokenizer=tok)
    with pytest.raises(ValueError, match="--data"):
        load_play_world(tmp_path / "ckpt")
    w = load_play_world(tmp_path / "ckpt", store.root)
    spec = w.spec()
    assert spec["mode"] == "actions" and not spec["real_available"] and spec["high"] == [2.0, 2.0]
    s = PlaySession(w, real=True)
    r = s.reset(seed=1)
    assert r.real is None and s.sim is None
    r = s.step(values=[1.5, -0.5])
    assert r.step == 1 and r.imagined.shape == (64, 64, 3) and list(r.action) == [1.5, -0.5]
    with pytest.raises(BadMessage, match="not PushT targets"):
        parse('{"type": "target", "x": 1, "y": 1}', spec["low"], spec["high"], w.pusht)
