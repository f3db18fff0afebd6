"""The ``airdet-ros`` command: starts the ROS 1 node, or says in one line what is missing where ROS 1 is not
installed (``node`` imports rospy at its top, so importing it there would end in a raw traceback)."""
from __future__ import annotations

import sys

# the ROS 1 Python modules the node imports, and where they come from
ROS_MODULES = ("rospy", "sensor_msgs", "std_msgs")


def missing_ros_module(modules: tuple[str, ...] = ROS_MODULES) -> str | None:
    """The first of ``modules`` (default: ROS 1's) that cannot be imported, or None when all can."""
    import importlib.util

    for name in modules:
        try:
            if importlib.util.find_spec(name) is None:
                return name
        except (ImportError, ValueError):
            return name
    return None


def main() -> None:
    missing = missing_ros_module()
    if missing is not None:
        print(f"airdet-ros: error: the ROS 1 Python module {missing!r} is not importable. Run it where ROS 1 is "
              "installed and sourced (source /opt/ros/<distro>/setup.bash), or on Debian: apt-get install "
              "ros-core python3-rospy python3-sensor-msgs python3-std-msgs (docs/ros.md). Without ROS, "
              "`airdet detect --source BAG` reads and writes ROS 1 and ROS 2 bags.", file=sys.stderr)
        raise SystemExit(2)
    from .node import main as node_main

    node_main()


__all__ = ["main", "missing_ros_module"]
