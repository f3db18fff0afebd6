"""``airdet-ros2``: the ROS 2 node (rclpy, from the PyPI wheels: ``pip install 'airdet[ros2]'``).

Subscribes one or more image topics (``sensor_msgs/Image`` or ``CompressedImage``, sensor-data QoS: the newest
frame per camera), detects the frames waiting from every camera in one engine call, and publishes per camera:

- ``<topic>/airdet/detections`` (``std_msgs/String``, JSON ``{"stamp": {"sec", "nanosec"}, "frame_id", "ms",
  "detections": [{"box": [x1, y1, x2, y2], "score", "name"}, ...]}``, the input's stamp and frame id kept): no
  ``vision_msgs`` wheel is served, so detections travel in the one JSON shape (``Detections.to_json``);
- ``<topic>/airdet/image`` (``sensor_msgs/Image`` rgb8, the detections drawn) with ``annotated:=true``.

Classes are taught while it runs, through the live detector the console uses (``airdet.live``), on node-private
``std_msgs/String`` JSON topics, checked as the console checks its requests (``airdet.commands``):
``~/add_class``, ``~/add_shots``, ``~/add_negatives`` (``{"name", "boxes", "images"?, "camera"?, "stamp"?}``: the
boxes lie on the camera's frame of that stamp, default its newest), ``~/remove_class``, ``~/undo`` (any message:
the classes as they were before the last change; again, it redoes it), ``~/calibrate``
(``{"rate"?, "images"?, "view"?}``), ``~/calibrated_scores`` (``{"on": bool}``). Each outcome goes to ``~/events``
(``{"ok", "command", ...}``), the class list to ``~/classes`` (transient local: a late subscriber gets it), the
counters to ``~/diagnostics`` at 1 Hz. The bank is saved before each event, all or nothing.

Parameters: ``image_topics`` (string array, default ``[/camera/image_raw]``; a topic ending in ``compressed`` is
read as ``CompressedImage``), ``bank``, ``checkpoint`` (default: the shipped model), ``onnx_dir`` (exported graphs:
the torch-free runtime), ``engine``, ``score_threshold`` (0.3), ``profile``, ``calibrated_scores``, ``annotated``,
``image_root`` (the folder command ``images`` may name), ``threads``, ``batch_cameras`` (true: every waiting
camera in one engine call; false: one camera per call, the cameras in turn).
"""
from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String

from ..commands import bounded_json, parse_calibrate_command, parse_class_command, strict_bool
from ..defaults import SCORE_THRESHOLD
from ..images import load_image
from ..live import LiveDetector
from ..ros.cameras import CameraFrame, CameraHub
from ..sources.rosbag import COMPRESSED, IMAGE, decode_image

COMMANDS = ("add_class", "add_shots", "add_negatives", "remove_class")


def open_model(node: Node) -> Any:
    """The detector the parameters name: exported graphs alone run on the torch-free runtime."""
    onnx_dir, checkpoint = node.get_parameter("onnx_dir").value, node.get_parameter("checkpoint").value
    engine = node.get_parameter("engine").value or None
    if onnx_dir and not checkpoint and engine in (None, "onnxruntime"):
        from ..runtime.onnx_detector import OnnxDetector

        det = OnnxDetector(onnx_dir)
    else:
        from ..api import open_detector

        det = open_detector(checkpoint or None, None, "cpu", engine or ("onnxruntime" if onnx_dir else "torch"),
                            onnx_dir or None)
    if node.get_parameter("profile").value:
        det.set_profile(node.get_parameter("profile").value)
    return det


def to_image_msg(rgb: np.ndarray, frame: CameraFrame) -> Image:
    msg = Image()
    msg.header.stamp.sec, msg.header.stamp.nanosec = frame.stamp
    msg.header.frame_id = frame.frame_id
    msg.height, msg.width = int(rgb.shape[0]), int(rgb.shape[1])
    msg.encoding, msg.step = "rgb8", int(rgb.shape[1] * 3)
    msg.data = np.ascontiguousarray(rgb).tobytes()
    return msg


class AirDetNode(Node):
    """The node: subscriptions, publishers and command topics around one ``CameraHub``."""

    def __init__(self) -> None:
        super().__init__("airdet")
        for name, default in (("image_topics", ["/camera/image_raw"]), ("bank", ""), ("checkpoint", ""),
                              ("onnx_dir", ""), ("engine", ""), ("score_threshold", SCORE_THRESHOLD),
                              ("profile", ""), ("calibrated_scores", False), ("annotated", False),
                              ("image_root", ""), ("threads", 0), ("batch_cameras", True)):
            self.declare_parameter(name, default)
        p = self.get_parameter
        if p("threads").value:
            import os

            os.environ["OMP_NUM_THREADS"] = str(p("threads").value)
        topics = list(p("image_topics").value)
        self.image_root = Path(p("image_root").value) if p("image_root").value else None
        live = LiveDetector(open_model(self), p("bank").value or None, bool(p("calibrated_scores").value))
        self.hub = CameraHub(live, topics, float(p("score_threshold").value), bool(p("annotated").value),
                             batch=bool(p("batch_cameras").value))
        self.live = live
        self.out = {t: self.create_publisher(String, f"{t}/airdet/detections", 10) for t in topics}
        self.drawn = {t: self.create_publisher(Image, f"{t}/airdet/image", 2) for t in topics} \
            if self.hub.annotate else {}
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.classes_pub = self.create_publisher(String, "~/classes", latched)
        self.events = self.create_publisher(String, "~/events", 10)
        self.diag = self.create_publisher(String, "~/diagnostics", 2)
        for t in topics:
            compressed = t.rstrip("/").endswith("compressed")
            self.create_subscription(CompressedImage if compressed else Image, t, self._on_image(t, compressed),
                                     qos_profile_sensor_data)
        for kind in COMMANDS:
            self.create_subscription(String, f"~/{kind}", self._on_command(kind), 10)
        self.create_subscription(String, "~/undo", self._on_undo, 2)
        self.create_subscription(String, "~/calibrate", self._on_calibrate, 2)
        self.create_subscription(String, "~/calibrated_scores", self._on_calibrated_scores, 2)
        self.create_timer(1.0, lambda: self.diag.publish(String(data=json.dumps(self.hub.diagnostics()))))
        self._publish_classes()
        self.get_logger().info(f"airdet: {len(live.classes)} classes, cameras {topics}")

    def _on_image(self, topic: str, compressed: bool):
        def handle(msg) -> None:
            try:
                rgb = decode_image(msg, COMPRESSED if compressed else IMAGE, f"{topic} message")
            except ValueError as e:  # a bad frame costs that frame
                self.get_logger().warning(f"airdet: skipped a frame of {topic}: {e}", throttle_duration_sec=5)
                return
            self.hub.submit(topic, rgb, (int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)),
                            msg.header.frame_id)
        return handle

    def _event(self, event: dict) -> None:
        self.events.publish(String(data=json.dumps(event)))
        if not event["ok"]:
            self.get_logger().warning(f"airdet: {event['command']} refused: {event['error']}")

    def _publish_classes(self) -> None:
        self.classes_pub.publish(String(data=json.dumps(self.live.classes)))

    def _images(self, cmd) -> list[np.ndarray]:
        """The decoded image of each box: the command's files, or the camera's frame of its stamp for every box."""
        if cmd.images is not None:
            return [load_image(p, what=f"class {cmd.name!r} image {i}") for i, p in enumerate(cmd.images)]
        return [self.hub.frame(cmd.camera, cmd.stamp)] * len(cmd.boxes)

    def _on_command(self, kind: str):
        def handle(msg: String) -> None:
            try:
                cmd = parse_class_command(msg.data, kind, self.image_root)
                if kind == "remove_class":
                    self.live.remove_class(cmd.name)
                elif kind == "add_class":
                    self.live.add_class(cmd.name, self._images(cmd), cmd.boxes, cmd.replace)
                elif kind == "add_shots":
                    self.live.add_shots(cmd.name, self._images(cmd), cmd.boxes)
                else:
                    marked = self.live.mark_wrong(cmd.name, self._images(cmd), cmd.boxes, self.hub.score_threshold)
                event = {"ok": True, "command": kind, "name": cmd.name, "classes": self.live.classes}
                if kind == "add_negatives":
                    event.update(marked)
                    if marked["still_detected"]:
                        self.get_logger().warning(f"airdet: add_negatives: {marked['still_detected']} of the "
                                                  f"{len(cmd.boxes)} marked boxes still detected")
                self._publish_classes()
            except (ValueError, KeyError, TypeError, OSError) as e:
                event = {"ok": False, "command": kind, "error": str(e.args[0] if isinstance(e, KeyError) else e)}
            self._event(event)
        return handle

    def _on_undo(self, msg: String) -> None:
        try:
            event = {"ok": True, "command": "undo", "undone": self.live.undo(), "classes": self.live.classes}
            self._publish_classes()
        except (ValueError, OSError) as e:
            event = {"ok": False, "command": "undo", "error": str(e)}
        self._event(event)

    def _on_calibrate(self, msg: String) -> None:
        try:
            rate, images, view = parse_calibrate_command(msg.data, self.image_root)
            frames = [load_image(p, what=f"calibration image {i}") for i, p in enumerate(images or [])]
            if view:
                frames.append(self.hub.frame())
            report = self.live.calibrate(rate, frames)
            event = {"ok": True, "command": "calibrate", **report.to_json()}
            for w in report.warnings:
                self.get_logger().warning(f"airdet: calibrate: {w}")
        except (ValueError, TypeError, OSError) as e:
            event = {"ok": False, "command": "calibrate", "error": str(e)}
        self._event(event)

    def _on_calibrated_scores(self, msg: String) -> None:
        try:
            body = bounded_json(msg.data or "{}", "calibrated_scores (JSON)", max_depth=2)
            if not isinstance(body, dict) or set(body) != {"on"}:
                raise ValueError('calibrated_scores: expected JSON {"on": true} or {"on": false}')
            self.live.set_calibrated_scores(strict_bool(body["on"], "calibrated_scores: on"))
            event = {"ok": True, "command": "calibrated_scores", "on": self.live.calibrated_scores}
        except (ValueError, TypeError, OSError) as e:
            event = {"ok": False, "command": "calibrated_scores", "error": str(e)}
        self._event(event)

    def publish(self, frames: list[CameraFrame]) -> None:
        for f in frames:
            record = {"stamp": {"sec": f.stamp[0], "nanosec": f.stamp[1]}, "frame_id": f.frame_id,
                      "ms": round(f.ms, 1), "detections": f.detections.to_json()}
            self.out[f.camera].publish(String(data=json.dumps(record)))
            if f.annotated is not None and f.camera in self.drawn:
                self.drawn[f.camera].publish(to_image_msg(f.annotated, f))


def main(argv: list[str] | None = None) -> None:
    rclpy.init(args=argv)
    node = AirDetNode()
    executor = MultiThreadedExecutor(num_threads=2)  # subscriptions and commands beside the detection loop
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, name="airdet-ros2-spin", daemon=True)
    spin.start()
    try:
        while rclpy.ok():
            frames = node.hub.step(timeout=0.2)  # a batch that fails costs those frames (counted)
            if frames:
                try:
                    node.publish(frames)
                except Exception as e:  # noqa: BLE001: the node shutting down, say: one batch lost, not the node
                    node.get_logger().warning(f"airdet: could not publish: {type(e).__name__}: {e}")
    except KeyboardInterrupt:
        pass
    finally:
        node.hub.close()
        executor.shutdown()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    main()
