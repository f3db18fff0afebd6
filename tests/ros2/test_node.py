"""The ROS 2 node over a real DDS (Fast DDS from the PyPI wheels), on a private domain: two cameras in, detections
out with the input stamps, a class taught at run time detected from the next frames, a bad request refused with the
node still running, and a killed node leaving a bank that loads."""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip("rclpy", reason="the ROS 2 wheels are not installed (pip install 'airdet[ros2]')")

from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from airdet.api import Detector  # noqa: E402
from tests.fixtures import scene_frames, tiny_detector  # noqa: E402

CAMERAS = ("/cam0/image", "/cam1/image")


def image_msg(rgb, sec: int) -> Image:
    msg = Image()
    msg.header.stamp.sec, msg.header.frame_id = sec, "camera"
    msg.height, msg.width, msg.encoding, msg.step = rgb.shape[0], rgb.shape[1], "rgb8", rgb.shape[1] * 3
    msg.data = rgb.tobytes()
    return msg


@pytest.mark.slow
def test_two_cameras_classes_taught_at_run_time_and_a_killed_node(tmp_path):
    domain = str(random.Random(os.getpid()).randint(100, 200))
    os.environ["ROS_DOMAIN_ID"] = domain
    _, ckpt, _ = tiny_detector(tmp_path)
    bank = tmp_path / "node.classes"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path), ROS_DOMAIN_ID=domain)
    node = subprocess.Popen([sys.executable, "-m", "airdet.ros2.node", "--ros-args",
                             "-p", f"image_topics:=[{', '.join(CAMERAS)}]", "-p", f"checkpoint:={ckpt}",
                             "-p", f"bank:={bank}", "-p", "score_threshold:=0.0"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    rclpy.init()
    test = rclpy.create_node("airdet_test")
    got = {c: [] for c in CAMERAS}
    events, classes = [], []
    for c in CAMERAS:
        test.create_subscription(String, f"{c}/airdet/detections", lambda m, c=c: got[c].append(json.loads(m.data)),
                                 10)
    test.create_subscription(String, "/airdet/events", lambda m: events.append(json.loads(m.data)), 10)
    test.create_subscription(String, "/airdet/classes", lambda m: classes.append(json.loads(m.data)),
                             QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    pubs = {c: test.create_publisher(Image, c, qos_profile_sensor_data) for c in CAMERAS}
    add = test.create_publisher(String, "/airdet/add_class", 10)
    frames = scene_frames(4, seed=3)
    sent: dict[str, set[int]] = {c: set() for c in CAMERAS}

    def spin_until(done, seconds: float, send_from: int | None = None) -> bool:
        end, sec = time.time() + seconds, 1000 + len(sent[CAMERAS[0]])
        while time.time() < end:
            if send_from is not None:
                for i, c in enumerate(CAMERAS):
                    pubs[c].publish(image_msg(frames[(sec + i) % len(frames)], sec))
                    sent[c].add(sec)
                sec += 1
            rclpy.spin_once(test, timeout_sec=0.1)
            if done():
                return True
            assert node.poll() is None, node.stderr.read()
        return False

    try:
        assert spin_until(lambda: classes == [[]], 90), "the node did not come up"  # the latched class list
        assert spin_until(lambda: False, 1.0, send_from=0) is False  # frames on both cameras, no class yet
        add.publish(String(data=json.dumps({"name": "star", "boxes": [[10, 10, 60, 60]], "camera": CAMERAS[1]})))
        assert spin_until(lambda: any(e["command"] == "add_class" for e in events), 30, send_from=0)
        assert events[-1]["ok"] and events[-1]["classes"] == ["star"] and bank.is_file()
        assert spin_until(lambda: all(len(v) >= 2 for v in got.values()), 60, send_from=0)
        for c in CAMERAS:  # every output names a frame that camera sent, with its frame id, and the class
            for rec in got[c]:
                assert rec["stamp"]["sec"] in sent[c] and rec["frame_id"] == "camera"
                assert {d["name"] for d in rec["detections"]} <= {"star"}
        bad = {"name": "ring", "boxes": [[0, 0, 5, 5]] * 20, "camera": CAMERAS[0]}  # over one class's shots
        add.publish(String(data=json.dumps(bad)))
        assert spin_until(lambda: len(events) >= 2, 30, send_from=0)
        assert not events[-1]["ok"] and "1 to 10 boxes" in events[-1]["error"]
        wrong = test.create_publisher(String, "/airdet/add_negatives", 10)  # "wrong": the answer says what went
        wrong.publish(String(data=json.dumps({"name": "star", "boxes": [[70, 70, 110, 110]], "camera": CAMERAS[0]})))
        assert spin_until(lambda: any(e["command"] == "add_negatives" for e in events), 30, send_from=0)
        assert events[-1]["ok"] and events[-1]["negatives"] == 1 and events[-1]["still_detected"] in (0, 1)
        undo = test.create_publisher(String, "/airdet/undo", 10)  # the negative taken back
        undo.publish(String(data="{}"))
        assert spin_until(lambda: events[-1]["command"] == "undo", 30, send_from=0)
        assert events[-1]["ok"] and events[-1]["undone"] == "add 1 negative to 'star'"
        before = len(got[CAMERAS[0]])
        assert spin_until(lambda: len(got[CAMERAS[0]]) > before, 30, send_from=0)  # still detecting
    finally:
        node.send_signal(signal.SIGKILL)
        node.wait(timeout=30)
        test.destroy_node()
        rclpy.shutdown()
    det = Detector.from_checkpoint(ckpt)
    det.load_classes(bank)  # killed at any moment, the bank on disk loads
    assert det.classes == ["star"]
