"""The ``sampo play`` web server (aiohttp): ``GET /`` serves the page, ``GET /ws`` is the
websocket of one session.

- binds 127.0.0.1 unless told otherwise; serves only the page and the socket (no file is read
  from a path a request names, and no path is ever sent to the page);
- refuses a websocket whose ``Origin`` is another site (a page elsewhere cannot drive the model);
- per connection: its own :class:`~sampo.apps.play.session.PlaySession`, messages of at most
  ``MAX_MESSAGE_BYTES`` (longer closes the socket), every message checked
  (:func:`~sampo.apps.play.messages.parse`), a token-bucket rate limit (a client that keeps
  flooding is disconnected), at most ``max_sessions`` sessions at once;
- the model runs in a worker thread, so the server keeps answering while a frame is computed;
  a session steps continuously while it is running and pauses itself after ``idle_s`` seconds
  without a message.

Frames go to the page as JSON (``{"type": "frame", "imagined": "data:image/png;base64,...",
"real": ..., "latency_ms", "step", "agent", "action", "reward", "success"}``); a finished
recording as one binary message (the mp4), announced by ``{"type": "recording"}``.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import io
import json
import time
from importlib import resources
from urllib.parse import urlsplit

import numpy as np
from aiohttp import WSMsgType, web
from PIL import Image

from sampo.apps.play.messages import MAX_MESSAGE_BYTES, BadMessage, RateLimit, parse
from sampo.apps.play.session import PlaySession, PlayWorld

WORLD_KEY = web.AppKey("world", PlayWorld)
OPTIONS_KEY = web.AppKey("options", dict)
SESSIONS_KEY = web.AppKey("sessions", set)
STRIKES = 200  # refused (rate-limited) messages after which a connection is closed


def png_data_url(frame: np.ndarray | None) -> str | None:
    if frame is None:
        return None
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(frame)).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def frame_message(r) -> dict:
    return {
        "type": "frame",
        "step": r.step,
        "imagined": png_data_url(r.imagined),
        "real": png_data_url(r.real),
        "latency_ms": round(r.latency_ms, 2),
        "agent": r.agent,
        "action": [round(float(x), 3) for x in r.action],
        "reward": round(r.reward, 4),
        "success": None if r.success is None else round(float(r.success), 4),
    }


def _same_origin(request: web.Request) -> bool:
    origin = request.headers.get("Origin")
    if origin is None:  # not a browser (a script on this machine): nothing to protect
        return True
    return urlsplit(origin).netloc == request.host


async def page(request: web.Request) -> web.Response:
    html = resources.files("sampo.apps.play").joinpath("page.html").read_text("utf-8")
    return web.Response(text=html, content_type="text/html",
                        headers={"Cache-Control": "no-store"})  # fmt: skip


class Connection:
    """The state of one websocket: its session, the latest command, flags for the runner."""

    def __init__(self, ws: web.WebSocketResponse, session: PlaySession, options: dict):
        self.ws, self.session, self.options = ws, session, options
        self.target = None
        self.values = None
        self.running = True
        self.pending: list = []  # reset / record / real commands, applied between steps
        self.last_input = time.monotonic()
        self.wake = asyncio.Event()
        self.closed = False

    async def send(self, obj) -> None:
        if not self.ws.closed:
            await self.ws.send_str(json.dumps(obj))

    async def run(self) -> None:
        """Step the session while it is running; apply control commands between steps."""
        loop = asyncio.get_running_loop()
        s, opts = self.session, self.options
        r = await loop.run_in_executor(None, s.reset, 0)
        await self.send(frame_message(r))
        min_dt = 1.0 / opts["max_fps"] if opts.get("max_fps") else 0.0
        while not self.closed and not self.ws.closed:
            while self.pending:
                await self.apply(self.pending.pop(0))
            idle = time.monotonic() - self.last_input > opts["idle_s"]
            if not self.running or idle:
                if idle and self.running:
                    self.running = False
                    await self.send({"type": "paused", "reason": "idle"})
                self.wake.clear()
                await self.wake.wait()
                continue
            t0 = time.monotonic()
            r = await loop.run_in_executor(None, s.step, self.target, self.values)
            await self.send(frame_message(r))
            rest = min_dt - (time.monotonic() - t0)
            await asyncio.sleep(max(rest, 0.0))  # also yields to the receiver

    async def apply(self, cmd) -> None:
        loop = asyncio.get_running_loop()
        s = self.session
        if cmd.type == "reset":
            self.target = None
            r = await loop.run_in_executor(None, s.reset, cmd.seed or 0)
            await self.send(frame_message(r))
        elif cmd.type == "record" and cmd.on:
            s.start_recording()
            await self.send({"type": "recording_started"})
        elif cmd.type == "record":
            data, n = await loop.run_in_executor(None, s.stop_recording)
            await self.send({"type": "recording", "frames": n, "bytes": len(data)})
            if data and not self.ws.closed:
                await self.ws.send_bytes(data)
        elif cmd.type == "real":
            s.real_on = bool(cmd.on and s.world.pusht)
            if s.real_on:
                r = await loop.run_in_executor(None, s.reset, 0)
                await self.send(frame_message(r))

    def handle(self, cmd) -> None:
        self.last_input = time.monotonic()
        if cmd.type == "target":
            self.target = cmd.target
        elif cmd.type == "action":
            self.values = cmd.values
        elif cmd.type == "pause":
            self.running = False
        elif cmd.type == "resume":
            self.running = True
        else:
            self.pending.append(cmd)
        self.wake.set()


async def websocket(request: web.Request) -> web.StreamResponse:
    app = request.app
    world, opts, sessions = app[WORLD_KEY], app[OPTIONS_KEY], app[SESSIONS_KEY]
    if not _same_origin(request):
        raise web.HTTPForbidden(text="websocket from another origin")
    if len(sessions) >= opts["max_sessions"]:
        raise web.HTTPServiceUnavailable(text="too many sessions")
    ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE_BYTES, heartbeat=30.0)
    await ws.prepare(request)
    loop = asyncio.get_running_loop()
    session = await loop.run_in_executor(None, PlaySession, world, opts["real"])
    conn = Connection(ws, session, opts)
    sessions.add(conn)
    await conn.send(world.spec())
    runner = asyncio.create_task(conn.run())
    limit = RateLimit(opts["rate"], opts["burst"])
    m = world.meta
    try:
        async for msg in ws:
            if msg.type == WSMsgType.ERROR:
                break
            if not limit.allow():
                if limit.refused == 1 or limit.refused % 50 == 0:
                    await conn.send({"type": "error", "error": "rate limit: message dropped"})
                if limit.refused >= STRIKES:
                    await ws.close(code=1008, message=b"rate limit")
                    break
                continue
            try:
                data = msg.data if msg.type == WSMsgType.TEXT else b""
                conn.handle(parse(data, list(m.action_low), list(m.action_high), world.pusht))
            except BadMessage as exc:
                await conn.send({"type": "error", "error": str(exc)})
    finally:
        conn.closed = True
        conn.wake.set()
        sessions.discard(conn)
        with contextlib.suppress(Exception):  # the socket went away mid-send
            await runner
        await loop.run_in_executor(None, session.close)
    return ws


def make_app(
    world: PlayWorld,
    real: bool = True,
    max_fps: float = 0.0,
    idle_s: float = 120.0,
    max_sessions: int = 4,
    rate: float = 60.0,
    burst: float = 120.0,
) -> web.Application:
    """The aiohttp application of ``sampo play`` for a loaded :class:`PlayWorld`."""  # fmt: skip
    app = web.Application(client_max_size=4096)
    app[WORLD_KEY] = world
    app[OPTIONS_KEY] = {"real": real, "max_fps": max_fps, "idle_s": idle_s,
                        "max_sessions": max_sessions, "rate": rate, "burst": burst}  # fmt: skip
    app[SESSIONS_KEY] = set()
    app.router.add_get("/", page)
    app.router.add_get("/ws", websocket)
    return app
