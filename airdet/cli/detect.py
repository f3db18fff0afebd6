"""``airdet detect``: a bank's classes in images, folders, globs, videos, cameras and ROS bags."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .options import (add_engine_options, add_model_options, add_progress, add_score_threshold, open_model,
                      frame_rate, positive_int)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("detect", help="detect a bank's classes in images, folders, globs, videos, cameras or ROS bags")
    p.add_argument("--bank", required=True, help="class bank (airdet classes add ...)")
    p.add_argument("--source", required=True,
                   help="an image, folder or glob; a video; a camera (0, /dev/video0, rtsp://...); a ROS1 .bag or "
                        "ROS2 bag folder")
    add_model_options(p)
    p.add_argument("--out", default="outputs/detect", help="output folder (detections.jsonl, results.json, ...)")
    add_score_threshold(p, "report detections scoring at least this", old=("--score",))
    p.add_argument("--stride", type=positive_int, default=1, help="take every N-th frame of a video or bag")
    p.add_argument("--topic", help="image topic of a bag (without it: list the image topics and exit)")
    p.add_argument("--out-bag", help="write a copy of the input bag with the detections added")
    p.add_argument("--det-topic", default="/airdet/detections", help="the detections topic in --out-bag")
    p.add_argument("--draw", choices=("auto", "frames", "video", "none"), default="auto",
                   help="annotated output: images for image sources, an MP4 for streams (auto), or none")
    p.add_argument("--max-fps", type=frame_rate, help="process at most this many frames per second")
    p.add_argument("--max-frames", type=positive_int, help="stop after this many frames")
    p.add_argument("--calibrated-scores", action="store_true",
                   help="report each class's calibrated score (airdet classes calibrate; a class without a "
                        "calibration is calibrated from its shots)")
    p.add_argument("--track", action="store_true",
                   help="link detections across frames (ByteTrack; pip install 'airdet[track]')")
    add_progress(p)
    add_engine_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..sinks import BagSink, CocoResultsSink, FramesSink, JsonlSink, VideoSink
    from ..sources import image_topics, open_source, source_kind
    from ..stream import run_stream

    kind = source_kind(args.source)
    if kind == "bag" and not args.topic:
        topics = image_topics(args.source)
        if not topics:
            raise ValueError(f"{args.source} holds no image topic (sensor_msgs/Image or CompressedImage)")
        print(f"{args.source}: image topics (pick one with --topic):")
        for topic, msgtype, count in topics:
            print(f"  {topic}  {msgtype}  {count} messages")
        return 0
    if args.out_bag and kind != "bag":
        raise ValueError("--out-bag needs a ROS bag --source")
    if args.out_bag:
        BagSink.check_paths(args.source, args.out_bag)
    from ..classes import check_bank_path

    check_bank_path(args.bank)
    tracker = None
    if args.track:
        from ..track import Tracker

        tracker = Tracker(score_threshold=args.score_threshold)
    # the source first: a missing file, an unknown topic or a non-image topic is reported before the model loads
    source = open_source(args.source, stride=args.stride, topic=args.topic)
    try:
        det = open_model(args)
        det.load_classes(args.bank)
        if args.calibrated_scores:
            det.set_calibrated_scores(True)
    except BaseException:
        source.close()
        raise
    out = Path(args.out)
    sinks = []
    try:
        sinks.append(JsonlSink(out / "detections.jsonl"))
        sinks.append(CocoResultsSink(out / "results.json", det.classes))
        draw = args.draw
        if draw == "auto":
            draw = "frames" if kind == "images" else "video"
        if draw == "frames":
            sinks.append(FramesSink(out / "frames"))
        elif draw == "video":
            sinks.append(VideoSink(out / "annotated.mp4", fps=getattr(source, "fps", 0.0) or 30.0))
        if args.out_bag:
            sinks.append(BagSink(args.source, args.out_bag, args.det_topic, source.is_ros2, det.classes))
    except BaseException:
        source.close()
        for s in sinks:
            s.close()
        raise
    n = len(det.classes)  # names pass the class-name rule on load: no control character reaches the terminal
    print(f"detecting {n} class{'es' if n != 1 else ''} ({', '.join(det.classes)}) in {args.source} -> {out}",
          file=sys.stderr)
    summary = run_stream(det, source, sinks, score_threshold=args.score_threshold, max_fps=args.max_fps,
                         tracker=tracker, progress=not args.no_progress, max_frames=args.max_frames)
    record = summary.as_dict() | {"source": str(args.source), "bank": str(args.bank), "model": det.model_name,
                                  "classes": det.classes, "score_threshold": args.score_threshold}
    (out / "summary.json").write_text(json.dumps(record, indent=2))
    print(summary.text())
    print(f"wrote {out}/detections.jsonl, results.json, summary.json" +
          ("" if draw == "none" else f", {'frames/' if draw == 'frames' else 'annotated.mp4'}") +
          (f"; {args.out_bag} (detections on {args.det_topic})" if args.out_bag else ""))
    if summary.error:
        print(f"airdet: error: {summary.error}", file=sys.stderr)
        return 2
    if summary.frames == 0:
        print("airdet: error: no frame could be read from the source", file=sys.stderr)
        return 2
    return 0
