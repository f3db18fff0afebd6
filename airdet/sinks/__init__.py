"""Outputs of the detection loop (``airdet detect``, the console, the ROS node): JSONL, COCO results, annotated
images and MP4, and a copy of a ROS bag with the detections on a new topic."""
from __future__ import annotations

from .media import FramesSink, VideoSink, annotate
from .records import CocoResultsSink, JsonlSink
from .result import FrameResult, Sink
from .rosbag import BagSink

__all__ = ["FrameResult", "Sink", "JsonlSink", "CocoResultsSink", "FramesSink", "VideoSink", "BagSink", "annotate"]
