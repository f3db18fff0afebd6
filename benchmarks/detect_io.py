"""I/O overhead of `airdet detect`: frames per second on a 640x480 MP4 and a ROS 2 bag, against `Detector.detect`
alone on the same decoded frames, at 1 and 5 classes.

    python benchmarks/detect_io.py --threads 2 --out docs/benchmarks

The frames are the shipped demo set's 20 real 640x480 scenes (repeated to --frames), the classes its 5 novel
classes registered from 3 shots. The loop runs as `airdet detect` does (run_stream with the JSONL, COCO-results and
annotated-MP4 sinks; for the bag also the --out-bag copy) in this process; the overhead is the loop's wall time per
frame over the detector's, minus one. Time on an otherwise idle machine.
"""
from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from airdet import Detector
from airdet.data.dataset import load_coco
from airdet.images import load_image
from airdet.pretrained import pretrained_path
from airdet.sinks import BagSink, CocoResultsSink, JsonlSink, VideoSink
from airdet.sources import BagSource, VideoFile
from airdet.stream import run_stream

DEMO = Path(__file__).resolve().parents[1] / "airdet" / "assets" / "demo"


def write_inputs(frames: list[np.ndarray], tmp: Path) -> tuple[Path, Path]:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    video = tmp / "clip.mp4"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (640, 480))
    for f in frames:
        w.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    w.release()
    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    bag = tmp / "bag"
    with Writer(bag, version=9) as writer:
        conn = writer.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=store)
        for i, f in enumerate(frames):
            t = 10**9 + i * 10**8
            msg = T["sensor_msgs/msg/Image"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9,
                                                                                        nanosec=t % 10**9),
                                                frame_id="camera"),
                height=480, width=640, encoding="rgb8", is_bigendian=0, step=640 * 3, data=f.reshape(-1))
            writer.write(conn, t, store.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    return video, bag


def detector_alone(det: Detector, frames: list[np.ndarray], score: float) -> float:
    det.detect(frames[0], score_threshold=score)  # warm-up
    t0 = time.perf_counter()
    for f in frames:
        det.detect(f, score_threshold=score)
    return (time.perf_counter() - t0) / len(frames) * 1000


def loop(det: Detector, source, sinks, score: float) -> tuple[float, float]:
    s = run_stream(det, source, sinks, score_threshold=score, progress=False)
    return s.seconds / s.frames * 1000, s.detector_ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--score", type=float, default=0.3)
    ap.add_argument("--out", default="docs/benchmarks")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    det = Detector.from_checkpoint(pretrained_path("airdet_lite0"))
    queries = load_coco(DEMO / "queries" / "instances.json")
    supports = load_coco(DEMO / "supports" / "instances.json")
    base = [load_image(queries.image_path(i)) for i in sorted(queries.images)]
    frames = [base[i % len(base)] for i in range(args.frames)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        video, bag = write_inputs(frames, tmp)
        decoded = [f.image for f in VideoFile(video)]  # the video's own (lossy) frames, as the loop sees them
        for n_classes in (1, 5):
            for cid in sorted(supports.categories)[: n_classes]:
                name = supports.categories[cid]
                if name in det.classes:
                    continue
                anns = sorted(supports.annotations_of_category(cid), key=lambda a: a.id)[:3]
                det.add_class(name, [supports.image_path(a.image_id) for a in anns], [a.bbox_xyxy for a in anns])
            for kind in ("video", "bag"):
                same = decoded if kind == "video" else frames
                alone = detector_alone(det, same, args.score)
                out = tmp / f"out_{kind}_{n_classes}"
                sinks = [JsonlSink(out / "d.jsonl"), CocoResultsSink(out / "r.json", det.classes),
                         VideoSink(out / "a.mp4", fps=10.0)]
                if kind == "video":
                    source = VideoFile(video)
                else:
                    source = BagSource(bag, "/camera/image_raw")
                    sinks.append(BagSink(bag, out / "with_dets", "/airdet/detections", True, det.classes))
                loop_ms, det_ms = loop(det, source, sinks, args.score)
                alone = (alone + detector_alone(det, same, args.score)) / 2
                rows.append({"source": kind, "classes": n_classes, "frames": len(frames),
                             "detector_alone_ms": round(alone, 1), "detect_loop_ms": round(loop_ms, 1),
                             "detector_in_loop_ms": round(det_ms, 1), "loop_fps": round(1000 / loop_ms, 2),
                             "overhead_pct": round((loop_ms / alone - 1) * 100, 1),
                             "io_ms": round(loop_ms - det_ms, 1),
                             "io_share_pct": round((loop_ms - det_ms) / loop_ms * 100, 1)})
                print(rows[-1], flush=True)
    record = {"command": f"python benchmarks/detect_io.py --threads {args.threads} --frames {args.frames}",
              "threads": args.threads, "cpu": platform.processor() or platform.machine(),
              "torch": torch.__version__, "rows": rows}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "detect_io.json").write_text(json.dumps(record, indent=2))
    lines = ["# `airdet detect`: I/O overhead", "", f"`{record['command']}` ({args.threads} threads, torch "
             f"{torch.__version__}). {args.frames} frames of 640x480 (the demo set's real scenes), 3 shots per class, "
             "shipped `airdet_lite0`. *Alone*: `Detector.detect` on the already-decoded frames; *loop*: `airdet "
             "detect`'s loop (read + decode + detect + JSONL + COCO results + annotated MP4, and for the bag the "
             "`--out-bag` copy), wall time per frame.", "",
             "| source | classes | detector alone, ms | detect loop, ms | loop FPS | vs alone | detector in loop, ms | "
             "I/O in loop, ms | I/O share |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['source']} | {r['classes']} | {r['detector_alone_ms']} | {r['detect_loop_ms']} | "
                     f"{r['loop_fps']} | {r['overhead_pct']:+} % | {r['detector_in_loop_ms']} | {r['io_ms']} | "
                     f"{r['io_share_pct']} % |")
    (out / "detect_io.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
