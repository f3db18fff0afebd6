"""One pixel cap for every source (``airdet.images.MAX_PIXELS``), read from a header before anything is decoded:
compressed and raw ROS messages, videos, arrays, files; and image files only of the formats a camera writes."""
from __future__ import annotations

import struct
import zlib
from types import SimpleNamespace

import numpy as np
import pytest

from airdet import images
from airdet.images import load_image
from airdet.sources import open_source
from airdet.sources.frame import SourceError
from airdet.sources.rosbag import COMPRESSED, decode_image
from tests.fixtures import scene_frames, write_video


def png_header(width: int, height: int) -> bytes:
    """A PNG that declares width x height pixels and holds none: a few dozen bytes that would decode to gigabytes."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 16)) + \
        chunk(b"IEND", b"")


def test_a_compressed_message_declaring_gigapixels_is_refused_before_decoding():
    msg = SimpleNamespace(data=png_header(10_000, 8_000), format="png")  # under Pillow's own bomb limit
    with pytest.raises(ValueError, match="80 megapixels, over the limit"):
        decode_image(msg, COMPRESSED, "camera message")
    msg = SimpleNamespace(data=png_header(40_000, 40_000), format="png")  # over it
    with pytest.raises(ValueError, match="decompression bomb"):
        decode_image(msg, COMPRESSED, "camera message")
    with pytest.raises(ValueError, match="not an image of"):
        decode_image(SimpleNamespace(data=b"%!PS-Adobe-3.0 EPSF-3.0\n", format="eps"), COMPRESSED)


def test_a_raw_message_declaring_gigapixels_is_refused_before_its_data_is_read():
    msg = SimpleNamespace(data=b"\x00" * 64, encoding="rgb8", is_bigendian=0, height=50_000, width=50_000,
                          step=150_000)
    with pytest.raises(ValueError, match="2500 megapixels"):
        decode_image(msg, "sensor_msgs/msg/Image")


def test_arrays_and_videos_over_the_cap_are_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(images, "MAX_PIXELS", 100 * 100)
    with pytest.raises(ValueError, match="over the limit"):
        load_image(np.zeros((120, 100, 3), np.uint8), "frame")
    assert load_image(np.zeros((100, 100, 3), np.uint8)).shape == (100, 100, 3)
    video = write_video(tmp_path / "v.mp4", scene_frames(2))  # 160 x 120
    with pytest.raises(SourceError, match="over the limit"):
        open_source(str(video))


def test_an_image_file_of_another_format_is_not_opened(tmp_path):
    eps = tmp_path / "drawing.eps"
    eps.write_bytes(b"%!PS-Adobe-3.0 EPSF-3.0\n%%BoundingBox: 0 0 10 10\nshowpage\n")
    with pytest.raises(ValueError, match="cannot decode"):
        load_image(eps)
