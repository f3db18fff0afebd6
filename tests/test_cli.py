import subprocess
import sys

from PIL import Image


def run(*args):
    return subprocess.run([sys.executable, "-m", "airdet.cli", *args], capture_output=True, text=True, timeout=300)


def test_presets_and_info():
    r = run("presets")
    assert r.returncode == 0 and "airdet_lite0" in r.stdout.split()
    r = run("info", "arpn_lite0", "model.head.box_hidden=64")
    assert r.returncode == 0 and "parameters" in r.stdout and "roi_heads" in r.stdout


def test_bad_input_gives_clear_error():
    r = run("info", "no_such_preset")
    assert r.returncode == 2 and "no config file or preset" in r.stderr
    r = run("info", "airdet_lite0", "model.rpn.nms_tresh=0.1")
    assert r.returncode == 2 and "did you mean 'model.rpn.nms_thresh'" in r.stderr


def test_demo_runs_end_to_end_and_says_it_is_untrained(tmp_path):
    r = run("demo", "--out", str(tmp_path), "--queries", "1")
    assert r.returncode == 0, r.stderr
    assert "UNTRAINED" in r.stdout and "ms per 640x480 image" in r.stdout
    out = tmp_path / "query_0.jpg"
    assert Image.open(out).size == (640, 480)
