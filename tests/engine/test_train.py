import json

import pytest

from airdet.config import load_config
from airdet.engine.train import train
from tests.engine.train_helpers import train_overrides


def losses(out):
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_five_iterations_write_logs_checkpoints_and_a_loadable_model(tmp_path):
    out = tmp_path / "run"
    summary = train(load_config("airdet_lite0", train_overrides(tmp_path, out, 5)), progress=False)
    assert summary["iterations"] == 5
    log = losses(out)
    assert [r["iteration"] for r in log] == [1, 2, 3, 4, 5]
    assert all(set(r) >= {"loss_rpn_cls", "loss_cls", "lr", "iters_per_s"} for r in log)
    assert sorted(p.name for p in out.glob("ckpt_*.safetensors")) == [
        "ckpt_0000002.safetensors", "ckpt_0000004.safetensors", "ckpt_0000005.safetensors"]
    assert (out / "last_checkpoint").read_text() == "ckpt_0000005"
    assert list((out / "tensorboard").glob("events.out.tfevents.*"))
    from airdet import Detector

    det = Detector.from_checkpoint(out / "model_final.safetensors")
    assert det.config.data.shots == 2


def test_warmup_and_parameter_groups(tmp_path):
    out = tmp_path / "run"
    train(load_config("airdet_lite0", train_overrides(tmp_path, out, 3, ["train.warmup_iters=4"])), progress=False)
    lrs = [r["lr"] for r in losses(out)]
    # The logged lr is the first group's (head, x2): warmup goes 0.1 -> 1 linearly over 4 iterations.
    assert lrs[0] == pytest.approx(0.005 * 2 * (0.1 + 0.9 * 1 / 4))
    assert lrs[0] < lrs[1] < lrs[2]


def test_bad_inputs(tmp_path):
    with pytest.raises(Exception, match="data.train_json is not set"):
        train(load_config("airdet_lite0", train_overrides(tmp_path, tmp_path / "a", 1, ["data.train_json=''"])),
              progress=False)
    with pytest.raises(FileNotFoundError, match="no annotation file"):
        train(load_config("airdet_lite0", train_overrides(tmp_path, tmp_path / "b", 1,
                                                          ["data.train_json=/nonexistent/x.json"])), progress=False)
