"""The ROS 1 node against a real roscore on loopback (Debian's ROS packages; `make test-ros` installs them): frames
published into the image topic, a class added from a box on a frame, its detections on ~detections, and the class
still there after the node is killed and restarted."""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

rospy = pytest.importorskip("rospy", reason="rospy not importable: `make test-ros` installs Debian's ROS 1 packages")
if shutil.which("roscore") is None:
    pytest.skip("no roscore: `make test-ros` installs Debian's ros-core", allow_module_level=True)

from tests.fixtures import scene_frames, tiny_detector  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def master(tmp_path_factory):
    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1",
               ROS_HOME=str(tmp_path_factory.mktemp("roshome")))
    proc = subprocess.Popen(["roscore", "-p", str(port)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME")})
    import rosgraph

    deadline = time.time() + 60
    while not rosgraph.is_master_online() and time.time() < deadline:
        time.sleep(0.2)
    assert rosgraph.is_master_online(), "roscore did not start"
    yield env
    os.killpg(proc.pid, signal.SIGTERM)
    proc.wait(timeout=30)


def start_node(env, ckpt, bank):
    return subprocess.Popen([sys.executable, "-m", "airdet.ros.node", "__name:=airdet", "_image_topic:=/cam/image",
                             f"_checkpoint:={ckpt}", f"_bank:={bank}", "_score_threshold:=0.0", "_threads:=1"],
                            env={**env, "PYTHONPATH": os.pathsep.join(sys.path)}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)


def to_image(rgb: np.ndarray, stamp):
    from sensor_msgs.msg import Image

    msg = Image()
    msg.header.stamp, msg.header.frame_id = stamp, "cam"
    msg.height, msg.width = rgb.shape[:2]
    msg.encoding, msg.step, msg.data = "rgb8", rgb.shape[1] * 3, rgb.tobytes()
    return msg


@pytest.mark.slow
def test_node_detects_a_class_added_at_run_time_and_keeps_it_across_a_restart(master, tmp_path):
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from airdet.ros.node import detection_message_classes

    _, ckpt, _ = tiny_detector(tmp_path)
    bank = tmp_path / "node.classes"
    rospy.init_node("airdet_test", anonymous=True, disable_signals=True)
    classes = detection_message_classes()
    got = {"detections": [], "events": [], "classes": [], "image": 0, "diag": []}
    rospy.Subscriber("/airdet/detections", classes["vision_msgs/Detection2DArray"],
                     lambda m: got["detections"].append(m), queue_size=10)
    rospy.Subscriber("/airdet/events", String, lambda m: got["events"].append(json.loads(m.data)), queue_size=10)
    rospy.Subscriber("/airdet/classes", String, lambda m: got["classes"].append(json.loads(m.data)), queue_size=10)
    rospy.Subscriber("/airdet/image_annotated", Image, lambda m: got.__setitem__("image", got["image"] + 1))
    rospy.Subscriber("/airdet/diagnostics", String, lambda m: got["diag"].append(json.loads(m.data)), queue_size=5)
    pub = rospy.Publisher("/cam/image", Image, queue_size=1)
    add = rospy.Publisher("/airdet/add_class", String, queue_size=1, latch=True)
    frames = scene_frames(4, seed=7)

    def wait(cond, timeout=90, publish=True):
        deadline = time.time() + timeout
        i = 0
        while time.time() < deadline and not cond():
            if publish:
                pub.publish(to_image(frames[i % 4], rospy.Time.from_sec(1000 + i)))
                i += 1
            time.sleep(0.2)
        return cond()

    node = start_node(master, ckpt, bank)
    try:
        assert wait(lambda: got["classes"] == [[]] or [] in got["classes"]), "the node did not come up"
        assert wait(lambda: got["diag"] and got["diag"][-1]["received"] > 0), "no frame reached the node"
        add.publish(String(json.dumps({"name": "star", "boxes": [[10, 10, 60, 60]]})))  # on the last frame
        assert wait(lambda: any(e.get("ok") for e in got["events"])), got["events"]
        assert got["events"][-1]["classes"] == ["star"]
        assert wait(lambda: any(len(m.detections) for m in got["detections"]))
        m = next(m for m in got["detections"] if len(m.detections))
        assert m.header.frame_id == "cam" and m.header.stamp.secs >= 1000
        assert m.detections[0].results[0].id == 0 and m.detections[0].bbox.size_x > 0
        assert got["image"] > 0
        bad = rospy.Publisher("/airdet/remove_class", String, queue_size=1, latch=True)
        bad.publish(String(json.dumps({"name": "ring"})))
        assert wait(lambda: any(not e["ok"] for e in got["events"]), publish=False)
        # calibrate on the frame the shot was boxed on and the last one received: shifts saved, scores calibrated
        cal = rospy.Publisher("/airdet/calibrate", String, queue_size=1, latch=True)
        cal.publish(String(json.dumps({"rate": "high"})))
        assert wait(lambda: any(e["command"] == "calibrate" and not e["ok"] for e in got["events"]), publish=False)
        cal.publish(String(json.dumps({"rate": 0.5, "view": True})))
        assert wait(lambda: any(e["command"] == "calibrate" and e["ok"] for e in got["events"]), publish=False)
        done = next(e for e in got["events"] if e["command"] == "calibrate" and e["ok"])
        assert done["frames"] == 2 and set(done["shifts"]) == {"star"}
    finally:
        node.send_signal(signal.SIGKILL)
        node.wait()
    # latched commands would reach the next node too (and remove a class there): take them back first
    add.unregister()
    bad.unregister()
    cal.unregister()
    got["classes"].clear()
    node = start_node(master, ckpt, bank)  # killed and restarted: the class is still there
    try:
        assert wait(lambda: ["star"] in got["classes"], publish=False), got["classes"]
    finally:
        node.terminate()
        node.wait(timeout=30)


@pytest.mark.slow
def test_a_bag_played_through_the_node_gives_what_airdet_detect_gives(master, tmp_path):
    """The node and `airdet detect --source BAG` on the same recorded frames: the same boxes, scores and classes."""
    from sensor_msgs.msg import Image

    from airdet.cli import main
    from airdet.ros.node import detection_message_classes
    from airdet.sources import BagSource
    from tests.fixtures import write_bag

    _, ckpt, bank = tiny_detector(tmp_path)
    bag = write_bag(tmp_path / "rec.bag", scene_frames(3, seed=13), ros2=False)
    out = tmp_path / "out"
    assert main(["detect", "--bank", str(bank), "--checkpoint", str(ckpt), "--source", str(bag), "--topic",
                 "/camera/image_raw", "--score-threshold", "0", "--out", str(out), "--draw", "none", "--no-progress"]) == 0
    lines = [json.loads(line) for line in (out / "detections.jsonl").read_text().splitlines()]
    if not rospy.core.is_initialized():
        rospy.init_node("airdet_test", anonymous=True, disable_signals=True)
    got = {}
    classes = detection_message_classes()
    rospy.Subscriber("/airdet/detections", classes["vision_msgs/Detection2DArray"],
                     lambda m: got.setdefault(m.header.stamp.to_nsec(), m), queue_size=10)
    pub = rospy.Publisher("/cam/image", Image, queue_size=1)
    node = start_node(master, ckpt, bank)
    try:
        frames = list(BagSource(bag, "/camera/image_raw"))
        for f in frames:  # one at a time: the node processes every frame
            stamp = rospy.Time(*f.stamp)
            deadline = time.time() + 90
            while stamp.to_nsec() not in got and time.time() < deadline:
                pub.publish(to_image(f.image, stamp))
                time.sleep(0.3)
            assert stamp.to_nsec() in got, "no detections for a played frame"
    finally:
        node.terminate()
        node.wait(timeout=30)
    for f, line in zip(frames, lines):
        m = got[rospy.Time(*f.stamp).to_nsec()]
        assert len(m.detections) == len(line["detections"])
        for d, mine in zip(m.detections, line["detections"]):
            (x1, y1, x2, y2), score, name = mine["box"], mine["score"], mine["name"]
            assert (d.bbox.center.x, d.bbox.center.y, d.bbox.size_x, d.bbox.size_y) == pytest.approx(
                ((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1), abs=0.02)
            assert d.results[0].score == pytest.approx(score, abs=1e-4)
            assert ["star", "ring"][d.results[0].id] == name
