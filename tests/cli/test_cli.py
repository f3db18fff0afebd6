import json
import stat
import subprocess
import sys

import pytest
import torch
from PIL import Image

from airdet.cli import main

# What `airdet demo` measures on the shipped demo set with the shipped model in its default settings (shared
# proposals, the near pass, rival classes; docs/results.md): 3 shots, 5 classes, 20 queries, CPU. The margin absorbs BLAS /
# platform differences in the scores' last digits.
RELEASE_AP50 = 49.9
MARGIN = 3.0


def run(*args):
    return subprocess.run([sys.executable, "-m", "airdet.cli", *args], capture_output=True, text=True, timeout=300)


def test_help_and_version_answer_without_importing_torch():
    code = ("import sys; from airdet import cli\n"
            "try:\n    cli.main(['--version'])\nexcept SystemExit:\n    pass\n"
            "print('torch' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[-1] == "False" and "airdet 0.1.0" in r.stdout
    r = run("--help")
    assert r.returncode == 0
    listed = r.stdout.split("{", 1)[1].split("}", 1)[0].split(",")
    assert set(listed) == COMMANDS and len(listed) == len(COMMANDS)


COMMANDS = {"demo", "classes", "detect", "serve", "eval", "train", "finetune", "export", "export-onnx", "convert",
            "presets", "info", "bench"}


def test_every_command_has_its_own_help_and_the_docstring_lists_it(capsys):
    import airdet.cli as cli

    for command in sorted(COMMANDS):
        assert main([command, "--help"]) == 0, command
        assert capsys.readouterr().out.startswith(f"usage: airdet {command}")
        assert f"airdet {command} " in cli.__doc__, command


def test_old_threshold_spellings_work_for_one_release_with_a_notice(capsys):
    from airdet.cli import build_parser

    args = build_parser().parse_args(["detect", "--bank", "b", "--source", "s", "--score", "0.4"])
    assert args.score_threshold == 0.4
    assert "--score is deprecated" in capsys.readouterr().err
    assert build_parser().parse_args(["demo", "--draw-threshold", "0.2"]).score_threshold == 0.2
    assert build_parser().parse_args(["detect", "--bank", "b", "--source", "s"]).score_threshold == 0.3
    assert build_parser().parse_args(["eval", "--coco", "c"]).score_threshold == 0.05


def test_presets_and_info(capsys):
    assert main(["presets"]) == 0
    assert "airdet_lite0" in capsys.readouterr().out.split()
    assert main(["info", "arpn_lite0", "model.head.box_hidden=64"]) == 0
    out = capsys.readouterr().out
    assert "parameters" in out and "roi_heads" in out


def test_threads_option_sets_torch_threads(capsys):
    before = torch.get_num_threads()
    try:
        assert main(["--threads", "1", "presets"]) == 0
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    assert main(["--threads", "0", "presets"]) == 2
    assert "--threads: expected a whole number in [1, " in capsys.readouterr().err
    assert main(["--threads", "100000", "presets"]) == 2  # used to exhaust the thread limit and crash
    assert "--threads: expected a whole number in [1, " in capsys.readouterr().err


@pytest.mark.parametrize("argv,message", [
    (["detect", "--bank", "b", "--source", "s", "--max-fps", "1e-300"], "--max-fps: expected frames per second"),
    (["serve", "--port", "99999"], "--port: expected a port in [1, 65535], got 99999"),
    (["serve", "--max-fps", "0"], "--max-fps: expected frames per second"),
])
def test_out_of_range_rates_and_ports_are_one_line_errors(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_bad_input_gives_clear_error(capsys):
    assert main(["info", "no_such_preset"]) == 2
    assert "no config file or preset" in capsys.readouterr().err
    assert main(["info", "airdet_lite0", "model.rpn.nms_tresh=0.1"]) == 2
    assert "did you mean 'model.rpn.nms_thresh'" in capsys.readouterr().err


def test_overrides_after_an_option_join_the_commands_overrides(capsys):
    # `airdet train CFG --resume train.max_iter=100` used to stop at "unrecognized arguments"
    assert main(["train", "airdet_lite0", "--no-progress", "train.max_itr=5"]) == 2
    err = capsys.readouterr().err
    assert "train.max_itr" in err and "did you mean 'train.max_iter'" in err and "unrecognized" not in err
    assert main(["presets", "model.rpn.nms_thresh=0.1"]) == 2  # a command without overrides still refuses them
    assert "unrecognized arguments: model.rpn.nms_thresh=0.1" in capsys.readouterr().err
    assert main(["train", "airdet_lite0", "--no-progress", "--bogus"]) == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_keeps_its_ap50_prints_the_table_and_writes_readable_files(tmp_path):
    r = run("demo", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "ms per image" in r.stdout and "all (mean)" in r.stdout and "IoU >= 0.5" in r.stdout
    for name in ("blue book", "satellite antenna", "wind chime", "galette", "semaphore yankee"):
        assert name in r.stdout
    summary = json.loads((tmp_path / "demo_results.json").read_text())
    assert summary["ap50"] >= RELEASE_AP50 - MARGIN, summary["ap50_per_class"]
    assert len(list(tmp_path.glob("*.jpg"))) == summary["queries"] == 20
    assert Image.open(tmp_path / "00000.jpg").size == (640, 480)
    # Written atomically but with the usual umask-respecting mode, not mkstemp's private 0600.
    assert stat.S_IMODE((tmp_path / "demo_results.json").stat().st_mode) & 0o044 == 0o044


def test_demo_with_too_many_shots_is_a_clear_error(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--shots", "9"]) == 2
    assert "fewer than --shots 9" in capsys.readouterr().err


def test_demo_refuses_a_score_threshold_outside_0_1(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--score-threshold", "1.5"]) == 2
    assert "expected a number in [0, 1], got 1.5" in capsys.readouterr().err


@pytest.mark.slow
def test_eval_cli_with_template_baseline(tmp_path):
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


def test_eval_cli_with_a_model_checkpoint(tmp_path, capsys):
    from airdet.checkpoint import save_checkpoint
    from tests.conftest import build_tiny, tiny_config
    from tests.fixtures import make_coco

    ckpt = save_checkpoint(tmp_path / "tiny.safetensors", build_tiny(), tiny_config())
    path = make_coco(tmp_path / "data", 10, seed=4)
    out = tmp_path / "out"
    assert main(["eval", "--method", "model", "--checkpoint", str(ckpt), "--coco", str(path), "--images",
                 str(path.parent / "images"), "--support-fraction", "0.4", "--shots", "1", "--groups", "2",
                 "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    groups = report["shots"]["1"]["groups"]
    assert len(groups) == 2 and report["method"] == "model"
    # An untrained model still detects (scores near 0.5) and every detection is scored by COCOeval.
    assert all(g["num_detections"] > 0 for g in groups)
    assert set(groups[0]["stats"]) >= {"AP", "AP50", "AP75"}
    assert "| shots | AP |" in capsys.readouterr().out


@pytest.mark.slow
def test_train_export_finetune_chain_from_the_shell(tmp_path, capsys):
    """The CLI paths of train, export and finetune (with a recipe file) on the tiny fixture, in one chain."""
    from tests.training.train_helpers import train_overrides

    run = tmp_path / "run"
    assert main(["train", "airdet_lite0", *train_overrides(tmp_path, run, 2), "--no-progress"]) == 0
    assert '"iterations": 2' in capsys.readouterr().out  # the run's summary, as JSON
    assert (run / "model_final.safetensors").is_file()
    release = tmp_path / "release.safetensors"
    assert main(["export", str(run), str(release), "--command", "airdet train ..."]) == 0
    assert json.loads(release.with_suffix(".json").read_text())["training"]["iterations"] == 2
    recipe = tmp_path / "ft.yaml"
    recipe.write_text("train:\n  max_iter: 2\n  lr: 0.001\n  checkpoint_period: 10\n")
    data = tmp_path / "data"
    assert main(["finetune", "--checkpoint", str(release), "--coco", str(data / "instances.json"), "--images",
                 str(data / "images"), "--classes", "cross", "star", "--shots", "2", "--out", str(tmp_path / "ft"),
                 "--recipe", str(recipe), "--no-progress"]) == 0
    assert "fine-tuning took" in capsys.readouterr().out
    assert json.loads((tmp_path / "ft" / "summary.json").read_text())["iterations"] == 2
    # A recipe that tries to change the model is refused with a message naming the section.
    recipe.write_text("model:\n  scs: false\n")
    assert main(["finetune", "--checkpoint", str(release), "--coco", str(data / "instances.json"), "--classes",
                 "cross", "star", "--out", str(tmp_path / "ft2"), "--recipe", str(recipe)]) == 2
    assert "holds only a 'train:' mapping" in capsys.readouterr().err


def test_nonsense_values_and_bad_configs_are_one_line_and_exit_2(tmp_path, capsys):
    (tmp_path / "broken.yaml").write_text("model: {backbone: [unclosed\n")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    (tmp_path / "file").write_text("x")
    cases = [
        (["train", str(tmp_path / "broken.yaml")], "is not valid YAML"),
        (["train", str(tmp_path / "list.yaml")], "a config must be a mapping"),
        (["train", "airdet_lite0", "train.max_iter=-5"], "train.max_iter: expected a value >= 1, got -5"),
        (["info", "airdet_lite0", "model.head.nms_thresh=5.0"], "model.head.nms_thresh: expected a value in [0, 1]"),
        (["info", "airdet_lite0", "train.optimizer=adam"], "train.optimizer: expected one of sgd, adamw"),
        (["eval", "--method", "template", "--coco", "x.json", "--max-images", "-19"], "--max-images: expected a whole"),
        (["eval", "--method", "template", "--coco", "x.json", "--groups", "0"], "--groups: expected a whole number"),
        (["eval", "--method", "template", "--coco", "x.json", "--support-fraction", "1.5"], "expected a number in [0, 1]"),
        (["eval", "--method", "template", "--coco", "x.json", "--support-fraction", "-0.5"], "expected a number in"),
        (["demo", "--shots", "-1"], "--shots: expected a whole number >= 1, got -1"),
        (["bench", "build", "--out", str(tmp_path / "file")], "is a file"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (argv, err)


def test_serve_refuses_a_port_in_use_or_a_bad_host_before_loading_the_model(capsys):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        assert main(["serve", "--port", str(port), "--checkpoint", "/no/such/model"]) == 2
        err = capsys.readouterr().err
        assert f"cannot listen on 127.0.0.1:{port}" in err and "/no/such/model" not in err
    assert main(["serve", "--host", "999.1.1.1", "--checkpoint", "/no/such/model"]) == 2
    assert "--host '999.1.1.1': not an address" in capsys.readouterr().err


@pytest.mark.parametrize("content,message", [
    ({"images": [], "annotations": [], "categories": [{"id": 1, "name": "a"}]}, "has no images"),
    ({"images": [{"id": 1, "file_name": "x.jpg", "width": 10, "height": 10}], "annotations": [], "categories": []},
     "has no categories"),
])
def test_eval_refuses_a_test_set_with_nothing_to_evaluate(content, message, tmp_path, capsys):
    path = tmp_path / "empty.json"
    path.write_text(json.dumps(content))
    (tmp_path / "x.jpg").write_bytes(b"")
    assert main(["eval", "--method", "template", "--coco", str(path), "--missing", "skip"]) == 2
    assert message in capsys.readouterr().err


def test_a_negative_box_value_is_read_as_a_value_and_refused_for_its_numbers(tmp_path, capsys):
    from airdet.cli import join_negative_values

    assert join_negative_values(["classes", "add", "x", "--box", "-5,0,10,10"]) == ["classes", "add", "x",
                                                                                    "--box=-5,0,10,10"]
    image = tmp_path / "a.png"
    Image.new("RGB", (40, 30)).save(image)
    assert main(["classes", "add", "x", "--image", str(image), "--box", "-5,0,10,10", "--bank",
                 str(tmp_path / "b.classes"), "--preset", "airdet_lite0", "--set", "model.backbone.weights=null"]) == 2
    assert "lies outside the 40x30 image" in capsys.readouterr().err


def test_unclear_inputs_get_messages_that_name_them(tmp_path):
    from airdet.data.dataset import DatasetError, load_coco
    from airdet.data.support import load_support_file
    from airdet.images import atomic_write_bytes

    coco = tmp_path / "c.json"
    coco.write_text(json.dumps({"images": [{"id": "one", "file_name": "a.jpg", "width": 1, "height": 1}],
                                "annotations": [], "categories": []}))
    with pytest.raises(DatasetError, match="COCO ids are whole numbers"):
        load_coco(coco)
    bad = tmp_path / "support.json"
    bad.write_text("{not json")
    with pytest.raises(DatasetError, match="support.json: the support file is not valid JSON"):
        load_support_file(bad)
    with pytest.raises(IsADirectoryError, match="is a folder; give a file path"):
        atomic_write_bytes(tmp_path, b"x")


def test_threads_may_follow_the_command_and_help_says_each_default_once(capsys):
    from airdet.cli import hoist_threads

    assert hoist_threads(["detect", "--bank", "b", "--threads", "1"]) == ["--threads", "1", "detect", "--bank", "b"]
    assert hoist_threads(["demo", "--threads=2"]) == ["--threads=2", "demo"]
    assert main(["detect", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: the model's config) (default: None)" not in text and "(default: None)" not in text
