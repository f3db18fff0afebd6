"""Hostile and careless inputs against the operator console (HTTP, through FastAPI's TestClient on the real app)
and the shell (each command a subprocess, so a crash is counted, not suffered). Per probe: refused with a clear
error (a 4xx naming the problem; exit 2 with one line), refused but unclear (the right refusal, a message that does
not name the input), accepted wrongly, or crashed (a 5xx, an exception, another exit code, a signal).

    python benchmarks/console_cli_probes.py --out docs/benchmarks
    PYTHONPATH=/path/to/older/checkout python benchmarks/console_cli_probes.py --out /tmp/before   # the same probes
"""
from __future__ import annotations

import argparse
import io
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

OUTCOMES = ("right", "unclear", "wrong", "crashed")


def png(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()


def console_probes(results: list[dict]) -> None:
    from fastapi.testclient import TestClient

    import airdet.service.app as app_module
    from airdet import Detector
    from airdet.service.state import Console

    token = "t" * 24
    auth = {"Authorization": f"Bearer {token}"}
    tmp = Path(tempfile.mkdtemp())
    console = Console(Detector.from_pretrained(), tmp / "site.classes")
    fields = app_module.ServiceConfig.__dataclass_fields__
    extra = {}
    if "allowed_hosts" in fields:  # what `airdet serve` configures for a loopback bind
        from airdet.service.auth import allowed_host_names

        extra["allowed_hosts"] = frozenset(allowed_host_names("127.0.0.1"))
    cfg = app_module.ServiceConfig(token=token, max_upload_bytes=2**20, max_pixels=10**7, **extra)
    client = TestClient(app_module.create_app(console, cfg), base_url="http://127.0.0.1:8000",
                        raise_server_exceptions=False)
    scene = np.asarray(Image.open(next((Path(__file__).resolve().parents[1] / "airdet/assets/demo/queries")
                                        .glob("*.jpg"))).convert("RGB"))

    def add(name, boxes="[[10, 10, 120, 120]]"):
        return client.post("/classes", data={"name": name, "boxes": boxes}, headers=auth,
                           files=[("images", ("a.png", png(scene), "image/png"))])

    def judge(kind: str, response, clear_words: tuple[str, ...] = ()) -> None:
        code = response.status_code
        detail = ""
        try:
            detail = str(response.json().get("detail", ""))
        except Exception:
            pass
        if code >= 500:
            outcome = "crashed"
        elif code >= 400:
            outcome = "right" if all(w in detail for w in clear_words) else "unclear"
        else:
            outcome = "wrong"
        results.append({"area": "console", "probe": kind, "status": code, "outcome": outcome, "detail": detail[:120]})

    assert add("base").status_code == 201
    for path in ("/classes", "/bank", "/metrics", "/stream/frame.jpg?raw=true"):
        judge(f"Host: evil.example, GET {path}", client.get(path, headers={"Host": "evil.example"}))
    deep = "[" * 5000 + "]" * 5000
    judge("PUT /settings with 5,000 nested lists", client.put("/settings", content=deep, headers={
        **auth, "Content-Type": "application/json"}), ("nested",))
    judge("POST /classes with boxes nested 5,000 deep", add("deep", deep), ("nested",))
    judge("POST /classes with a box nested one level too deep", add("deep1", "[[[10, 10, 120, 120]]]"), ("4",))
    for label, name in (("a NUL", "a\x00b"), ("a newline", "a\nb"), ("a terminal escape", "\x1b[31mred"),
                        ("a 1 MB name", "x" * 2**20)):
        judge(f"POST /classes with {label} in the name", add(name), ("class name",))
    r = add("a/b")
    if r.status_code == 201:  # an accepted name must be deletable
        d = client.delete("/classes/a%2Fb", headers=auth)
        results.append({"area": "console", "probe": "DELETE /classes/a%2Fb of an accepted name",
                        "status": d.status_code, "outcome": "right" if d.status_code == 200 else "wrong",
                        "detail": d.text[:120]})
    bomb = io.BytesIO()
    Image.new("1", (20_000, 20_000)).save(bomb, format="PNG")
    r = client.post("/detect", content=bomb.getvalue(), headers={**auth, "Content-Type": "image/png"})
    results.append({"area": "console", "probe": "decompression bomb to /detect (413 documented)",
                    "status": r.status_code, "outcome": "right" if r.status_code == 413 else
                    ("unclear" if r.status_code < 500 else "crashed"), "detail": ""})
    r = client.post("/frames", content=png(np.zeros((1, 70000, 3), np.uint8)),
                    headers={**auth, "Content-Type": "image/png"})
    before = console.metrics()["frames_done"]
    console.post_frame(scene)
    deadline = time.time() + 60
    while time.time() < deadline and console.metrics()["frames_done"] == before:
        time.sleep(0.1)
    alive = console.metrics()["frames_done"] > before
    results.append({"area": "console", "probe": "a 70000x1 PNG to /frames, then a normal frame", "status": r.status_code,
                    "outcome": "right" if r.status_code == 422 and alive else
                    ("wrong" if alive else "crashed"), "detail": "stream alive" if alive else "stream stopped"})
    # the class verbs beyond add: shots, negatives, calibrate; each refusal must leave the classes as they were
    def post_regions(path, boxes, n_images=1):
        return client.post(path, data={"boxes": boxes}, headers=auth,
                           files=[("images", (f"{i}.png", png(scene), "image/png")) for i in range(n_images)])

    listed = client.get("/classes").json()

    def judge_kept(kind, response, clear_words=()):
        judge(kind, response, clear_words)
        if client.get("/classes").json() != listed and results[-1]["outcome"] != "crashed":
            results[-1]["outcome"] = "wrong"  # refused, but the classes changed
            results[-1]["detail"] = "classes changed: " + results[-1]["detail"]

    judge_kept("POST /classes/base/shots with a NaN box", post_regions("/classes/base/shots", "[[NaN, 0, 10, 10]]"),
               ("box",))
    judge_kept("POST /classes/base/shots with 2 boxes for 1 image",
               post_regions("/classes/base/shots", "[[10, 10, 120, 120], [5, 5, 50, 50]]"), ("box",))
    judge_kept("POST /classes/base/shots with 11 images",
               post_regions("/classes/base/shots", json.dumps([[10, 10, 120, 120]] * 11), 11), ("10",))
    judge_kept("POST /classes/nobody/shots (no such class)",
               post_regions("/classes/nobody/shots", "[[10, 10, 120, 120]]"), ("nobody",))
    judge_kept("POST /classes/base/negatives on the class's own shot",
               post_regions("/classes/base/negatives", "[[10, 10, 120, 120]]"), ("own shot",))
    judge_kept("POST /classes/base/negatives with a box outside the image",
               post_regions("/classes/base/negatives", "[[-50, 10, 120, 120]]"), ("outside",))
    judge_kept("POST /classes/base/negatives with boxes as a string", post_regions("/classes/base/negatives", '"x"'),
               ("boxes",))
    for label, body in (("rate 1e400", '{"rate": 1e400}'), ("rate -1", '{"rate": -1}'),
                        ('view "false" (a string)', '{"view": "false"}'), ("a list body", "[1, 2]")):
        judge_kept(f"POST /calibrate with {label}", client.post("/calibrate", content=body, headers={
            **auth, "Content-Type": "application/json"}), ())
    judge_kept("POST /calibrate without the token", client.post("/calibrate", json={"rate": 0.01}))
    add("second")  # two classes: the delete below must write the bank, not remove it
    protos_before = client.get("/classes").json()

    def disk_full(path):
        raise OSError(28, "No space left on device")
    console.detector.save_classes = disk_full
    r = client.delete("/classes/base", headers=auth)
    kept = client.get("/classes").json() == protos_before
    results.append({"area": "console", "probe": "DELETE with a bank that cannot be written", "status": r.status_code,
                    "outcome": ("right" if kept and "No space" in r.text else
                                "unclear" if kept else "wrong"), "detail": r.text[:120]})
    console.close()


def cli_probes(results: list[dict], tmp: Path) -> None:
    demo = Path(__file__).resolve().parents[1] / "airdet" / "assets" / "demo"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    airdet = [sys.executable, "-m", "airdet.cli"]
    bank = tmp / "demo.classes"
    subprocess.run(airdet + ["classes", "add", "--from-coco", str(demo / "supports/instances.json"), "--shots", "1",
                             "--bank", str(bank), "--no-progress"], env=env, capture_output=True, timeout=300)
    empty = tmp / "empty.json"
    empty.write_text(json.dumps({"images": [], "annotations": [], "categories": []}))
    escape = tmp / "escape.json"
    escape.write_text(json.dumps({"images": [{"id": 1, "file_name": "../../../../../../etc/hostname", "width": 10,
                                              "height": 10}], "annotations": [], "categories": [{"id": 1, "name": "a"}]}))
    bad_support = tmp / "support.json"
    bad_support.write_text("{not json")
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    port = taken.getsockname()[1]
    one = str(sorted((demo / "queries").glob("*.jpg"))[0])
    supports = json.loads((demo / "supports/instances.json").read_text())
    shot = min(supports["annotations"], key=lambda a: a["image_id"])
    first_class = next(c["name"] for c in supports["categories"] if c["id"] == shot["category_id"])
    x, y, w, h = shot["bbox"]
    first_file = next(im["file_name"] for im in supports["images"] if im["id"] == shot["image_id"])
    first_shot = (str(demo / "supports" / first_file), f"{x},{y},{x + w},{y + h}")
    probes = [
        ("detect --max-fps 1e-300", ["detect", "--bank", str(bank), "--source", one, "--max-fps", "1e-300",
                                     "--out", str(tmp / "o1"), "--no-progress"], "--max-fps"),
        ("serve --port 99999", ["serve", "--port", "99999"], "--port"),
        ("--threads 100000 presets", ["--threads", "100000", "presets"], "--threads"),
        ("serve on a port in use", ["serve", "--port", str(port)], str(port)),
        ("serve --host 999.1.1.1", ["serve", "--host", "999.1.1.1", "--port", str(port + 1)], "999.1.1.1"),
        ("eval on a COCO file with no images", ["eval", "--method", "template", "--coco", str(empty)], "no images"),
        ("eval with file_name ../../etc/hostname", ["eval", "--method", "template", "--coco", str(escape)],
         "leaves the image folder"),
        ("eval --support-file with bad JSON", ["eval", "--method", "template", "--coco", str(demo / "queries/instances.json"),
                                               "--support-file", str(bad_support), "--max-images", "1", "--groups", "1",
                                               "--shots", "1"], "support.json"),
        ("classes add --box -5,0,10,10", ["classes", "add", "x", "--image", one, "--box", "-5,0,10,10", "--bank",
                                           str(tmp / "x.classes")], "outside"),
        ("classes add --bank that is a folder", ["classes", "add", "x", "--image", one, "--box", "10,10,50,50",
                                                  "--bank", str(tmp)], "folder"),
        ("classes add-shots of a class the bank lacks", ["classes", "add-shots", "nobody", "--image", one, "--box",
                                                         "10,10,50,50", "--bank", str(bank)], "nobody"),
        ("classes add-shots --box 10,10,10,50 (no width)", ["classes", "add-shots", first_class, "--image", one,
                                                             "--box", "10,10,10,50", "--bank", str(bank)], "box"),
        ("classes add-negatives on the class's own shot", ["classes", "add-negatives", first_class, "--image",
                                                           first_shot[0], "--box", first_shot[1], "--bank", str(bank)],
         "own shot"),
        ("classes add-negatives NAME --all", ["classes", "add-negatives", first_class, "--all", "--image", one,
                                              "--box", "10,10,50,50", "--bank", str(bank)], "--all"),
        ("classes calibrate --rate -1", ["classes", "calibrate", "--bank", str(bank), "--background", str(demo / "queries"),
                                         "--rate", "-1"], "--rate"),
        ("classes calibrate --rate nan", ["classes", "calibrate", "--bank", str(bank), "--background",
                                          str(demo / "queries"), "--rate", "nan"], "--rate"),
    ]
    for label, argv, clear in probes:
        try:
            p = subprocess.run(airdet + argv, env=env, capture_output=True, text=True, timeout=120)
            code, err = p.returncode, p.stderr.strip()
        except subprocess.TimeoutExpired:
            code, err = None, "timed out"
        lines = [x for x in err.splitlines() if "deprecated" not in x]
        if code == 2 and len(lines) == 1:
            outcome = "right" if clear in lines[0] else "unclear"
        elif code == 0:
            outcome = "wrong"
        else:
            outcome = "crashed"
        results.append({"area": "shell", "probe": label, "status": code, "outcome": outcome,
                        "detail": (lines[-1] if lines else "")[:120]})
    taken.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/benchmarks")
    args = ap.parse_args()
    results: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        cli_probes(results, Path(tmp))
    console_probes(results)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {area: {o: sum(r["outcome"] == o for r in results if r["area"] == area) for o in OUTCOMES}
               for area in ("console", "shell")}
    (out / "console_cli_probes.json").write_text(json.dumps({"summary": summary, "probes": results}, indent=2))
    for r in results:
        print(f"{r['area']:8s} {r['outcome']:17s} {str(r['status']):5s} {r['probe']}  | {r['detail'][:70]}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
