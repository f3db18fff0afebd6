"""Load test of the console service on loopback: C clients x N `POST /detect` calls, errors and latency
percentiles, and the service's overhead per frame against `Detector.detect` alone on the same image.

    python benchmarks/console_load.py --threads 2 --clients 4 --requests 100 --out docs/benchmarks

The service is a real `airdet serve` process (shipped airdet_lite0, the demo set's "satellite antenna" from 3 shots);
the clients are threads of this process with httpx. Requests are served in order by the model thread, so the
latency of one call grows with the queue: p50/p99 are what 4 concurrent clients see, and "service ms/frame" is the
wall time over all calls divided by their number (the throughput a client sees), against `Detector.detect` on the
same JPEG in this process with the same thread count.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import torch

from airdet import Detector
from airdet.data.dataset import load_coco

DEMO = Path(__file__).resolve().parents[1] / "airdet" / "assets" / "demo"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--requests", type=int, default=100, help="per client")
    ap.add_argument("--out", default="docs/benchmarks")
    args = ap.parse_args()
    supports = load_coco(DEMO / "supports" / "instances.json")
    cid = supports.category_id("satellite antenna")
    anns = sorted(supports.annotations_of_category(cid), key=lambda a: a.id)[:3]
    query = (DEMO / "queries" / "00000.jpg").read_bytes()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
        proc = subprocess.Popen([sys.executable, "-m", "airdet.cli", "--threads", str(args.threads), "serve",
                                 "--bank", str(tmp / "b.classes"), "--port", str(port), "--token-file",
                                 str(tmp / "token")], env=env, stderr=subprocess.DEVNULL)
        base = f"http://127.0.0.1:{port}"
        try:
            for _ in range(600):
                try:
                    if httpx.get(base + "/health", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.2)
            auth = {"Authorization": "Bearer " + (tmp / "token").read_text().strip()}
            files = [("images", (f"{i}.jpg", supports.image_path(a.image_id).read_bytes(), "image/jpeg"))
                     for i, a in enumerate(anns)]
            r = httpx.post(base + "/classes", headers=auth, files=files, timeout=60,
                           data={"name": "satellite antenna", "boxes": json.dumps([a.bbox_xyxy for a in anns])})
            r.raise_for_status()
            httpx.post(base + "/detect", content=query, headers={**auth, "Content-Type": "image/jpeg"}, timeout=60)
            latencies: list[float] = []
            errors = [0]
            lock = threading.Lock()

            def client() -> None:
                with httpx.Client(timeout=300) as c:
                    for _ in range(args.requests):
                        t0 = time.perf_counter()
                        try:
                            ok = c.post(base + "/detect", content=query,
                                        headers={**auth, "Content-Type": "image/jpeg"}).status_code == 200
                        except httpx.HTTPError:
                            ok = False
                        dt = (time.perf_counter() - t0) * 1000
                        with lock:
                            latencies.append(dt)
                            errors[0] += not ok

            t0 = time.perf_counter()
            threads = [threading.Thread(target=client) for _ in range(args.clients)]
            for t in threads:
                t.start()
            health = []
            while any(t.is_alive() for t in threads):
                h0 = time.perf_counter()
                httpx.get(base + "/health", timeout=30)
                health.append((time.perf_counter() - h0) * 1000)
                time.sleep(0.5)
            for t in threads:
                t.join()
            wall = time.perf_counter() - t0
            server_ms = httpx.get(base + "/metrics", timeout=10).json()["detect_ms_mean"]
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    torch.set_num_threads(args.threads)
    det = Detector.from_pretrained()
    det.add_class("satellite antenna", [supports.image_path(a.image_id) for a in anns], [a.bbox_xyxy for a in anns])
    path = DEMO / "queries" / "00000.jpg"
    det.detect(path)
    t1 = time.perf_counter()
    n_alone = 20
    for _ in range(n_alone):
        det.detect(path)
    alone = (time.perf_counter() - t1) / n_alone * 1000
    n = len(latencies)
    q = statistics.quantiles(latencies, n=100)
    row = {"requests": n, "errors": errors[0], "p50_ms": round(q[49], 1), "p99_ms": round(q[98], 1),
           "service_ms_per_frame": round(wall / n * 1000, 1), "server_detect_ms_mean": server_ms,
           "detector_alone_ms": round(alone, 1), "overhead_pct": round((wall / n * 1000 / alone - 1) * 100, 1),
           "service_minus_server_detect_ms": round(wall / n * 1000 - server_ms, 1),
           "health_max_ms_during_load": round(max(health), 1) if health else None}
    command = (f"python benchmarks/console_load.py --threads {args.threads} --clients {args.clients} "
               f"--requests {args.requests}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "console_load.json").write_text(json.dumps({"command": command, **row}, indent=2))
    md = ["# Console service under load", "", f"`{command}`: a real `airdet serve` on loopback (shipped "
          f"airdet_lite0, 1 class from 3 shots, {args.threads} threads), {args.clients} client threads posting the "
          "demo query 00000.jpg (640x480 JPEG) as a raw body.", "",
          "| requests | errors | p50 ms | p99 ms | service ms/frame | detect in server, ms | Detector.detect alone, ms "
          "| vs alone | service - server detect, ms | /health max ms under load |",
          "|---|---|---|---|---|---|---|---|---|---|",
          f"| {n} | {errors[0]} | {row['p50_ms']} | {row['p99_ms']} | {row['service_ms_per_frame']} | {server_ms} | "
          f"{row['detector_alone_ms']} | {row['overhead_pct']:+} % | {row['service_minus_server_detect_ms']} | "
          f"{row['health_max_ms_during_load']} |", "",
          "*vs alone* compares with `Detector.detect` timed in this process after the load test, while the 4 client "
          "threads no longer compete for the cores; *service - server detect* is the HTTP, decoding and queueing "
          "cost per frame inside the same run (the server's mean detect time comes from its /metrics)."]
    (out / "console_load.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
