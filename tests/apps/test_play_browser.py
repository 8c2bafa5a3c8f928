"""End to end in a real browser: ``sampo play`` with the shipped model, driven from headless
Chromium (Debian's ``chromium``, which scripts/test.sh installs when missing) through
Playwright pointed at that executable (no browser download).

From the same reset (seed 0, the page paused), the pointer is put beside the agent in each of
four directions, in one event that resumes the page; after six frames the agent (located by
sampo.data.pusht_detect) must have gone towards it: in the real simulator driven by the same
actions (the page, the server, the action mapping), and in the imagined frames (the world model
follows). The page must show a frame rate and a latency.
The screenshot of the page goes to tests/artifacts/play.png (and $OUT/play.png when OUT is
set)."""

from __future__ import annotations

import base64
import io
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sampo.data.pusht_detect import detect

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def chromium() -> str:
    exe = os.environ.get("SAMPO_CHROMIUM") or next(
        filter(None, map(shutil.which, CANDIDATES)), None
    )
    if not exe:
        pytest.fail(
            "headless Chromium not found: scripts/test.sh installs Debian's package "
            "(apt-get update && apt-get install -y chromium); or set SAMPO_CHROMIUM to a browser"
        )
    return exe


@pytest.fixture(scope="module")
def server():
    from sampo.control.pretrained import available

    if "pusht" not in available():
        pytest.fail("no shipped pusht model in src/sampo/pretrained_models (ship_pretrained.py)")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "sampo.cli", "play", "--port", "0", "--idle", "300"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )  # fmt: skip
    url, seen, t0 = None, [], time.time()
    while time.time() - t0 < 180 and url is None:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
        seen.append(line)
        m = re.search(r"serving (http://\S+)", line)
        url = m.group(1) if m else None
    if url is None:
        proc.kill()
        pytest.fail("sampo play did not start:\n" + "".join(seen))
    yield url
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()


def frame_of(data_url: str) -> np.ndarray:
    png = base64.b64decode(data_url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def agent_in(data_url: str) -> np.ndarray:
    return np.asarray(detect(frame_of(data_url)).agent, dtype=np.float64)


DIRECTIONS = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))
OFFSET = 80.0  # world units from the agent to the pointer (the action is clipped at 100)
FRAMES = 6  # frames imagined after each pointer move


def steer(page, box, world: float, direction) -> dict:
    """Pause the page and reset it (seed 0): the reset frame is step 0 and nothing runs after
    it; read the agent there. Then one pointer event ``OFFSET`` beside the agent along
    ``direction``, which resumes the page: every frame from step 1 on is computed towards that
    one target, so what the frame of step ``FRAMES`` shows does not depend on the page's timing.
    The agent's displacement along ``direction`` in the imagined and the real frames."""
    n0 = page.evaluate("window.sampoPlay.count")
    page.evaluate("window.sampoPlay.pause(); window.sampoPlay.reset(0)")
    page.wait_for_function(f"window.sampoPlay.count > {n0} && window.sampoPlay.step === 0",
                           timeout=120_000)  # fmt: skip
    page.evaluate("window.sampoPlay.history = []")  # paused: nothing arrives until the move
    im0 = agent_in(page.evaluate("window.sampoPlay.lastFrame"))
    re0 = agent_in(page.evaluate("window.sampoPlay.lastReal"))
    assert np.isfinite(im0).all() and np.isfinite(re0).all(), "no agent in the reset frames"
    d = np.asarray(direction)
    target = np.clip(im0 + OFFSET * d, 0.0, world)
    page.mouse.move(box["x"] + target[0] / world * box["width"],
                    box["y"] + target[1] / world * box["height"])  # fmt: skip
    at = f"window.sampoPlay.history.find((h) => h.step === {FRAMES})"
    page.wait_for_function(f"{at} !== undefined", timeout=180_000)
    shown = page.evaluate(at)
    im1, re1 = agent_in(shown["imagined"]), agent_in(shown["real"])
    return {"direction": direction, "imagined": float((im1 - im0) @ d) if np.isfinite(im1).all()
            else None, "real": float((re1 - re0) @ d)}  # fmt: skip


@pytest.fixture(scope="module")
def session(server):
    """One browser session: reset, then the pointer beside the agent in each direction."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("playwright is not installed: it is a dev dependency (pip install -e .[dev])")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium(), headless=True,
                                    args=["--no-sandbox"])  # fmt: skip
        try:
            page = browser.new_page(viewport={"width": 900, "height": 640})
            page.goto(server)
            page.wait_for_function("window.sampoPlay && window.sampoPlay.count >= 2",
                                   timeout=120_000)  # fmt: skip
            box = page.locator("#imagined").bounding_box()
            world = page.evaluate("window.sampoPlay.spec.world")
            first = page.evaluate("window.sampoPlay.lastFrame")
            moves = [steer(page, box, world, d) for d in DIRECTIONS]
            fps = float(page.locator("#fps").inner_text())
            latency = float(page.locator("#latency").inner_text())
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "play.png"))
            if os.environ.get("OUT"):
                page.screenshot(path=str(Path(os.environ["OUT"]) / "play.png"))
            last = page.evaluate("window.sampoPlay.lastFrame")
        finally:
            browser.close()
    print(f"play: {fps} frames/s shown, step latency {latency} ms, moves {moves}")
    return {"fps": fps, "latency": latency, "first": first, "last": last, "moves": moves}


@pytest.mark.slow
def test_play_in_headless_chromium(session):
    # the page: a frame rate and a latency shown, frames that change
    assert session["fps"] > 0 and session["latency"] > 0
    assert not np.array_equal(frame_of(session["first"]), frame_of(session["last"]))
    # pointer -> action -> frames, end to end: the real simulator, driven by the same actions,
    # went towards the pointer (by 30 world units on average), in at least three of the four
    # directions: from other starts the T block can stand in the way of one, or hide the agent
    # from the finder (nan); from seed 0 it went 106, 63, 124 and 76 units (right, left, down,
    # up; the actions come from the imagined agent, so the real one overshoots the pointer)
    real = [m["real"] for m in session["moves"] if np.isfinite(m["real"])]
    assert sum(r > 5.0 for r in real) >= 3 and np.mean(real) > 30.0, session["moves"]


@pytest.mark.slow
def test_the_imagined_agent_follows_the_pointer(session):
    # the world model follows: its imagined agent went towards the pointer (on average by more
    # than a pixel, 8 world units, and in at least three of the four directions). The run is
    # deterministic (one pointer event from a paused reset); the shipped model of 2026-12-22
    # goes left, up and down (82, 75, 74 units) and loses the agent to the right, near the wall
    # (benchmarks/steer_from_rest.py --loop page measures it over 64 start-direction pairs)
    moves = session["moves"]
    imagined = [m["imagined"] for m in moves]
    toward = [x for x in imagined if x is not None and x > 0]
    mean = float(np.mean([x if x is not None else 0.0 for x in imagined]))
    assert mean > 8.0 and len(toward) >= 3, (
        f"the imagined agent did not follow the pointer: displacement along it {imagined} "
        f"(world units; the real simulator's {[m['real'] for m in moves]})"
    )
