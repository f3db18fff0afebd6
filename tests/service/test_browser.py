"""The console page in a real browser (Debian's Chromium driven by Playwright): box an object on a paused frame,
name it, submit, see a detection of that class on a later frame, pause on it and mark the detection right (a
second shot), mark a look-alike wrong, calibrate on the boxed frames, and add a box redrawn on a paused frame as a
third shot of the class picked from the list. Writes docs/img/console.png when asked (AIRDET_CONSOLE_SCREENSHOT=path): the paused frame with its
detections and their buttons."""
from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).parents[2]
DEMO = ROOT / "airdet" / "assets" / "demo" / "queries"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium on this machine (apt-get install chromium)")
def test_box_a_class_in_the_browser_and_see_it_detected(tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api")
    port = free_port()
    token_file = tmp_path / "token"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, "-m", "airdet.cli", "serve", "--bank", str(tmp_path / "site.classes"),
                             "--port", str(port), "--token-file", str(token_file), "--score-threshold", "0.25"],
                            env=env, stderr=subprocess.PIPE, text=True)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                if httpx.get(base + "/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        token = token_file.read_text().strip()
        auth = {"Authorization": f"Bearer {token}", "Content-Type": "image/jpeg"}

        def post(name: str) -> None:
            assert httpx.post(base + "/frames", content=(DEMO / name).read_bytes(), headers=auth,
                              timeout=30).status_code == 202

        post("00000.jpg")  # the satellite antenna at 189,205-409,445
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--headless=new"])
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            # the page runs under the console's Content-Security-Policy: anything it blocks is a bug of the page
            blocked = []
            page.on("console", lambda m: blocked.append(m.text) if "Content Security Policy" in m.text else None)

            def wait_for(expression: str, timeout: int) -> None:
                # polled from here: Playwright's wait_for_function compiles its predicate with eval, which the
                # page's policy (rightly) refuses
                end = time.time() + timeout / 1000
                while not page.evaluate(expression):
                    assert time.time() < end, f"timed out waiting for {expression}"
                    page.wait_for_timeout(100)

            def resume_on(name: str) -> None:
                """Back to the live view, a new frame posted, and its detections processed by the stream."""
                page.click("#resume")
                seen = httpx.get(base + "/stream/latest", timeout=10).json()["seq"]
                post(name)
                deadline = time.time() + 120
                while httpx.get(base + "/stream/latest", timeout=10).json()["seq"] == seen and time.time() < deadline:
                    time.sleep(0.2)

            page.goto(f"{base}/?token={token}")
            wait_for("document.getElementById('live').naturalWidth > 0", timeout=60_000)
            page.click("#pause")
            page.wait_for_selector("#draw:not([hidden])")
            page.wait_for_timeout(300)
            canvas = page.locator("#draw").bounding_box()
            scale = canvas["width"] / 640

            def to_page(x: float, y: float) -> tuple[float, float]:
                return canvas["x"] + x * scale, canvas["y"] + y * scale

            page.fill("#class-name", "satellite antenna")
            page.mouse.move(*to_page(189, 205))
            page.mouse.down()
            page.mouse.move(*to_page(300, 330), steps=5)
            page.mouse.move(*to_page(409, 445), steps=5)
            page.mouse.up()
            page.click("#add-shot")
            page.click("#submit")
            page.wait_for_selector("#classes li[data-name='satellite antenna'] img", timeout=60_000)
            classes = httpx.get(base + "/classes", timeout=10).json()["classes"]
            assert classes == [{"name": "satellite antenna", "shots": 1, "negatives": 0}]
            # a later frame with the antenna (00003: at a different place and size)
            post("00003.jpg")
            wait_for("[...document.querySelectorAll('#detections li')]"
                                   ".some((li) => li.textContent.startsWith('satellite antenna'))", timeout=120_000)
            # pause on it and mark the detection right: its box on this frame becomes the class's second shot
            page.click("#pause")
            button = page.locator("#detections li", has_text="satellite antenna").locator("button.mark-right").first
            button.wait_for(timeout=60_000)
            shot = os.environ.get("AIRDET_CONSOLE_SCREENSHOT")
            page.screenshot(path=shot or str(tmp_path / "console.png"))
            button.click()
            wait_for("document.getElementById('message').textContent.includes('2 shots')",
                                   timeout=60_000)
            # a frame without an antenna where the model sees one (00001: the sticker on the cat's eye):
            # mark it wrong, and it becomes a negative of the class
            resume_on("00001.jpg")
            wait_for("document.getElementById('status').textContent.startsWith('live')"
                                   " && [...document.querySelectorAll('#detections li')]"
                                   ".some((li) => li.textContent.startsWith('satellite antenna'))", timeout=120_000)
            page.wait_for_timeout(1500)  # the page's poll shows the new frame
            page.click("#pause")
            wrong = page.locator("#detections li", has_text="satellite antenna").locator("button.mark-wrong").first
            wrong.wait_for(timeout=60_000)
            wrong.click()
            wait_for("document.getElementById('message').textContent.includes('1 negative')",
                                   timeout=60_000)
            wait_for("document.querySelector(\"#classes li[data-name='satellite antenna']\")"
                                   ".textContent.includes('1 negative')", timeout=60_000)
            shot = os.environ.get("AIRDET_CONSOLE_SCREENSHOT_WRONG")
            page.screenshot(path=shot or str(tmp_path / "console_wrong.png"))
            # calibrate on the two frames the shots were boxed on (00000, 00003), their antennas left out
            page.click("#calibrate")
            wait_for("document.getElementById('message').textContent.startsWith('calibrated on 2 "
                                   "frames')", timeout=120_000)
            assert page.is_checked("#calibrated")
            # a miss added from the page: on a paused frame the antenna's detected box is taken up ("adjust"),
            # redrawn tighter and added as a shot of the class picked from the list
            resume_on("00003.jpg")
            page.wait_for_timeout(1500)
            page.click("#pause")
            adjust = page.locator("#detections li", has_text="satellite antenna").locator("button.mark-adjust").first
            adjust.wait_for(timeout=60_000)
            adjust.click()
            assert page.input_value("#shot-class") == "satellite antenna"
            x1, y1, x2, y2 = page.evaluate("box")
            dx, dy = 0.04 * (x2 - x1), 0.04 * (y2 - y1)
            canvas = page.locator("#draw").bounding_box()
            scale = canvas["width"] / 640
            page.mouse.move(*to_page(x1 + dx, y1 + dy))
            page.mouse.down()
            page.mouse.move(*to_page(x2 - dx, y2 - dy), steps=5)
            page.mouse.up()
            tight = page.evaluate("box")
            assert abs(tight[0] - (x1 + dx)) < 3 and abs(tight[2] - (x2 - dx)) < 3
            page.click("#add-to-class")
            wait_for("document.getElementById('message').textContent.includes('3 shots')", timeout=60_000)
            assert not blocked, blocked
            browser.close()
        assert httpx.get(base + "/classes", timeout=10).json()["classes"] == [{"name": "satellite antenna",
                                                                               "shots": 3, "negatives": 1}]
        assert httpx.get(base + "/settings", timeout=10).json()["calibrated_scores"] is True
        latest = httpx.get(base + "/stream/latest", timeout=10).json()  # (the stream's last frame, not the pause)
        assert any(d["name"] == "satellite antenna" for d in latest["detections"]), json.dumps(latest)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert (tmp_path / "site.classes").is_file()
