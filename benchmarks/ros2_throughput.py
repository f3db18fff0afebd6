"""ROS 2 node throughput: frames per second and latency for 1, 2 and 4 cameras over a real DDS (Fast DDS from the PyPI
wheels, a private domain), the shipped model with the demo's 5 classes (3 shots each).

Each camera publishes the demo's query scenes (640x480 rgb8 ``sensor_msgs/Image``) at ``--rate`` Hz, faster than the
node can detect them, for ``--seconds``; the node keeps each camera's newest frame and detects the waiting frames of
every camera in one engine call (``airdet.ros.cameras.CameraHub``). Measured here, per camera: detection messages
received per second, and latency, from a frame's stamp (its publish time) to its detections' arrival. Time it on an
idle machine: the node's threads and this publisher share the cores.

    python benchmarks/ros2_throughput.py --cameras 1 2 4 --threads 2 --engine onnxruntime --one-at-a-time --out docs/benchmarks
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def image_msg(rgb: np.ndarray, stamp_ns: int, frame_id: str):
    from sensor_msgs.msg import Image

    msg = Image()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.header.frame_id = frame_id
    msg.height, msg.width, msg.encoding, msg.step = rgb.shape[0], rgb.shape[1], "rgb8", rgb.shape[1] * 3
    msg.data = rgb.tobytes()
    return msg


def demo_bank(path: Path, shots: int) -> list[str]:
    """A bank of the demo's classes from their first ``shots`` support images."""
    from airdet import Detector
    from airdet.classes.coco import coco_shots
    from airdet.pretrained import DEMO_SET

    det = Detector.from_pretrained("airdet_lite0")
    for name, images, boxes in coco_shots(DEMO_SET / "supports" / "instances.json", DEMO_SET / "supports", shots):
        det.add_class(name, images, boxes)
    det.save_classes(path)
    return list(det.classes)


def run(cameras: int, args: argparse.Namespace, bank: Path, frames: list[np.ndarray], one_at_a_time: bool = False
        ) -> dict:
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    topics = [f"/cam{i}/image" for i in range(cameras)]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    node = subprocess.Popen([sys.executable, "-m", "airdet.ros2.node", "--ros-args",
                             "-p", f"image_topics:=[{', '.join(topics)}]", "-p", f"bank:={bank}",
                             "-p", f"threads:={args.threads}", "-p", f"engine:={args.engine}",
                             "-p", f"batch_cameras:={'false' if one_at_a_time else 'true'}"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    test = rclpy.create_node(f"airdet_throughput_{cameras}")
    arrivals: dict[str, list[tuple[float, float]]] = {t: [] for t in topics}  # (arrival, latency ms)

    def on_detections(topic: str):
        def handle(msg: String) -> None:
            rec = json.loads(msg.data)
            now = time.time_ns()
            sent = rec["stamp"]["sec"] * 1_000_000_000 + rec["stamp"]["nanosec"]
            arrivals[topic].append((now / 1e9, (now - sent) / 1e6))
        return handle

    for t in topics:
        test.create_subscription(String, f"{t}/airdet/detections", on_detections(t), 50)
    pubs = [test.create_publisher(Image, t, qos_profile_sensor_data) for t in topics]
    period, k = 1.0 / args.rate, 0
    try:
        # warm-up: publish until every camera has had an answer (the node loads the model first)
        deadline = time.time() + 180
        while not all(arrivals.values()):
            assert time.time() < deadline, "the node answered no camera within 180 s"
            assert node.poll() is None, node.stderr.read()
            for i, p in enumerate(pubs):
                p.publish(image_msg(frames[(k + i) % len(frames)], time.time_ns(), f"cam{i}"))
            k += 1
            rclpy.spin_once(test, timeout_sec=period)
        for v in arrivals.values():
            v.clear()
        start = time.time()
        next_pub = start
        while time.time() < start + args.seconds:
            if time.time() >= next_pub:
                for i, p in enumerate(pubs):
                    p.publish(image_msg(frames[(k + i) % len(frames)], time.time_ns(), f"cam{i}"))
                k += 1
                next_pub += period
            rclpy.spin_once(test, timeout_sec=max(0.0, min(period, next_pub - time.time())))
        end = time.time()
        for _ in range(20):  # answers to frames already taken
            rclpy.spin_once(test, timeout_sec=0.05)
    finally:
        node.send_signal(signal.SIGINT)
        try:
            node.wait(timeout=30)
        except subprocess.TimeoutExpired:
            node.kill()
        test.destroy_node()
    per_camera = {}
    for t, rows in arrivals.items():
        inside = [lat for at, lat in rows if at <= end]
        per_camera[t] = {"fps": len(inside) / (end - start),
                         "latency_ms_median": float(np.median(inside)) if inside else None,
                         "latency_ms_p90": float(np.percentile(inside, 90)) if inside else None}
    fps = [c["fps"] for c in per_camera.values()]
    lat = [c["latency_ms_median"] for c in per_camera.values() if c["latency_ms_median"] is not None]
    return {"cameras": cameras, "batched": not one_at_a_time, "published_hz_per_camera": args.rate,
            "seconds": end - start,
            "fps_per_camera_mean": float(np.mean(fps)), "fps_total": float(np.sum(fps)),
            "latency_ms_median": float(np.median(lat)) if lat else None, "per_camera": per_camera}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cameras", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--engine", default="onnxruntime", choices=["torch", "onnxruntime"])
    parser.add_argument("--rate", type=float, default=10.0, help="frames per second each camera publishes")
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--shots", type=int, default=3)
    parser.add_argument("--one-at-a-time", action="store_true",
                        help="also run each camera count with the node detecting one camera's frame per call "
                             "(batch_cameras:=false), to compare with the batched default")
    parser.add_argument("--out", default="docs/benchmarks")
    args = parser.parse_args()
    import rclpy

    from airdet.images import load_image
    from airdet.pretrained import DEMO_SET

    os.environ["ROS_DOMAIN_ID"] = str(random.Random(os.getpid()).randint(100, 200))
    frames = [load_image(p) for p in sorted((DEMO_SET / "queries").glob("*.jpg"))[:8]]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        bank = Path(tmp) / "demo.classes"
        classes = demo_bank(bank, args.shots)
        rclpy.init()
        try:
            for n in args.cameras:
                for single in ((False, True) if args.one_at_a_time and n > 1 else (False,)):
                    rows.append(run(n, args, bank, frames, single))
                    print(json.dumps({k: v for k, v in rows[-1].items() if k != "per_camera"}), flush=True)
        finally:
            rclpy.shutdown()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = (f"python benchmarks/ros2_throughput.py --cameras {' '.join(map(str, args.cameras))} --threads "
               f"{args.threads} --engine {args.engine} --rate {args.rate:g} --seconds {args.seconds:g}"
               + (" --one-at-a-time" if args.one_at_a_time else ""))
    result = {"command": command, "date": time.strftime("%Y-%m-%d"), "classes": classes, "rows": rows}
    (out / "ros2_throughput.json").write_text(json.dumps(result, indent=2))
    lines = ["# ROS 2 node throughput", "", f"Measured with `{command}` on {time.strftime('%Y-%m-%d')}: the shipped "
             f"model, {len(classes)} demo classes ({args.shots} shots), 640x480 rgb8 frames published at "
             f"{args.rate:g} Hz per camera over Fast DDS; latency from a frame's stamp (its publish time) to its "
             "detections' arrival.", "",
             "| cameras | engine calls | detections per second, per camera | in all | latency, median | latency, p90 "
             "(worst camera) |", "|---|---|---|---|---|---|"]
    for r in rows:
        p90 = max(c["latency_ms_p90"] or 0.0 for c in r["per_camera"].values())
        lines.append(f"| {r['cameras']} | {'batched' if r['batched'] else 'one camera each'} | "
                     f"{r['fps_per_camera_mean']:.2f} | {r['fps_total']:.2f} | "
                     f"{r['latency_ms_median']:.0f} ms | {p90:.0f} ms |")
    (out / "ros2_throughput.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'ros2_throughput.md'}")


if __name__ == "__main__":
    main()
