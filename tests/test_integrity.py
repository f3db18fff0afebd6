"""Integrity of what the detector loads and accepts: tampered checkpoints, property-based bad input (hypothesis),
decompression bombs, and kill-during-write trials."""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image
from safetensors.torch import load as load_st
from safetensors.torch import save as save_st

from airdet import images as airdet_io
from airdet.api import Detector
from airdet.checkpoint import CheckpointError, config_path, load_checkpoint
from airdet.classes import ClassBankError
from airdet.images import load_image
from airdet.structures import check_box, check_score_threshold
from tests.conftest import build_tiny, tiny_config

PROJECT_ERRORS = (ClassBankError, CheckpointError, FileNotFoundError)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("integrity")
    det = Detector(build_tiny(), tiny_config())
    ckpt = det.save(tmp / "m.safetensors")
    det = Detector.from_checkpoint(ckpt)
    det.add_class("a", [np.full((60, 80, 3), 90, np.uint8)], [[5, 5, 50, 40]])
    det.add_class("b", [np.full((60, 80, 3), 200, np.uint8)] * 2, [[0, 0, 30, 30], [10, 10, 70, 55]])
    bank = tmp / "site.classes"
    det.save_classes(bank)
    return det, ckpt, bank


def copy_pair(ckpt, dst, blob=None, side=None):
    dst.write_bytes(ckpt.read_bytes() if blob is None else blob)
    config_path(dst).write_text(config_path(ckpt).read_text() if side is None else side)
    return dst


def test_changed_weights_are_refused_unless_verify_is_off(saved, tmp_path):
    det, ckpt, _ = saved
    blob = bytearray(ckpt.read_bytes())
    blob[-100] ^= 0xFF  # inside the last tensor's data: still a valid safetensors file
    path = copy_pair(ckpt, tmp_path / "m.safetensors", bytes(blob))
    with pytest.raises(CheckpointError, match="does not match the SHA-256"):
        load_checkpoint(path)
    with pytest.warns(UserWarning, match="SHA-256 mismatch ignored"):
        Detector.from_checkpoint(path, verify=False)


def test_checkpoint_configs_and_tensors_are_checked(saved, tmp_path):
    det, ckpt, _ = saved
    side = json.loads(config_path(ckpt).read_text())
    state = load_st(ckpt.read_bytes())
    name = next(k for k, v in state.items() if v.is_floating_point())

    def resave(tensors, metadata=None, **side_changes):
        blob = save_st(tensors, metadata=metadata)
        import hashlib

        new = {**side, "sha256": hashlib.sha256(blob).hexdigest(), **side_changes}
        path = tmp_path / f"c{len(list(tmp_path.glob('*.safetensors')))}.safetensors"
        return copy_pair(ckpt, path, blob, json.dumps(new))

    cases = [
        (resave(state, config={"model": 5}), "does not fit this version"),
        (resave(state, config={"model": {"backbone": {"name": "no_such_net"}}}), "config of"),
        (resave(state, config={"train": {"max_iter": -5}}), r"train.max_iter: expected a value >= 1"),
        (resave({**state, name: state[name] * float("nan")}), "non-finite weights"),
        (resave({**state, name: state[name].to(torch.int32)}), "wrong kind of dtype"),
        (resave({k: v for k, v in state.items() if k != name}), "1 missing"),
        (resave(state, format="something/2"), "not airdet-checkpoint/1"),
    ]
    for path, message in cases:
        with pytest.raises(CheckpointError, match=message):
            load_checkpoint(path)
    bad_json = copy_pair(ckpt, tmp_path / "j.safetensors", side="[1, 2]")
    with pytest.raises(CheckpointError, match="no 'config' mapping"):
        load_checkpoint(bad_json)
    # without its JSON a checkpoint loads from the embedded config; without either it is refused
    lone = tmp_path / "lone.safetensors"
    lone.write_bytes(ckpt.read_bytes())
    model, cfg = load_checkpoint(lone)
    assert cfg.model.head.nms_thresh == det.config.model.head.nms_thresh
    bare = tmp_path / "bare.safetensors"
    bare.write_bytes(save_st(state))
    with pytest.raises(CheckpointError, match="no embedded airdet config"):
        load_checkpoint(bare)


def test_decompression_bombs_are_refused_from_the_header(tmp_path, monkeypatch):
    before = Image.MAX_IMAGE_PIXELS
    monkeypatch.setattr(airdet_io, "MAX_PIXELS", 10_000)
    Image.new("L", (200, 100)).save(tmp_path / "big.png")
    with pytest.raises(ValueError, match="200x100 = 0 megapixels, over the limit"):
        load_image(tmp_path / "big.png")
    with pytest.raises(ValueError, match="over the limit"):
        load_image(Image.new("RGB", (200, 100)))
    assert Image.MAX_IMAGE_PIXELS == before  # Pillow's global limit is never touched
    with pytest.raises(ValueError, match="over the limit"):  # arrays too: the detector would copy and resize it
        load_image(np.zeros((200, 100, 3), np.uint8))
    assert load_image(np.zeros((100, 100, 3), np.uint8)).shape == (100, 100, 3)


# --- property-based: the only exceptions that escape are the project's own or ValueError/TypeError -----------------

finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6))


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.lists(finite_or_not, max_size=6), st.text(max_size=8), st.none(), finite_or_not),
       st.integers(1, 500), st.integers(1, 500))
def test_check_box_accepts_valid_boxes_and_rejects_the_rest_with_valueerror(box, h, w):
    try:
        b = check_box(box, h, w, "support 0")
    except ValueError as e:
        assert "support 0" in str(e)
        return
    assert b.shape == (4,) and b[0] < b[2] <= w and b[1] < b[3] <= h and b.min() >= 0


@settings(max_examples=300, deadline=None)
@given(st.one_of(finite_or_not, st.text(max_size=5), st.none(), st.lists(st.integers(), max_size=2)))
def test_score_threshold_is_a_number_in_0_1_or_a_valueerror(t):
    try:
        v = check_score_threshold(t)
    except ValueError as e:
        assert "score_threshold" in str(e)
        return
    assert 0.0 <= v <= 1.0


image_dtypes = st.sampled_from([np.uint8, np.uint16, ">u2", np.int16, np.int32, np.int64, np.float32, np.float64,
                                np.bool_, np.complex64, np.uint32])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hnp.arrays(image_dtypes, hnp.array_shapes(min_dims=1, max_dims=4, min_side=0, max_side=6)), st.booleans())
def test_any_array_becomes_an_rgb_image_or_a_clear_error(arr, transpose):
    if transpose and arr.ndim >= 2:
        arr = arr.swapaxes(0, 1)  # non-contiguous views too
    try:
        out = load_image(arr, what="query image 0")
    except (ValueError, TypeError) as e:
        assert "query image 0" in str(e)
        return
    assert out.dtype == np.uint8 and out.ndim == 3 and out.shape[2] == 3 and out.flags.c_contiguous


def mutations(data: bytes):
    return st.one_of(
        st.binary(max_size=400),  # random bytes
        st.tuples(st.integers(0, len(data) - 1), st.integers(1, 255)).map(
            lambda t: data[: t[0]] + bytes([data[t[0]] ^ t[1]]) + data[t[0] + 1:]),  # one byte flipped
        st.integers(0, len(data) - 1).map(lambda n: data[:n]),  # truncated
        st.tuples(st.integers(0, len(data)), st.binary(min_size=1, max_size=16)).map(
            lambda t: data[: t[0]] + t[1] + data[t[0]:]),  # bytes inserted
    )


@pytest.mark.slow
def test_mutated_bank_files_are_refused_and_leave_the_bank_unchanged(saved, tmp_path_factory):
    det, _, bank = saved
    data = bank.read_bytes()
    det.load_classes(bank)
    before = det.classes
    seen = {"ok": 0, "refused": 0}

    @settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(mutations(data))
    def check(blob):
        path = tmp_path_factory.mktemp("m") / "x.classes"
        path.write_bytes(blob)
        try:
            det.load_classes(path)
        except PROJECT_ERRORS:
            seen["refused"] += 1
            assert det.classes == before
            return
        # a mutation that kept the file valid (e.g. inside a JPEG's entropy data): it must still be consistent
        seen["ok"] += 1
        assert len(det.classes) == len(set(det.classes))
        det.load_classes(bank)

    check()
    assert seen["refused"] > 0


@pytest.mark.slow
def test_mutated_checkpoints_raise_only_checkpoint_errors(saved, tmp_path_factory):
    _, ckpt, _ = saved
    data = ckpt.read_bytes()

    @settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(mutations(data))
    def check(blob):
        path = tmp_path_factory.mktemp("c") / "m.safetensors"
        copy_pair(ckpt, path, blob)
        if blob == data:
            return
        with pytest.raises(PROJECT_ERRORS):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                load_checkpoint(path)

    check()


# --- kill -9 during writes ----------------------------------------------------------------------------------------

WRITER = """
import sys
from pathlib import Path
from airdet.images import atomic_write_bytes
target, a, b = Path(sys.argv[1]), Path(sys.argv[2]).read_bytes(), Path(sys.argv[3]).read_bytes()
print("ready", flush=True)
i = 0
while True:
    atomic_write_bytes(target, a if i % 2 else b)
    i += 1
"""


@pytest.mark.slow
def test_kill_9_during_bank_writes_never_leaves_a_corrupt_bank_and_leftovers_are_swept(saved, tmp_path):
    det, _, bank = saved
    det.load_classes(bank)
    a = tmp_path / "a.bin"
    a.write_bytes(bank.read_bytes())
    det.remove_class("b")
    b = tmp_path / "b.bin"
    det.save_classes(b)
    det.load_classes(bank)
    target = tmp_path / "site.classes"
    target.write_bytes(a.read_bytes())
    rng = random.Random(0)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    corrupt = 0
    for _ in range(100):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(target), str(a), str(b)], stdout=subprocess.PIPE,
                                env=env)
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(rng.uniform(0.0, 0.05))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        content = target.read_bytes()
        corrupt += content not in (a.read_bytes(), b.read_bytes())
        det.load_classes(target)  # always loads: the old or the new file
    assert corrupt == 0
    left = list(tmp_path.glob(".site.classes.*.tmp"))
    det.save_classes(target)  # the next successful write sweeps what killed writers left
    assert not list(tmp_path.glob(".site.classes.*.tmp")), f"{len(left)} leftovers before the sweep"


CKPT_WRITER = """
import sys, torch
from pathlib import Path
from airdet.training.state import save_training_state
model = torch.nn.Linear(256, 256)
opt = torch.optim.SGD(model.parameters(), lr=0.1, momentum=0.9)
model(torch.ones(1, 256)).sum().backward(); opt.step()
print("ready", flush=True)
i = int(sys.argv[2])
while True:
    i += 1
    save_training_state(Path(sys.argv[1]), i, model, opt, None, {"k": 1}, sampler_position=i, keep_last=2)
"""


@pytest.mark.slow
def test_kill_9_during_training_checkpoints_always_leaves_a_loadable_latest(tmp_path):
    from airdet.training.state import latest_checkpoint, load_training_state, save_training_state

    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    rng = random.Random(1)
    model = torch.nn.Linear(256, 256)
    opt = torch.optim.SGD(model.parameters(), lr=0.1, momentum=0.9)
    save_training_state(tmp_path, 0, model, opt, None, {"k": 1}, sampler_position=0)
    start = 0
    for _ in range(6):
        proc = subprocess.Popen([sys.executable, "-c", CKPT_WRITER, str(tmp_path), str(start)],
                                stdout=subprocess.PIPE, env=env)
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(rng.uniform(0.0, 0.3))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        latest = latest_checkpoint(tmp_path)
        assert latest is not None, "the pointer names a checkpoint that is not there"
        meta = load_training_state(latest, model, opt, None, {"k": 1})  # raises on a torn or corrupt checkpoint
        assert meta["iteration"] >= start  # never an older state than the one the writer started from
        start = meta["iteration"]
    save_training_state(tmp_path, start + 1, model, opt, None, {"k": 1}, sampler_position=0)
    assert not list(tmp_path.glob(".*.tmp"))
