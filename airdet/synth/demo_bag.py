"""The shipped demo scenes as a ROS bag, so that ``airdet detect --source BAG`` can be tried without a robot:
``sensor_msgs/Image`` (rgb8) on ``/camera/image_raw``, stamped at a fixed rate, as a ROS 1 ``.bag`` or a ROS 2 bag
folder, written with rosbags (no ROS install)."""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..images import load_image

TOPIC = "/camera/image_raw"


def write_demo_bag(out: str | Path, images: list[Path], ros2: bool = False, fps: float = 2.0, repeat: int = 1,
                   start_s: float = 100.0) -> dict:
    """Write ``images`` (``repeat`` times over) as one image topic.

    Args:
        out: a ``.bag`` file (ROS 1) or, with ``ros2``, a folder (ROS 2, sqlite3); it must not exist.
        images: the frames, in order.
        fps: message rate: stamps (and receive times) ``1 / fps`` apart from ``start_s``.

    Returns:
        {"path", "topic", "messages", "ros2"}.

    Raises:
        FileExistsError: ``out`` exists. ValueError: no image, or a rate that is not positive.
    """
    from rosbags.typesys import Stores, get_typestore

    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists; give a new path for the bag")
    if not images:
        raise ValueError("no image to write into the bag")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    T = store.types
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.")) / out.name  # renamed when complete
    try:
        if ros2:
            from rosbags.rosbag2 import Writer

            writer = Writer(tmp, version=8)
        else:
            from rosbags.rosbag1 import Writer

            writer = Writer(tmp)
        count = 0
        with writer:
            conn = writer.add_connection(TOPIC, "sensor_msgs/msg/Image", typestore=store)
            for _ in range(repeat):
                for path in images:
                    rgb = load_image(path)
                    t = int((start_s + count / fps) * 1e9)
                    stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
                    header = (T["std_msgs/msg/Header"](stamp=stamp, frame_id="camera") if ros2 else
                              T["std_msgs/msg/Header"](seq=count, stamp=stamp, frame_id="camera"))
                    msg = T["sensor_msgs/msg/Image"](header=header, height=rgb.shape[0], width=rgb.shape[1],
                                                     encoding="rgb8", is_bigendian=0, step=rgb.shape[1] * 3,
                                                     data=np.ascontiguousarray(rgb).reshape(-1))
                    data = store.serialize_cdr(msg, msg.__msgtype__) if ros2 else \
                        store.serialize_ros1(msg, msg.__msgtype__)
                    writer.write(conn, t, data)
                    count += 1
        tmp.rename(out)
    finally:
        shutil.rmtree(tmp.parent, ignore_errors=True)
    return {"path": str(out), "topic": TOPIC, "messages": count, "ros2": ros2}
