"""`airdet detect` end to end on real files: outputs equal the Python API's, bags round-trip through rosbags, bad
input is one clear line and exit code 2, and a killed run leaves a parseable JSONL."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from PIL import Image

from airdet.cli import main
from airdet.sources import VideoFile
from tests.conftest import THREADS
from tests.fixtures import scene_frames, tiny_detector, write_bag, write_video


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("detect")
    det, ckpt, bank = tiny_detector(tmp)
    return det, ckpt, bank, tmp


def read_jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def assert_same(lines, dets_list):
    assert len(lines) == len(dets_list)
    for line, dets in zip(lines, dets_list):
        got = line["detections"]
        np.testing.assert_allclose(np.asarray([d["box"] for d in got]).reshape(-1, 4), dets.boxes_xyxy, atol=0.006)
        np.testing.assert_allclose([d["score"] for d in got], dets.scores, atol=6e-5)
        assert [d["name"] for d in got] == dets.names


def test_folder_outputs_equal_the_python_api(setup, tmp_path, capsys):
    det, ckpt, bank, _ = setup
    frames = scene_frames(3, seed=5)
    for i, f in enumerate(frames):
        Image.fromarray(f).save(tmp_path / f"{i}.png")
    (tmp_path / "zz_broken.png").write_bytes(b"\x89PNG broken")
    out = tmp_path / "out"
    rc = main(["detect", "--bank", str(bank), "--checkpoint", str(ckpt), "--source", str(tmp_path), "--out", str(out),
               "--score-threshold", "0.0", "--no-progress"])
    text = capsys.readouterr().out
    assert rc == 0
    lines = read_jsonl(out / "detections.jsonl")
    assert_same(lines, [det.detect(f, score_threshold=0.0) for f in frames])
    assert "skipped 1 unreadable input(s)" in text and "zz_broken.png" in text
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["0.png.jpg", "1.png.jpg", "2.png.jpg"]
    results = json.loads((out / "results.json").read_text())
    cats = json.loads((out / "results.categories.json").read_text())
    assert [c["name"] for c in cats["categories"]] == ["star", "ring"]
    assert len(results) == sum(len(line["detections"]) for line in lines)
    r = results[0]
    box = lines[0]["detections"][0]["box"]
    assert r["image_id"] == 0 and r["bbox"] == pytest.approx([box[0], box[1], box[2] - box[0], box[3] - box[1]],
                                                            abs=0.02)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 3 and summary["classes"] == ["star", "ring"]


def test_video_with_stride_equals_the_python_api_and_writes_an_mp4(setup, tmp_path, capsys):
    det, ckpt, bank, _ = setup
    video = write_video(tmp_path / "clip.mp4", scene_frames(6, seed=2), fps=10.0)
    out = tmp_path / "out"
    assert main(["detect", "--bank", str(bank), "--checkpoint", str(ckpt), "--source", str(video), "--out", str(out),
                 "--score-threshold", "0.0", "--stride", "2", "--no-progress"]) == 0
    frames = list(VideoFile(video, stride=2))
    lines = read_jsonl(out / "detections.jsonl")
    assert [line["index"] for line in lines] == [0, 2, 4]
    assert [line["timestamp"] for line in lines] == pytest.approx([0.0, 0.2, 0.4])
    assert_same(lines, [det.detect(f.image, score_threshold=0.0) for f in frames])
    assert len(list(VideoFile(out / "annotated.mp4"))) == 3
    assert "3 frames" in capsys.readouterr().out


@pytest.mark.parametrize("ros2", [False, True])
def test_bag_in_bag_out_opens_in_rosbags_with_the_detections(setup, tmp_path, capsys, ros2):
    from rosbags.highlevel import AnyReader

    from airdet.sinks.ros_messages import typestore

    det, ckpt, bank, _ = setup
    frames = scene_frames(3, seed=3)
    bag = write_bag(tmp_path / ("in" if ros2 else "in.bag"), frames, ros2=ros2,
                    raw_encoding="mono8" if ros2 else "bgr8")
    # no --topic: the image topics are listed, nothing else happens
    assert main(["detect", "--bank", str(bank), "--checkpoint", str(ckpt), "--source", str(bag)]) == 0
    assert "/camera/image/compressed  sensor_msgs/msg/CompressedImage  3 messages" in capsys.readouterr().out
    out, out_bag = tmp_path / "out", tmp_path / ("with_dets" if ros2 else "with_dets.bag")
    assert main(["detect", "--bank", str(bank), "--checkpoint", str(ckpt), "--source", str(bag), "--out", str(out),
                 "--topic", "/camera/image/compressed", "--out-bag", str(out_bag), "--score-threshold", "0.0",
                 "--no-progress"]) == 0
    lines = read_jsonl(out / "detections.jsonl")
    assert_same(lines, [det.detect(f, score_threshold=0.0) for f in frames])
    assert [line["timestamp"] for line in lines] == pytest.approx([100.0, 100.1, 100.2])
    assert (out / "annotated.mp4").is_file()
    if ros2:  # the copy's data file is named after its folder, and it keeps the input's format version
        import yaml

        assert sorted(p.name for p in out_bag.iterdir()) == ["metadata.yaml", "with_dets.db3"]
        version = [yaml.safe_load((b / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["version"]
                   for b in (bag, out_bag)]
        assert version[0] == version[1]
    with AnyReader([out_bag], default_typestore=typestore(ros2)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/camera/image_raw"] == counts["/camera/image/compressed"] == counts["/chatter"] == 3
        assert counts["/airdet/detections"] == 3
        conns = [c for c in reader.connections if c.topic == "/airdet/detections"]
        assert conns[0].msgtype == "vision_msgs/msg/Detection2DArray"
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
        stamps = [c for c in reader.connections if c.topic == "/airdet/detections/classes"]
        if not ros2:
            names = [json.loads(reader.deserialize(raw, c.msgtype).data)
                     for c, _, raw in reader.messages(connections=stamps)]
            assert names == [["star", "ring"]]
    for msg, line in zip(msgs, lines):
        assert (msg.header.stamp.sec, msg.header.frame_id) == (int(line["timestamp"]), "camera")
        first = line["detections"][0]
        assert len(msg.detections) == len(line["detections"])
        d, (x1, y1, x2, y2) = msg.detections[0], first["box"]
        center = d.bbox.center.position if ros2 else d.bbox.center
        assert (center.x, center.y, d.bbox.size_x) == pytest.approx(((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1), abs=0.01)
        hyp = d.results[0]
        if ros2:
            assert hyp.hypothesis.class_id == first["name"]
            assert hyp.hypothesis.score == pytest.approx(first["score"], abs=1e-4)
        else:
            assert ["star", "ring"][hyp.id] == first["name"]


def test_bad_input_is_one_clear_line_and_exit_code_2(setup, tmp_path, capsys):
    det, ckpt, bank, _ = setup
    base = ["detect", "--bank", str(bank), "--checkpoint", str(ckpt), "--no-progress", "--out", str(tmp_path / "o")]
    cases = [
        (["--source", str(tmp_path / "nothing.jpg")], "no such source"),
        (["--source", "/dev/video99"], "cannot open camera"),
        (["--source", str(write_bag(tmp_path / "b.bag", scene_frames(1), ros2=False)), "--topic", "/nope"],
         "has no topic '/nope'"),
        (["--source", str(tmp_path), "--score-threshold", "1.5"], "--score-threshold: expected a number in [0, 1], got 1.5"),
        (["--source", str(tmp_path), "--stride", "0"], "--stride: expected a whole number >= 1, got 0"),
    ]
    for extra, message in cases:
        assert main(base + extra) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err
    assert main(["detect", "--bank", str(tmp_path / "none.classes"), "--checkpoint", str(ckpt), "--source",
                 str(tmp_path)]) == 2
    assert "no class bank at" in capsys.readouterr().err


def test_unknown_encoding_mid_stream_keeps_the_frames_before_it(setup, tmp_path, capsys):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from tests.fixtures import image_message

    det, ckpt, bank, _ = setup
    store = get_typestore(Stores.ROS1_NOETIC)
    frames = scene_frames(3, seed=4)
    path = tmp_path / "mixed.bag"
    with Writer(path) as w:
        c = w.add_connection("/cam", "sensor_msgs/msg/Image", typestore=store)
        for i, f in enumerate(frames):
            msg = image_message(store, f, "rgb8", (1, i), ros2=False)
            if i == 2:
                msg.encoding = "yuv422"
            w.write(c, 10**9 + i, store.serialize_ros1(msg, "sensor_msgs/msg/Image"))
    out = tmp_path / "out"
    assert main(["detect", "--bank", str(bank), "--checkpoint", str(ckpt), "--source", str(path), "--topic", "/cam",
                 "--out", str(out), "--score-threshold", "0", "--no-progress"]) == 2
    assert "unsupported image encoding 'yuv422'" in capsys.readouterr().err
    lines = read_jsonl(out / "detections.jsonl")
    assert_same(lines, [det.detect(f, score_threshold=0.0) for f in frames[:2]])
    assert json.loads((out / "results.json").read_text())


@pytest.mark.slow
def test_jsonl_survives_kill_9(setup, tmp_path):
    det, ckpt, bank, _ = setup
    for i, f in enumerate(scene_frames(40, seed=6)):
        Image.fromarray(f).save(tmp_path / f"{i:03d}.png")
    out = tmp_path / "out"
    env = dict(os.environ, OMP_NUM_THREADS=THREADS)
    proc = subprocess.Popen([sys.executable, "-m", "airdet.cli", "detect", "--bank", str(bank), "--checkpoint",
                             str(ckpt), "--source", str(tmp_path), "--out", str(out), "--score-threshold", "0", "--max-fps",
                             "8", "--no-progress"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    jsonl = out / "detections.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and (not jsonl.exists() or jsonl.read_text().count("\n") < 5):
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    text = jsonl.read_text()
    assert text.endswith("\n")
    lines = [json.loads(line) for line in text.splitlines()]
    assert 5 <= len(lines) < 40
    assert [line["index"] for line in lines] == list(range(len(lines)))


def test_source_bank_and_out_bag_errors_come_before_the_model_loads(setup, tmp_path, capsys, monkeypatch):
    import airdet.cli.detect as detect_cli

    _, ckpt, bank, _ = setup

    def no_model(*a, **k):
        raise AssertionError("the model was loaded before the arguments were checked")

    monkeypatch.setattr(detect_cli, "open_model", no_model)
    bag = write_bag(tmp_path / "b.bag", scene_frames(1), ros2=False)
    (tmp_path / "exists.bag").write_bytes(b"")
    base = ["detect", "--checkpoint", str(ckpt), "--no-progress", "--out", str(tmp_path / "o")]
    cases = [
        (["--bank", str(bank), "--source", str(tmp_path / "missing.bag"), "--topic", "/t"], "no such ROS bag"),
        (["--bank", str(bank), "--source", str(bag), "--topic", "/nope"], "has no topic '/nope'"),
        (["--bank", str(bank), "--source", str(bag), "--topic", "/chatter"], "/chatter"),
        (["--bank", str(bank), "--source", str(bag), "--topic", "/camera/image_raw", "--out-bag", str(bag)],
         "is the input bag"),
        (["--bank", str(bank), "--source", str(bag), "--topic", "/camera/image_raw", "--out-bag",
          str(tmp_path / "exists.bag")], "exists; remove it"),
        (["--bank", str(tmp_path / "none.classes"), "--source", str(bag), "--topic", "/camera/image_raw"],
         "no class bank at"),
    ]
    for extra, message in cases:
        assert main(base + extra) == 2, extra
        err = capsys.readouterr().err
        assert message in err and "model was loaded" not in err and "Traceback" not in err, err


def test_profile_accurate_detects_at_two_scales_as_the_python_api(setup, tmp_path, capsys):
    det, ckpt, bank, _ = setup
    frames = scene_frames(2, seed=9)
    for i, f in enumerate(frames):
        Image.fromarray(f).save(tmp_path / f"{i}.png")
    out = tmp_path / "out"
    assert main(["detect", "--bank", str(bank), "--checkpoint", str(ckpt), "--source", str(tmp_path), "--out",
                 str(out), "--score-threshold", "0.0", "--no-progress", "--profile", "accurate"]) == 0
    det.set_profile("accurate")
    try:
        assert det.query_scales.extra == (720,)
        assert_same(read_jsonl(out / "detections.jsonl"), [det.detect(f, score_threshold=0.0) for f in frames])
    finally:
        det.set_profile("fast")
    assert det.query_scales.extra == ()
    with pytest.raises(ValueError, match="unknown profile"):
        det.set_profile("fastest")
    assert main(["detect", "--bank", str(bank), "--source", str(tmp_path), "--profile", "fastest"]) == 2
    assert "invalid choice: 'fastest'" in capsys.readouterr().err
