"""``--out-bag``: a copy of the input bag with the detections added on a new topic (same ROS version and storage)."""
from __future__ import annotations

import json
import os
import secrets
import shutil
from pathlib import Path

from ..sources.rosbag import bag_path
from .result import FrameResult, Sink
from .ros_messages import DETECTION_ARRAY, detection_array, serialize, typestore


def ros2_writable_version(bag: Path) -> int:
    """The rosbag2 format version to write a copy of ``bag`` in: the input's own where rosbags can write it (8 or
    9); 8, the oldest it writes, for older bags; 9 where the metadata does not say."""
    import yaml

    try:
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())
        version = int(meta["rosbag2_bagfile_information"]["version"])
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return 9
    return min(max(version, 8), 9)


class BagSink(Sink):
    """Collects one ``Detection2DArray`` per processed frame (stamped with the image's header, written at the image
    message's bag time), then writes input + detections to a temporary path and renames it onto ``out``.

    Args:
        source_bag: the bag being processed.
        out: the new bag (a ``.bag`` file for ROS 1, a folder for ROS 2); must differ from the input.
        topic: the detections topic.
        ros2: the input is a ROS 2 bag.
        class_names: the bank's classes (ROS 1 messages carry their indices).
    """

    def __init__(self, source_bag: str | Path, out: str | Path, topic: str, ros2: bool,
                 class_names: list[str]) -> None:
        self.source, self.out = self.check_paths(source_bag, out)
        self.topic, self.ros2, self.class_names = topic, ros2, list(class_names)
        self.store = typestore(ros2)
        self.messages: list[tuple[int, bytes]] = []

    @staticmethod
    def check_paths(source_bag: str | Path, out: str | Path) -> tuple[Path, Path]:
        """(input bag, new bag) paths, or the error a run would end with: callers check before loading a model."""
        source, out = bag_path(source_bag), Path(out)
        if out.resolve() == source.resolve():
            raise ValueError(f"--out-bag {out} is the input bag; give a new path")
        if out.exists():
            raise FileExistsError(f"--out-bag {out} exists; remove it or give a new path")
        return source, out

    def write(self, result: FrameResult) -> None:
        f = result.frame
        stamp = f.stamp or (int(f.bag_time_ns // 10**9), int(f.bag_time_ns % 10**9))
        msg = detection_array(self.store, result.detections, stamp, f.frame_id, self.ros2, result.track_ids)
        self.messages.append((int(f.bag_time_ns), serialize(self.store, msg, DETECTION_ARRAY, self.ros2)))

    def close(self) -> None:
        from rosbags.highlevel import AnyReader

        tmp = self.out.parent / f".{self.out.name}.{secrets.token_hex(4)}.tmp{self.out.suffix}"
        self.out.parent.mkdir(parents=True, exist_ok=True)
        try:
            with AnyReader([self.source], default_typestore=self.store) as reader:
                start = min((t for t, _ in self.messages), default=reader.start_time)
                if self.ros2:
                    # a ROS 2 bag names its data file after its folder: write it as <hidden tmp>/NAME/NAME.db3,
                    # so the renamed folder holds NAME.db3, not a temporary name
                    tmp.mkdir()
                    self._write_ros2(reader, tmp / self.out.name)
                    os.replace(tmp / self.out.name, self.out)
                else:
                    self._write_ros1(reader, tmp, start)
                    os.replace(tmp, self.out)
        finally:
            if tmp.is_dir():
                shutil.rmtree(tmp)
            elif tmp.exists():
                tmp.unlink()

    def _write_ros1(self, reader, tmp: Path, start: int) -> None:
        from rosbags.rosbag1 import Writer

        with Writer(tmp) as writer:
            conns = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest,
                                                 callerid=c.ext.callerid, latching=c.ext.latching)
                     for c in reader.connections}
            det = writer.add_connection(self.topic, DETECTION_ARRAY, typestore=self.store)
            names = writer.add_connection(f"{self.topic}/classes", "std_msgs/msg/String", typestore=self.store,
                                          latching=1)
            text = self.store.types["std_msgs/msg/String"](data=json.dumps(self.class_names))
            writer.write(names, start, serialize(self.store, text, "std_msgs/msg/String", False))
            self._copy(reader, writer, conns, det)

    def _write_ros2(self, reader, tmp: Path) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        mcap = any(p.suffix == ".mcap" for p in self.source.iterdir())
        plugin = StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3
        with Writer(tmp, version=ros2_writable_version(self.source), storage_plugin=plugin) as writer:
            conns = {}
            for c in reader.connections:
                if c.digest and c.msgdef.data:
                    conns[c.id] = writer.add_connection(
                        c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest,
                        serialization_format=c.ext.serialization_format,
                        offered_qos_profiles=c.ext.offered_qos_profiles)
                else:  # older bags store no definition: take it from the typestore
                    conns[c.id] = writer.add_connection(c.topic, c.msgtype, typestore=reader.typestore,
                                                        serialization_format=c.ext.serialization_format)
            det = writer.add_connection(self.topic, DETECTION_ARRAY, typestore=self.store)
            self._copy(reader, writer, conns, det)

    def _copy(self, reader, writer, conns: dict, det) -> None:
        pending = sorted(self.messages, key=lambda m: m[0])
        j = 0
        for c, t, raw in reader.messages():
            while j < len(pending) and pending[j][0] <= t:
                writer.write(det, *pending[j])
                j += 1
            writer.write(conns[c.id], t, raw)
        for m in pending[j:]:
            writer.write(det, *m)
