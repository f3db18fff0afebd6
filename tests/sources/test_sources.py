"""Frame sources: still images, video, live captures and ROS bags, on real files made here."""
from __future__ import annotations

import threading
import time
import tracemalloc

import numpy as np
import pytest
from PIL import Image

from airdet.sources import (
    BagSource,
    ImageFiles,
    LiveSource,
    SourceError,
    VideoFile,
    image_topics,
    open_source,
    source_kind,
)
from airdet.sources.rosbag import decode_image
from tests.fixtures import image_message, scene_frames, write_bag, write_video


def test_folder_is_recursive_sorted_and_skips_unreadable_files_by_name(tmp_path):
    frames = scene_frames(3)
    (tmp_path / "b").mkdir()
    Image.fromarray(frames[0]).save(tmp_path / "b" / "2.png")
    Image.fromarray(frames[1]).save(tmp_path / "1.PNG")
    Image.fromarray(frames[2]).save(tmp_path / "b" / "0.jpg")
    (tmp_path / "broken.jpg").write_bytes(b"not a jpeg")
    (tmp_path / "notes.txt").write_text("ignored")
    src = ImageFiles(tmp_path)
    got = list(src)
    assert [f.name for f in got] == ["1.PNG", "b/0.jpg", "b/2.png"]
    np.testing.assert_array_equal(got[2].image, frames[0])
    assert [p for p, _ in src.skipped] == [str(tmp_path / "broken.jpg")]
    assert "cannot decode" in src.skipped[0][1]
    assert [f.name for f in ImageFiles(str(tmp_path / "**" / "*.png"))] == ["b/2.png"]
    with pytest.raises(SourceError, match="no such source"):
        open_source(str(tmp_path / "missing.jpg"))
    with pytest.raises(SourceError, match="no file matches"):
        open_source(str(tmp_path / "*.gif"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="holds no image"):
        ImageFiles(tmp_path / "empty")


def test_video_stride_and_timestamps(tmp_path):
    path = write_video(tmp_path / "clip.mp4", scene_frames(7), fps=10.0)
    assert source_kind(str(path)) == "video"
    every = list(VideoFile(path))
    assert len(every) == 7 and every[0].image.shape == (120, 160, 3)
    src = VideoFile(path, stride=3)
    assert len(src) == 3
    got = list(src)
    assert [f.index for f in got] == [0, 3, 6]
    assert [f.timestamp for f in got] == pytest.approx([0.0, 0.3, 0.6])
    np.testing.assert_array_equal(got[1].image, every[3].image)
    with pytest.raises(SourceError, match="cannot open"):
        (tmp_path / "bad.mp4").write_bytes(b"\x00" * 100)
        VideoFile(tmp_path / "bad.mp4")


class FastCamera:
    """A capture faster than any detector: a new 640x480 frame every millisecond, ``n`` in all."""

    def __init__(self, n: int) -> None:
        self.n, self.i, self.released = n, 0, False

    def read(self):
        if self.i >= self.n:
            return False, None
        time.sleep(0.001)
        self.i += 1
        return True, np.full((480, 640, 3), self.i % 256, np.uint8)

    def release(self):
        self.released = True


def test_live_source_keeps_only_the_newest_frame_and_counts_drops():
    cam = FastCamera(600)  # 600 frames of 0.9 MB: 550 MB if they were queued
    src = LiveSource(cam, bgr=True)
    tracemalloc.start()
    taken = []
    for frame in src:
        taken.append(frame.index)
        time.sleep(0.02)  # a detector 20x slower than the camera
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    src.close()
    assert cam.released
    assert taken == sorted(taken) and len(set(taken)) == len(taken)
    assert src.grabbed == 600
    assert src.dropped == 600 - len(taken) and src.dropped > 300
    assert peak < 20 * 2**20, f"live source held {peak / 2**20:.0f} MB"


def test_live_source_stops_cleanly_when_the_consumer_stops():
    cam = FastCamera(10**9)
    src = LiveSource(cam)
    for i, _ in enumerate(src):
        if i == 3:
            break
    src.close()
    assert cam.released and not src._thread.is_alive()


def test_camera_that_cannot_be_opened_is_a_clear_error():
    with pytest.raises(SourceError, match="cannot open camera"):
        open_source("/dev/video99")


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "bgra8", "mono8", "mono16"])
def test_image_encodings_decode_to_the_same_rgb(encoding):
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    rgb = scene_frames(1)[0]
    if encoding.startswith("mono"):
        rgb = np.repeat(rgb[:, :, :1], 3, axis=2)
    msg = image_message(store, rgb, encoding, (1, 2), ros2=True, pad=6)
    np.testing.assert_array_equal(decode_image(msg, "sensor_msgs/msg/Image"), rgb)


def test_big_endian_mono16_and_bad_messages():
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    rgb = np.repeat(scene_frames(1)[0][:, :, :1], 3, axis=2)
    msg = image_message(store, rgb, "mono16", (1, 2), ros2=True)
    msg.data = msg.data.reshape(-1, 2)[:, ::-1].reshape(-1).copy()
    msg.is_bigendian = 1
    np.testing.assert_array_equal(decode_image(msg, "sensor_msgs/msg/Image"), rgb)
    msg.encoding = "yuv422"
    with pytest.raises(SourceError, match="unsupported image encoding 'yuv422'"):
        decode_image(msg, "sensor_msgs/msg/Image")
    msg.encoding, msg.height = "mono16", 500
    with pytest.raises(ValueError, match="do not hold"):
        decode_image(msg, "sensor_msgs/msg/Image")


@pytest.mark.parametrize("ros2,storage", [(False, None), (True, "sqlite3"), (True, "mcap")])
def test_bags_raw_and_compressed_topics_give_the_frames(tmp_path, ros2, storage):
    frames = scene_frames(4)
    path = write_bag(tmp_path / ("bag" if ros2 else "bag.bag"), frames, ros2=ros2, storage=storage or "sqlite3",
                     raw_encoding="bgr8" if ros2 else "rgb8")
    assert source_kind(str(path)) == "bag"
    assert image_topics(path) == [("/camera/image/compressed", "sensor_msgs/msg/CompressedImage", 4),
                                  ("/camera/image_raw", "sensor_msgs/msg/Image", 4)]
    for topic in ("/camera/image_raw", "/camera/image/compressed"):
        got = list(BagSource(path, topic))
        assert [f.index for f in got] == [0, 1, 2, 3]
        for f, rgb in zip(got, frames):
            np.testing.assert_array_equal(f.image, rgb)
        assert got[2].timestamp == pytest.approx(100.2) and got[2].stamp == (100, 2 * 10**8)
        assert got[0].frame_id == "camera"
    assert [f.index for f in BagSource(path, "/camera/image_raw", stride=2)] == [0, 2]
    with pytest.raises(SourceError, match=r"no topic '/nope'.*image_raw"):
        BagSource(path, "/nope")
    with pytest.raises(SourceError, match="not sensor_msgs/msg/Image"):
        BagSource(path, "/chatter")
    with pytest.raises(SourceError, match="give --topic"):
        open_source(str(path))


def test_unreadable_bag_is_a_clear_error(tmp_path):
    (tmp_path / "x.bag").write_bytes(b"#ROSBAG V2.0\n garbage")
    with pytest.raises(SourceError, match="cannot read"):
        image_topics(tmp_path / "x.bag")
    with pytest.raises(SourceError, match="no such ROS bag"):
        image_topics(tmp_path / "y.bag")


def test_live_source_reraises_a_failing_capture():
    class Broken:
        def read(self):
            raise OSError("USB unplugged")

        def release(self):
            pass

    with pytest.raises(SourceError, match="USB unplugged"):
        list(LiveSource(Broken()))
    assert threading.active_count() < 50
