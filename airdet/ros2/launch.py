"""The ``airdet-ros2`` command: starts the ROS 2 node, or says in one line what is missing where rclpy is not
installed (``node`` imports rclpy at its top, so importing it there would end in a raw traceback)."""
from __future__ import annotations

import sys

from ..ros.launch import missing_ros_module

ROS2_MODULES = ("rclpy", "sensor_msgs", "std_msgs")


def missing_ros2_module() -> str | None:
    """The first ROS 2 module that cannot be imported, or None when all can."""
    return missing_ros_module(ROS2_MODULES)


def main() -> None:
    missing = missing_ros2_module()
    if missing is not None:
        print(f"airdet-ros2: error: the ROS 2 Python module {missing!r} is not importable: pip install "
              "'airdet[ros2]' (ROS 2 Jazzy's rclpy as wheels, no ROS install needed; docs/ros.md)", file=sys.stderr)
        raise SystemExit(2)
    from .node import main as node_main

    node_main(sys.argv)


__all__ = ["main", "missing_ros2_module"]
