"""End to end in a real browser: ``sampo play`` with the shipped model, driven from headless
Chromium (Debian's ``chromium``, which scripts/test.sh installs when missing) through
Playwright pointed at that executable (no browser download).

The pointer is moved to a target beside the agent, twice (along x, then along y); the agent in the
imagined frames (located by sampo.data.pusht_detect) must move towards it, and the page must show
a frame rate. The screenshot of the page goes to tests/artifacts/play.png (and $OUT/play.png
when OUT is set)."""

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


@pytest.mark.slow
def test_play_in_headless_chromium(server):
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
            page.wait_for_function(
                "window.sampoPlay && window.sampoPlay.count >= 2", timeout=120_000
            )
            box = page.locator("#imagined").bounding_box()
            world = page.evaluate("window.sampoPlay.spec.world")
            moves = []
            for axis in (0, 1):
                start = agent_in(page.evaluate("window.sampoPlay.lastFrame"))
                assert np.isfinite(start).all(), "no agent in the imagined frame"
                sign = 1.0 if start[axis] < world / 2 else -1.0
                target = start.copy()
                target[axis] += sign * 140.0
                n0 = page.evaluate("window.sampoPlay.count")
                x = box["x"] + target[0] / world * box["width"]
                y = box["y"] + target[1] / world * box["height"]
                page.mouse.move(x, y, steps=4)
                page.wait_for_function(f"window.sampoPlay.count >= {n0 + 10}", timeout=180_000)
                end = agent_in(page.evaluate("window.sampoPlay.lastFrame"))
                d = end - start
                moves.append((axis, sign, d))
                along, across = sign * d[axis], abs(d[1 - axis])
                assert along > 40.0 and across < along, f"agent moved {d} for target {target}"
            fps = float(page.locator("#fps").inner_text())
            latency = float(page.locator("#latency").inner_text())
            assert fps > 0 and latency > 0
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "play.png"))
            if os.environ.get("OUT"):
                page.screenshot(path=str(Path(os.environ["OUT"]) / "play.png"))
            print(f"play: {fps} frames/s shown, step latency {latency} ms, moves {moves}")
        finally:
            browser.close()
