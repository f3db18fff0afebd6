"""`kill -9` of a real `airdet serve` while classes are being added: the bank on disk always loads, and holds every
class whose add was acknowledged before the kill."""
from __future__ import annotations

import io
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx
import numpy as np
import pytest
from PIL import Image

from airdet.api import Detector
from tests.fixtures import scene_frames, tiny_detector


def png(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()


def serve(tmp_path, ckpt, bank) -> tuple[subprocess.Popen, str, dict]:
    """A real `airdet serve` of ``bank`` on a free port, once it answers: (process, base URL, the write header)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, "-m", "airdet.cli", "serve", "--checkpoint", str(ckpt), "--bank",
                             str(bank), "--port", str(port), "--token-file", str(tmp_path / "token")],
                            env=env, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    for _ in range(300):
        try:
            if httpx.get(base + "/health", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            time.sleep(0.1)
    return proc, base, {"Authorization": "Bearer " + (tmp_path / "token").read_text().strip()}


@pytest.mark.slow
def test_kill_9_during_class_adds_never_loses_the_bank(tmp_path):
    _, ckpt, _ = tiny_detector(tmp_path)
    bank = tmp_path / "served.classes"
    rng = random.Random(0)
    frame = png(scene_frames(1, seed=2)[0])
    acknowledged: set[str] = set()
    for trial in range(4):
        proc, base, auth = serve(tmp_path, ckpt, bank)
        assert httpx.get(base + "/health").json()["classes"] == len(acknowledged)  # every acknowledged class is back

        def adder() -> None:
            for k in range(50):
                name = f"c{trial}_{k}"
                try:
                    r = httpx.post(base + "/classes", headers=auth, timeout=30,
                                   data={"name": name, "boxes": json.dumps([[10, 10, 60, 60]])},
                                   files=[("images", ("a.png", frame, "image/png"))])
                except httpx.HTTPError:
                    return
                if r.status_code == 201:
                    acknowledged.add(name)

        t = threading.Thread(target=adder)
        t.start()
        time.sleep(rng.uniform(0.3, 1.5))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        t.join()
        det = Detector.from_checkpoint(ckpt)
        det.load_classes(bank)  # always loads
        assert acknowledged <= set(det.classes)
        assert len(set(det.classes) - acknowledged) <= 1  # at most the add in flight
        acknowledged = set(det.classes)
    assert len(acknowledged) >= 4  # the trials did add classes before their kills


@pytest.mark.slow
def test_marks_right_and_wrong_are_on_disk_when_acknowledged_even_under_kill_9(tmp_path):
    _, ckpt, _ = tiny_detector(tmp_path)
    bank = tmp_path / "served.classes"
    frames = [png(f) for f in scene_frames(3, seed=5)]
    proc, base, auth = serve(tmp_path, ckpt, bank)
    try:
        def post(path: str, frame: bytes, box: list[int], headers: dict) -> httpx.Response:
            return httpx.post(base + path, headers=headers, timeout=60,
                              data={"name": "star", "boxes": json.dumps([box])},
                              files=[("images", ("f.png", frame, "image/png"))])

        assert post("/classes", frames[0], [10, 10, 60, 60], auth).status_code == 201
        # the console's "right" and "wrong" on a detection: without the token refused, with it acknowledged
        assert post("/classes/star/shots", frames[1], [12, 8, 70, 66], {}).status_code == 401
        assert post("/classes/star/negatives", frames[2], [80, 40, 150, 110], {}).status_code == 401
        assert post("/classes/star/shots", frames[1], [12, 8, 70, 66], auth).json()["shots"] == 2
        assert post("/classes/star/negatives", frames[2], [80, 40, 150, 110], auth).json()["negatives"] == 1
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # right after the last acknowledgment
        proc.wait()
    det = Detector.from_checkpoint(ckpt)
    det.load_classes(bank)
    assert [e.shots for e in det.class_entries()] == [2]
    assert det.negative_counts() == {"star": 1, None: 0}
