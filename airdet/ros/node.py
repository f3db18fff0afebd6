"""``airdet-ros``: the ROS 1 node (rospy). Subscribes an image topic (newest frame wins, drops counted), publishes
``~detections`` (vision_msgs/Detection2DArray, Noetic's definition, generated at run time: no vision_msgs package
is needed), ``~image_annotated`` (sensor_msgs/Image rgb8), ``~diagnostics`` (std_msgs/String, JSON, 1 Hz) and
``~classes`` (latched std_msgs/String, JSON list). Commands, std_msgs/String JSON on:

- ``~add_class``: ``{"name": "helmet", "boxes": [[x1, y1, x2, y2], ...], "images": [paths] (optional: without it
  each box is on the last received frame), "replace": false}``
- ``~add_shots``: ``{"name": "helmet", "boxes": [...], "images": [...] (optional, as for add_class)}``: more shots
  for a registered class (at most 10 kept; the earlier shot most like the others goes first)
- ``~add_negatives``: ``{"name": "helmet" or null, "boxes": [...], "images": [...] (optional)}``: regions that look
  like the class but are not (null: background that guards every class); detections more like one of them than
  like their class are dropped from then on
- ``~remove_class``: ``{"name": "helmet"}``
- ``~undo``: any message: the classes as they were before the last change (again: redone)
- ``~calibrate``: ``{"rate": 0.01, "images": [paths] (optional), "view": false}`` (every field optional): each
  class's scores calibrated against the frames its shots were boxed on in this run, their boxed objects left out,
  plus ``images`` and (``view``) the last received frame as frames holding none of the classes; calibrated scores
  are reported from then on (``rate``: false alarms per frame a class may raise at 0.3; the event lists each
  class's shift)

Each command's outcome goes to ``~events`` (JSON ``{"ok": true|false, "command", "name", "classes"|"error"}``).
Parameters: ``~image_topic`` (default /camera/image_raw), ``~compressed`` (default: the topic ends in
/compressed), ``~checkpoint`` (default: the shipped airdet_lite0), ``~bank``, ``~score_threshold`` (0.3),
``~device`` (cpu), ``~threads`` (0: torch's default), ``~engine`` (torch | torch-compile | onnxruntime),
``~onnx_dir`` (the onnxruntime engine's graphs; default: exported once into ~/.cache/airdet/onnx/), ``~profile``
(fast | near | accurate: query scales, ``Detector.set_profile``; default: the model's config), ``~calibrated_scores``
(false: report the bank's calibrated scores from the start), ``~image_root`` (the folder whose files ``images``
may name; default none: commands register from the received frames only).

Commands are checked as the console checks its requests (``airdet.commands``): at most 10 boxes (one class's
shots) or 60 calibration images per command, JSON booleans only, a finite rate, paths inside ``~image_root``.
"""
from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import rospy
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String

from ..commands import parse_calibrate_command, parse_class_command
from ..defaults import SCORE_THRESHOLD
from ..sinks.ros_messages import DETECTION_ARRAY, typestore
from ..sources.rosbag import COMPRESSED, IMAGE, decode_image
from .core import DetectorNode, Processed


def detection_message_classes() -> dict:
    """rospy-usable classes for vision_msgs/Detection2DArray and its parts, generated from the definition."""
    import genpy.dynamic

    text, _ = typestore(False).generate_msgdef(DETECTION_ARRAY, ros_version=1)
    return genpy.dynamic.generate_dynamic("vision_msgs/Detection2DArray", text)


def to_detection_array(classes: dict, p: Processed, names: list[str]):
    T = classes
    header = T["std_msgs/Header"](stamp=p.stamp or rospy.Time.now(), frame_id=p.frame_id)
    pose = T["geometry_msgs/PoseWithCovariance"]()
    pose.pose.orientation.w = 1.0
    out = []
    for (x1, y1, x2, y2), score, label in zip(p.detections.boxes_xyxy.tolist(), p.detections.scores.tolist(),
                                              p.detections.labels.tolist()):
        hyp = T["vision_msgs/ObjectHypothesisWithPose"](id=int(label), score=float(score), pose=pose)
        center = T["geometry_msgs/Pose2D"](x=(x1 + x2) / 2, y=(y1 + y2) / 2, theta=0.0)
        bbox = T["vision_msgs/BoundingBox2D"](center=center, size_x=x2 - x1, size_y=y2 - y1)
        out.append(T["vision_msgs/Detection2D"](header=header, results=[hyp], bbox=bbox))
    return T["vision_msgs/Detection2DArray"](header=header, detections=out)


def to_image(rgb: np.ndarray, p: Processed) -> Image:
    msg = Image()
    msg.header.stamp = p.stamp or rospy.Time.now()
    msg.header.frame_id = p.frame_id
    msg.height, msg.width = rgb.shape[:2]
    msg.encoding, msg.is_bigendian, msg.step = "rgb8", 0, rgb.shape[1] * 3
    msg.data = np.ascontiguousarray(rgb).tobytes()
    return msg


def main() -> None:
    rospy.init_node("airdet")
    threads = int(rospy.get_param("~threads", 0))
    if threads > 0:
        import torch

        torch.set_num_threads(threads)
    from ..api import open_detector

    topic = rospy.get_param("~image_topic", "/camera/image_raw")
    image_root = Path(rospy.get_param("~image_root", "")) if rospy.get_param("~image_root", "") else None
    compressed = bool(rospy.get_param("~compressed", topic.rstrip("/").endswith("compressed")))
    det = open_detector(rospy.get_param("~checkpoint", "") or None, None, rospy.get_param("~device", "cpu"),
                        rospy.get_param("~engine", "torch"), rospy.get_param("~onnx_dir", "") or None)
    if rospy.get_param("~profile", ""):
        det.set_profile(rospy.get_param("~profile"))
    core = DetectorNode(det, rospy.get_param("~bank", "") or None, float(rospy.get_param("~score_threshold", SCORE_THRESHOLD)),
                        bool(rospy.get_param("~calibrated_scores", False)))
    msg_classes = detection_message_classes()
    pub_det = rospy.Publisher("~detections", msg_classes["vision_msgs/Detection2DArray"], queue_size=5)
    pub_img = rospy.Publisher("~image_annotated", Image, queue_size=1)
    pub_diag = rospy.Publisher("~diagnostics", String, queue_size=1)
    pub_classes = rospy.Publisher("~classes", String, queue_size=1, latch=True)
    pub_events = rospy.Publisher("~events", String, queue_size=10)
    names = lambda: json.dumps(core.classes())  # noqa: E731
    pub_classes.publish(String(names()))

    def on_image(msg) -> None:
        try:
            rgb = decode_image(msg, COMPRESSED if compressed else IMAGE, f"{topic} message")
        except ValueError as e:
            rospy.logwarn_throttle(5, f"airdet: skipped a frame: {e}")
            return
        core.submit(rgb, msg.header.stamp, msg.header.frame_id)

    def calibrate(msg: String) -> None:
        try:  # the console's parser and limits (airdet.commands)
            rate, images, view = parse_calibrate_command(msg.data, image_root)
            report = core.live.calibrate(rate, core.background(images, view))
            event = {"ok": True, "command": "calibrate", **report.to_json(), "classes": core.classes()}
            for w in report.warnings:
                rospy.logwarn(f"airdet: calibrate: {w}")
        except (ValueError, TypeError, OSError) as e:
            event = {"ok": False, "command": "calibrate", "error": str(e)}
            rospy.logwarn(f"airdet: calibrate refused: {event['error']}")
        pub_events.publish(String(json.dumps(event)))

    def command(kind: str):
        def handle(msg: String) -> None:
            try:  # the console's parser and limits (airdet.commands): boxes, paths and booleans checked first
                cmd = parse_class_command(msg.data, kind, image_root)
                if kind == "remove_class":
                    core.live.remove_class(cmd.name)
                else:
                    images = core.shot_images(cmd.name, cmd.boxes, cmd.images)
                    if kind == "add_class":
                        core.live.add_class(cmd.name, images, cmd.boxes, cmd.replace)
                    elif kind == "add_shots":
                        core.live.add_shots(cmd.name, images, cmd.boxes)
                    else:
                        marked = core.live.mark_wrong(cmd.name, images, cmd.boxes, core.score_threshold)
                classes = core.classes()
                event = {"ok": True, "command": kind, "name": cmd.name, "classes": classes}
                if kind == "add_negatives":
                    event.update(marked)
                    if marked["still_detected"]:
                        rospy.logwarn(f"airdet: add_negatives: {marked['still_detected']} of the {len(cmd.boxes)} "
                                      "marked boxes still detected")
                pub_classes.publish(String(names()))
            except (ValueError, KeyError, TypeError, OSError) as e:
                event = {"ok": False, "command": kind, "error": str(e.args[0] if isinstance(e, KeyError) else e)}
                rospy.logwarn(f"airdet: {kind} refused: {event['error']}")
            pub_events.publish(String(json.dumps(event)))
        return handle

    rospy.Subscriber(topic, CompressedImage if compressed else Image, on_image, queue_size=1, buff_size=2**24)
    rospy.Subscriber("~add_class", String, command("add_class"), queue_size=10)
    rospy.Subscriber("~add_shots", String, command("add_shots"), queue_size=10)
    rospy.Subscriber("~add_negatives", String, command("add_negatives"), queue_size=10)
    rospy.Subscriber("~remove_class", String, command("remove_class"), queue_size=10)
    def undo(msg: String) -> None:
        try:
            event = {"ok": True, "command": "undo", "undone": core.live.undo(), "classes": core.classes()}
            pub_classes.publish(String(names()))
        except (ValueError, OSError) as e:
            event = {"ok": False, "command": "undo", "error": str(e)}
            rospy.logwarn(f"airdet: undo refused: {event['error']}")
        pub_events.publish(String(json.dumps(event)))

    rospy.Subscriber("~undo", String, undo, queue_size=2)
    rospy.Subscriber("~calibrate", String, calibrate, queue_size=2)
    rospy.Timer(rospy.Duration(1.0), lambda _: pub_diag.publish(String(json.dumps(core.diagnostics()))))
    rospy.loginfo(f"airdet: {len(core.classes())} classes, listening on {topic}")
    stop = threading.Event()
    rospy.on_shutdown(stop.set)
    while not stop.is_set():
        p = core.step(timeout=0.2)  # a frame that fails costs that frame (counted in ~diagnostics)
        if p is None:
            if core.stats.last_error:
                rospy.logwarn_throttle(5, f"airdet: {core.stats.failed} frames failed, the last: {core.stats.last_error}")
            continue
        try:
            pub_det.publish(to_detection_array(msg_classes, p, p.detections.class_names))
            pub_img.publish(to_image(p.annotated, p))
        except Exception as e:  # noqa: BLE001: a publish that fails (the node shutting down, say) costs one frame
            rospy.logwarn_throttle(5, f"airdet: could not publish a frame's detections: {type(e).__name__}: {e}")


if __name__ == "__main__":
    main()
