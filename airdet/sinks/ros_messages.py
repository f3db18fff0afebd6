"""Detections as ROS messages with the definitions of ``vision_msgs`` (ROS 2 Humble's 4.x; ROS 1 Noetic's 1.x), so
that ``ros2 bag``/``rosbag``, rviz plug-ins and any node built against vision_msgs read them.

rosbags' stock typestores do not carry vision_msgs; :func:`typestore` returns one with them registered.
ROS 2: ``results[0].hypothesis.class_id`` is the class name, ``Detection2D.id`` the track id (empty untracked).
ROS 1 (no string field): ``results[0].id`` is the class's 0-based position in the bank, whose names a
``std_msgs/String`` message on ``<topic>/classes`` lists (JSON) at the start of the bag.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..structures import Detections

DETECTION_ARRAY = "vision_msgs/msg/Detection2DArray"

ROS2_DEFINITIONS = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose":
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n",
    "vision_msgs/msg/Detection2D": "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
                                   "vision_msgs/BoundingBox2D bbox\nstring id\n",
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
}
ROS1_DEFINITIONS = {
    "vision_msgs/msg/ObjectHypothesisWithPose": "int64 id\nfloat64 score\ngeometry_msgs/PoseWithCovariance pose\n",
    "vision_msgs/msg/BoundingBox2D": "geometry_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/Detection2D": "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
                                   "vision_msgs/BoundingBox2D bbox\nsensor_msgs/Image source_img\n",
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
}


def typestore(ros2: bool) -> Any:
    """A rosbags typestore (ROS 2 Humble or ROS 1 Noetic) with the vision_msgs detection types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    types: dict = {}
    for name, text in (ROS2_DEFINITIONS if ros2 else ROS1_DEFINITIONS).items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _header(store: Any, stamp: tuple[int, int], frame_id: str, ros2: bool) -> Any:
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    if ros2:
        return Header(stamp=Time(sec=stamp[0], nanosec=stamp[1]), frame_id=frame_id)
    return Header(seq=0, stamp=Time(sec=stamp[0], nanosec=stamp[1]), frame_id=frame_id)


def detection_array(store: Any, dets: Detections, stamp: tuple[int, int], frame_id: str, ros2: bool,
                    track_ids: np.ndarray | None = None) -> Any:
    """A ``vision_msgs/Detection2DArray`` of one frame's detections (centre-size boxes in pixels)."""
    T = store.types
    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.zeros(36, dtype=np.float64))
    header = _header(store, stamp, frame_id, ros2)
    out = []
    for i, ((x1, y1, x2, y2), score, label) in enumerate(zip(dets.boxes_xyxy.tolist(), dets.scores.tolist(),
                                                             dets.labels.tolist())):
        cx, cy, w, h = (x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1
        if ros2:
            hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](
                hypothesis=T["vision_msgs/msg/ObjectHypothesis"](class_id=dets.class_names[label], score=score),
                pose=pose)
            center = T["vision_msgs/msg/Pose2D"](position=T["vision_msgs/msg/Point2D"](x=cx, y=cy), theta=0.0)
            bbox = T["vision_msgs/msg/BoundingBox2D"](center=center, size_x=w, size_y=h)
            tid = "" if track_ids is None else str(int(track_ids[i]))
            out.append(T["vision_msgs/msg/Detection2D"](header=header, results=[hyp], bbox=bbox, id=tid))
        else:
            hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](id=int(label), score=score, pose=pose)
            center = T["geometry_msgs/msg/Pose2D"](x=cx, y=cy, theta=0.0)
            bbox = T["vision_msgs/msg/BoundingBox2D"](center=center, size_x=w, size_y=h)
            empty = T["sensor_msgs/msg/Image"](header=header, height=0, width=0, encoding="", is_bigendian=0,
                                               step=0, data=np.zeros(0, dtype=np.uint8))
            out.append(T["vision_msgs/msg/Detection2D"](header=header, results=[hyp], bbox=bbox, source_img=empty))
    return T[DETECTION_ARRAY](header=header, detections=out)


def serialize(store: Any, msg: Any, msgtype: str, ros2: bool) -> bytes:
    return bytes(store.serialize_cdr(msg, msgtype) if ros2 else store.serialize_ros1(msg, msgtype))
