"""Distributed equivalence, exact resume after a real kill, and faults (NaN, full disk, config mismatch)."""
import errno
import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from airdet.config import load_config
from airdet.training.state import ResumeError, latest_checkpoint
from airdet.training.train import TrainingError, train
from tests.training.train_helpers import train_overrides

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
# Take every anchor and ROI, so that no random subsampling separates the runs being compared.
DETERMINISTIC = ["model.rpn.batch_size_per_image=100000", "model.head.batch_size_per_image=100000"]


def cli_train(overrides, *extra, torchrun=0, wait=True, preset="airdet_lite0"):
    prefix = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(torchrun), "--master_port",
              str(29400 + os.getpid() % 500), "-m", "airdet.cli"] if torchrun else [sys.executable, "-m", "airdet.cli"]
    cmd = [*prefix, "train", preset, *overrides, "--no-progress", *extra]
    if not wait:
        return subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    r = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def metrics(out):
    return {r["iteration"]: r for r in map(json.loads, (out / "metrics.jsonl").read_text().splitlines())}


@pytest.mark.slow
def test_two_gloo_processes_match_one_process(tmp_path):
    """2 ranks x 1 query == 1 rank x 2 queries: rpn and classification losses within 1% for 3 iterations.

    loss_box_reg is left out: each rank divides it by its own count of foreground ROIs (as detectron2 does), so the
    mean over ranks is not the global ratio. The model is A-RPN: SCS, GLR and PRE hold BatchNorm layers in batch
    mode, whose statistics are per process (no SyncBN on CPU), so with them the two set-ups differ by design (6 %
    in loss_rpn_box once SCS carries half the RPN input); A-RPN has no batch-dependent layer.
    """
    one, two = tmp_path / "one", tmp_path / "two"
    cli_train(train_overrides(tmp_path, one, 3, DETERMINISTIC), preset="arpn_lite0")
    cli_train(train_overrides(tmp_path, two, 3, DETERMINISTIC), torchrun=2, preset="arpn_lite0")
    a, b = metrics(one), metrics(two)
    assert sorted(a) == sorted(b) == [1, 2, 3]
    for it in a:
        for k in ("loss_rpn_cls", "loss_rpn_box", "loss_cls"):
            assert b[it][k] == pytest.approx(a[it][k], rel=1e-2), (it, k)
    assert json.loads((two / "summary.json").read_text())["world_size"] == 2


@pytest.mark.slow
def test_resume_after_a_real_kill_continues_exactly(tmp_path):
    full, killed = tmp_path / "full", tmp_path / "killed"
    cli_train(train_overrides(tmp_path, full, 8, DETERMINISTIC))
    proc = cli_train(train_overrides(tmp_path, killed, 8, DETERMINISTIC), wait=False)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        last = latest_checkpoint(killed)
        if last is not None and last.name >= "ckpt_0000004.safetensors":
            break
        time.sleep(0.05)
    assert proc.poll() is None, f"run ended before it could be killed: {proc.stderr.read()[-2000:]}"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    resumed_from = int(latest_checkpoint(killed).stem.split("_")[1])
    assert 4 <= resumed_from < 8
    cli_train(train_overrides(tmp_path, killed, 8, DETERMINISTIC), "--resume")
    a, b = metrics(full), metrics(killed)
    assert sorted(b) == list(range(1, 9))
    for it in range(resumed_from + 1, 9):
        for k in ("loss_rpn_cls", "loss_rpn_box", "loss_cls", "loss_box_reg"):
            assert b[it][k] == pytest.approx(a[it][k], rel=1e-5, abs=1e-7), (it, k)


@pytest.mark.slow
def test_resume_with_another_config_is_refused(tmp_path):
    out = tmp_path / "run"
    train(load_config("airdet_lite0", train_overrides(tmp_path, out, 2)), progress=False)
    with pytest.raises(ResumeError, match="train.lr"):
        train(load_config("airdet_lite0", train_overrides(tmp_path, out, 4, ["train.lr=0.1"])), resume=True,
              progress=False)
    with pytest.raises(FileExistsError, match="--resume"):
        train(load_config("airdet_lite0", train_overrides(tmp_path, out, 4)), progress=False)
    with pytest.raises(ResumeError, match="model.module_norm"):
        train(load_config("airdet_lite0", train_overrides(tmp_path, out, 4, ["model.module_norm=group"])),
              resume=True, progress=False)
    # A run saved before a key existed (its default computes what the code did then) resumes; so does a longer run.
    meta_file = latest_checkpoint(out).with_suffix(".json")
    meta = json.loads(meta_file.read_text())
    del meta["config"]["model"]["module_norm"], meta["config"]["train"]["data_seed"]
    meta_file.write_text(json.dumps(meta))
    summary = train(load_config("airdet_lite0", train_overrides(tmp_path, out, 3)), resume=True, progress=False)
    assert summary["start_iteration"] == 2 and summary["iterations"] == 3


def test_nan_loss_stops_naming_the_iteration_and_keeps_the_checkpoint(tmp_path):
    """Warm up from a sane learning rate into a divergent one: iteration 1 is checkpointed, then training blows up."""
    out = tmp_path / "run"
    cfg = load_config("airdet_lite0", train_overrides(tmp_path, out, 40, [
        "train.lr=1e12", "train.warmup_iters=3", "train.warmup_factor=1e-15", "train.checkpoint_period=1"]))
    with pytest.raises(TrainingError, match=r"non-finite (loss|weights) (at|after) iteration \d+") as err:
        train(cfg, progress=False)
    failed_at = int(re.search(r"iteration (\d+)", str(err.value)).group(1))
    last = latest_checkpoint(out)
    assert last is not None and 1 <= int(last.stem.split("_")[1]) <= failed_at
    assert str(last) in str(err.value)  # the message points at the checkpoint to go back to
    from safetensors.torch import load_file

    assert all(v.isfinite().all() for k, v in load_file(str(last)).items() if v.is_floating_point())


@pytest.mark.slow
def test_full_disk_while_saving_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    out = tmp_path / "run"
    train(load_config("airdet_lite0", train_overrides(tmp_path, out, 2)), progress=False)
    good = latest_checkpoint(out)
    good_bytes = good.read_bytes()
    real_fsync = os.fsync

    def full_disk(fd):  # the disk fills while the next checkpoint is flushed
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(OSError, match="No space left"):
        train(load_config("airdet_lite0", train_overrides(tmp_path, out, 4)), resume=True, progress=False)
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert latest_checkpoint(out) == good and good.read_bytes() == good_bytes
    assert not list(out.glob(".*.tmp")), "a partial temporary file was left behind"


@pytest.mark.slow
def test_really_full_disk_keeps_the_previous_checkpoint(tmp_path):
    """The same on a real, tiny tmpfs that cannot hold a second checkpoint."""
    import shutil

    work = tmp_path / "run"
    train(load_config("airdet_lite0", train_overrides(tmp_path, work, 2)), progress=False)
    size = sum(p.stat().st_size for p in work.glob("ckpt_0000002.*"))
    mnt = tmp_path / "tiny_disk"
    mnt.mkdir()
    total = sum(p.stat().st_size for p in work.rglob("*") if p.is_file())
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={total + size // 2}", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"mounting a tmpfs needs privileges this machine does not give: {r.stderr.strip()}")
    try:
        out = mnt / "run"
        shutil.copytree(work, out)
        good = latest_checkpoint(out)
        good_bytes = good.read_bytes()
        with pytest.raises(OSError) as err:
            train(load_config("airdet_lite0", train_overrides(tmp_path, out, 4)), resume=True, progress=False)
        assert err.value.errno == errno.ENOSPC
        assert latest_checkpoint(out) == good and good.read_bytes() == good_bytes
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
