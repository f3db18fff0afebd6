"""Data and media the tests make on the fly (never committed): tiny COCO / VOC / LVIS-format sets, shape-scene frames,
an MP4 written with OpenCV, ROS 1 and ROS 2 bags written with rosbags itself, and a tiny random-head model saved as a
checkpoint (it detects something everywhere at score 0)."""
from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from airdet.api import Detector
from airdet.synth.shapes import CATEGORY_IDS, SHAPES, make_coco, make_scene  # noqa: F401 (re-exported)
from tests.conftest import build_tiny, tiny_config


def make_voc(root: Path) -> Path:
    """Two VOC images: one with a dog (1-based box 11..60 x 21..80) and a difficult cat, one with a person."""
    for d in ("Annotations", "JPEGImages", "ImageSets/Main"):
        (root / d).mkdir(parents=True, exist_ok=True)
    objects = {"a": [("dog", (11, 21, 60, 80), 0), ("cat", (5, 5, 30, 30), 1)], "b": [("person", (1, 1, 100, 90), 0)]}
    for stem, objs in objects.items():
        Image.fromarray(np.zeros((90, 100, 3), np.uint8)).save(root / "JPEGImages" / f"{stem}.jpg")
        xml = "".join(f"<object><name>{n}</name><difficult>{d}</difficult><bndbox><xmin>{b[0]}</xmin>"
                      f"<ymin>{b[1]}</ymin><xmax>{b[2]}</xmax><ymax>{b[3]}</ymax></bndbox></object>"
                      for n, b, d in objs)
        (root / "Annotations" / f"{stem}.xml").write_text(
            f"<annotation><filename>{stem}.jpg</filename><size><width>100</width><height>90</height>"
            f"<depth>3</depth></size>{xml}</annotation>")
    (root / "ImageSets/Main/val.txt").write_text("a\nb\n")
    return root


def scene_frames(n: int, h: int = 120, w: int = 160, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [make_scene(rng, ["star", "ring"], h=h, w=w)[0] for _ in range(n)]


def tiny_detector(tmp: Path) -> tuple[Detector, Path, Path]:
    """A tiny random-head detector saved as a checkpoint, with a two-class bank beside it."""
    det = Detector(build_tiny(), tiny_config())
    ckpt = det.save(tmp / "tiny.safetensors")
    det = Detector.from_checkpoint(ckpt)
    rng = np.random.default_rng(1)
    for name, shape in (("star", "star"), ("ring", "ring")):
        shots = [make_scene(rng, [shape], h=120, w=160) for _ in range(2)]
        det.add_class(name, [img for img, _ in shots], [objs[0][1] for _, objs in shots])
    bank = tmp / "site.classes"
    det.save_classes(bank)
    return det, ckpt, bank


def write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> Path:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def image_message(store, rgb: np.ndarray, encoding: str, stamp: tuple[int, int], ros2: bool, pad: int = 0):
    """A sensor_msgs/Image of ``rgb`` in ``encoding`` (rows padded by ``pad`` bytes)."""
    if encoding == "rgb8":
        pixels = rgb
    elif encoding == "bgr8":
        pixels = rgb[:, :, ::-1]
    elif encoding == "bgra8":
        pixels = np.concatenate([rgb[:, :, ::-1], np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    elif encoding == "mono8":
        pixels = rgb[:, :, 0]
    elif encoding == "mono16":
        pixels = (rgb[:, :, 0].astype(np.uint16) * 257)
    else:
        raise ValueError(encoding)
    raw = np.ascontiguousarray(pixels).reshape(pixels.shape[0], -1).view(np.uint8)
    raw = np.concatenate([raw, np.zeros((raw.shape[0], pad), np.uint8)], axis=1)
    T = store.types
    header = (T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1]),
                                       frame_id="camera") if ros2 else
              T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1]),
                                       frame_id="camera"))
    return T["sensor_msgs/msg/Image"](header=header, height=rgb.shape[0], width=rgb.shape[1], encoding=encoding,
                                      is_bigendian=0, step=raw.shape[1], data=raw.reshape(-1))


def compressed_message(store, rgb: np.ndarray, stamp: tuple[int, int], ros2: bool):
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")  # lossless, so frames compare exactly
    T = store.types
    header = (T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1]),
                                       frame_id="camera") if ros2 else
              T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1]),
                                       frame_id="camera"))
    return T["sensor_msgs/msg/CompressedImage"](header=header, format="png",
                                                data=np.frombuffer(buf.getvalue(), np.uint8))


def write_bag(path: Path, frames: list[np.ndarray], ros2: bool, raw_encoding: str = "rgb8",
              storage: str = "sqlite3", version: int = 9) -> Path:
    """A bag with ``/camera/image_raw`` (raw, ``raw_encoding``), ``/camera/image/compressed`` (PNG) and an IMU-like
    ``/chatter`` string topic, 10 Hz from t = 100 s."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    ser = (lambda m, t: store.serialize_cdr(m, t)) if ros2 else (lambda m, t: store.serialize_ros1(m, t))
    if ros2:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=version, storage_plugin=plugin)
    else:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    with writer:
        raw = writer.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=store)
        comp = writer.add_connection("/camera/image/compressed", "sensor_msgs/msg/CompressedImage", typestore=store)
        chat = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for i, rgb in enumerate(frames):
            t = 100 * 10**9 + i * 10**8
            stamp = (t // 10**9, t % 10**9)
            writer.write(raw, t, ser(image_message(store, rgb, raw_encoding, stamp, ros2, pad=4),
                                     "sensor_msgs/msg/Image"))
            writer.write(comp, t + 1000, ser(compressed_message(store, rgb, stamp, ros2),
                                             "sensor_msgs/msg/CompressedImage"))
            writer.write(chat, t + 2000, ser(store.types["std_msgs/msg/String"](data=f"tick {i}"),
                                             "std_msgs/msg/String"))
    return path
