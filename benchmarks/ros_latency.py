"""End-to-end latency and rate of the ROS 1 node: image published -> its detections received, at 1 and 5 classes.

    make test-ros   # once: Debian's ROS 1 packages, visible to .venv
    python benchmarks/ros_latency.py --threads 2 --frames 30 --out docs/benchmarks

A real roscore on loopback, the node (`python -m airdet.ros.node`, shipped airdet_lite0, the demo set's classes
registered from 3 shots through its `~add_class` topic with image paths), and this process publishing the demo
set's 640x480 scenes as sensor_msgs/Image (rgb8), one at a time: the next frame goes out when the previous one's
detections arrived (so latency is not queueing) and, separately, at 10 Hz (the node keeps the newest frame and
counts the rest as dropped). Latency is matched by header stamp.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DEMO = Path(__file__).resolve().parents[1] / "airdet" / "assets" / "demo"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--out", default="docs/benchmarks")
    args = ap.parse_args()
    import rosgraph
    import rospy
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from airdet.data.dataset import load_coco
    from airdet.images import load_image
    from airdet.ros.node import detection_message_classes

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    tmp = Path(tempfile.mkdtemp())
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1", ROS_HOME=str(tmp))
    os.environ.update(env)
    core = subprocess.Popen(["roscore", "-p", str(port)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    node = None
    try:
        while not rosgraph.is_master_online():
            time.sleep(0.2)
        node = subprocess.Popen([sys.executable, "-m", "airdet.ros.node", "__name:=airdet", "_image_topic:=/cam/image",
                                 f"_bank:={tmp / 'b.classes'}", f"_threads:={args.threads}"],
                                env={**env, "PYTHONPATH": os.pathsep.join(sys.path)}, stderr=subprocess.DEVNULL)
        rospy.init_node("airdet_bench", anonymous=True, disable_signals=True)
        received: dict[float, float] = {}
        events: list[dict] = []
        rospy.Subscriber("/airdet/detections", detection_message_classes()["vision_msgs/Detection2DArray"],
                         lambda m: received.setdefault(m.header.stamp.to_sec(), time.perf_counter()), queue_size=50)
        rospy.Subscriber("/airdet/events", String, lambda m: events.append(json.loads(m.data)), queue_size=10)
        diag: list[dict] = []
        rospy.Subscriber("/airdet/diagnostics", String, lambda m: diag.append(json.loads(m.data)), queue_size=5)
        pub = rospy.Publisher("/cam/image", Image, queue_size=1)
        add = rospy.Publisher("/airdet/add_class", String, queue_size=10)
        queries = load_coco(DEMO / "queries" / "instances.json")
        frames = [load_image(queries.image_path(i)) for i in sorted(queries.images)]
        supports = load_coco(DEMO / "supports" / "instances.json")
        while not diag:
            time.sleep(0.2)

        def image(rgb: np.ndarray, t: float) -> Image:
            msg = Image()
            msg.header.stamp, msg.header.frame_id = rospy.Time.from_sec(t), "cam"
            msg.height, msg.width = rgb.shape[:2]
            msg.encoding, msg.step, msg.data = "rgb8", rgb.shape[1] * 3, rgb.tobytes()
            return msg

        rows = []
        cats = sorted(supports.categories)
        stamp = 1000.0
        for n_classes in (1, 5):
            for cid in cats[len(events): n_classes]:
                anns = sorted(supports.annotations_of_category(cid), key=lambda a: a.id)[:3]
                add.publish(String(json.dumps({"name": supports.categories[cid], "boxes": [a.bbox_xyxy for a in anns],
                                               "images": [str(supports.image_path(a.image_id)) for a in anns]})))
                n = len(events)
                while len(events) == n:
                    time.sleep(0.05)
                assert events[-1]["ok"], events[-1]
            lat = []
            for i in range(args.frames + 2):  # one at a time; the first two warm up
                stamp += 1
                t0 = time.perf_counter()
                pub.publish(image(frames[i % len(frames)], stamp))
                while stamp not in received:
                    time.sleep(0.002)
                if i >= 2:
                    lat.append((received[stamp] - t0) * 1000)
            d0 = diag[-1]
            t_start = time.perf_counter()
            sent = []
            for i in range(args.frames):  # 10 Hz, faster than the node
                stamp += 1
                sent.append(stamp)
                pub.publish(image(frames[i % len(frames)], stamp))
                time.sleep(0.1)
            time.sleep(3)
            done = [s for s in sent if s in received]
            span = max(received[s] for s in done) - t_start
            rows.append({"classes": n_classes, "latency_p50_ms": round(statistics.median(lat), 1),
                         "latency_p90_ms": round(statistics.quantiles(lat, n=10)[8], 1),
                         "fps_one_at_a_time": round(1000 / statistics.mean(lat), 2),
                         "fps_at_10hz_input": round(len(done) / span, 2),
                         "processed_of_sent_10hz": f"{len(done)}/{len(sent)}",
                         "node_ms_per_frame": diag[-1]["ms_per_frame"],
                         "dropped_by_node": diag[-1]["dropped"] - d0["dropped"]})
            print(rows[-1], flush=True)
    finally:
        if node is not None:
            node.send_signal(signal.SIGINT)
            node.wait(timeout=30)
        os.killpg(core.pid, signal.SIGTERM)
        core.wait(timeout=30)
    command = f"python benchmarks/ros_latency.py --threads {args.threads} --frames {args.frames}"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ros_latency.json").write_text(json.dumps({"command": command, "rows": rows}, indent=2))
    lines = ["# ROS 1 node: latency and rate", "", f"`{command}`: real roscore on loopback, shipped airdet_lite0 "
             f"({args.threads} threads), 640x480 rgb8 images of the demo set, classes from 3 shots.", "",
             "| classes | latency p50 ms | p90 ms | FPS, one at a time | FPS at 10 Hz input | processed / sent | "
             "node's own ms/frame (cumulative) | dropped by the node |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['classes']} | {r['latency_p50_ms']} | {r['latency_p90_ms']} | {r['fps_one_at_a_time']} | "
                     f"{r['fps_at_10hz_input']} | {r['processed_of_sent_10hz']} | {r['node_ms_per_frame']} | "
                     f"{r['dropped_by_node']} |")
    (out / "ros_latency.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
