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


def test_demo_prints_per_class_ap50_and_time_and_writes_images(tmp_path):
    r = run("demo", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "ms per image" in r.stdout and "all (mean)" in r.stdout
    for name in ("blue book", "satellite antenna", "wind chime", "galette", "semaphore yankee"):
        assert name in r.stdout
    assert Image.open(tmp_path / "00000.jpg").size == (640, 480)
    assert (tmp_path / "demo_results.json").is_file()


def test_demo_with_too_many_shots_is_a_clear_error(tmp_path):
    r = run("demo", "--out", str(tmp_path), "--shots", "9")
    assert r.returncode != 0 and "fewer than --shots 9" in r.stderr


def test_eval_cli_with_template_baseline(tmp_path):
    import json

    from tests.fixtures import make_coco

    path = make_coco(tmp_path / "data", 10, seed=4)
    out = tmp_path / "out"
    r = run("eval", "--method", "template", "--coco", str(path), "--images", str(path.parent / "images"),
            "--support-fraction", "0.4", "--shots", "1", "2",
            "--groups", "2", "--out", str(out))
    assert r.returncode == 0, r.stderr
    report = json.loads((out / "report.json").read_text())
    assert set(report["shots"]) == {"1", "2"} and len(report["shots"]["2"]["groups"]) == 2
    assert report["num_test_images"] == 6
    assert (out / "ap_vs_shots.png").is_file() and (out / "pr_curves.png").is_file()
    assert "| shots | AP |" in r.stdout
    r = run("eval", "--method", "template", "--coco", str(path), "--images", str(path.parent / "images"),
            "--classes", "nope", "--out", str(out))
    assert r.returncode == 2 and "no category named 'nope'" in r.stderr
