"""The torch-free runtime (``OnnxDetector``) against the PyTorch detector: numpy preprocessing equals
``ImageTransform``, the support graph takes any number of shots, the detections and class banks are the same either
way, old exports are refused by name, and the runtime runs in a venv that has no torch (``make runtime-venv``;
CI builds it)."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime", reason="onnxruntime not installed: pip install 'airdet[onnx]' (make test installs it)")

from airdet import Detector  # noqa: E402
from airdet.model.transform import ImageTransform  # noqa: E402
from airdet.pretrained import DEMO_SET  # noqa: E402
from airdet.runtime import OnnxEngineError, export_onnx  # noqa: E402
from airdet.runtime.onnx_detector import OnnxDetector  # noqa: E402
from airdet.runtime.preprocess import prepare_query  # noqa: E402

from tests.runtime.test_onnx_engine import as_dict, assert_same_detections, demo_shots  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
QUERIES = sorted((DEMO_SET / "queries").glob("*.jpg"))


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """The shipped model (torch) and the torch-free detector over its export, the demo classes in both."""
    det = Detector.from_pretrained()
    out = tmp_path_factory.mktemp("rt") / "lite0"
    export_onnx(det.model, out, support_crop=(det.support_size, det.support_context))
    rt = OnnxDetector(out, threads=1)
    for name, images, boxes in demo_shots()[:5]:
        det.add_class(name, images, boxes)
        rt.add_class(name, images, boxes)
    return det, rt, out


@pytest.mark.parametrize("size", [(37, 53), (480, 640), (1000, 300), (17, 900)])
@pytest.mark.parametrize("order", ["rgb", "bgr"])
def test_numpy_preprocessing_is_the_image_transform(size, order):
    rng = np.random.default_rng(size[0])
    image = rng.integers(0, 256, (*size, 3), dtype=np.uint8)
    settings = {"pixel_mean": [0.485, 0.456, 0.406], "pixel_std": [0.229, 0.224, 0.225], "channel_order": order,
                "min_size_test": 480, "max_size": 800, "size_divisible": 32}
    t = ImageTransform(settings["pixel_mean"], settings["pixel_std"], (480,), 480, 800, 32, order).eval()
    ref, sizes, scales = t([torch.from_numpy(image).permute(2, 0, 1).float() / 255])
    batch, hw, (sx, sy) = prepare_query(image, settings)
    assert batch.shape == tuple(ref.shape) and hw == tuple(int(v) for v in sizes[0])
    assert np.abs(batch - ref.numpy()).max() < 1e-4
    assert np.allclose([sx, sy], scales[0, :2].numpy())


def test_the_support_graph_encodes_any_number_of_shots_as_torch_does(pair):
    det, rt, _ = pair
    rng = np.random.default_rng(0)
    for k in (1, 2, 5, 10):  # traced with 2
        crops = rng.integers(0, 256, (k, det.support_size, det.support_size, 3), dtype=np.uint8)
        boxes = np.tile(np.array([[40, 60, 250, 280]], np.float32), (k, 1)) + rng.uniform(-20, 20, (k, 4)).astype(
            np.float32)
        ref, ref_kernels = det._encode(crops, boxes)
        got, got_kernels = rt._encode(crops, boxes)
        assert np.abs(got.roi - ref.roi.numpy()).max() < 1e-4
        for lv, v in ref.rpn_kernels.items():
            assert got.rpn_kernels[lv].shape == tuple(v.shape) == (1, v.shape[1])
            assert np.abs(got.rpn_kernels[lv] - v.numpy()).max() < 1e-4
        assert got_kernels.shape == ref_kernels.shape == (k, ref_kernels.shape[1])


@pytest.mark.slow
def test_the_torch_free_detector_gives_the_torch_detections(pair):
    det, rt, _ = pair
    total = 0
    for q in QUERIES[:8]:
        ref, got = det.detect(q, 0.05), rt.detect(q, 0.05)
        assert ref.class_names == got.class_names == det.classes
        assert_same_detections(as_dict(ref), as_dict(got), unpaired_below=0.15)
        total += len(ref)
    assert total > 40
    assert len(rt.detect_batch([])) == 0
    with pytest.raises(ValueError, match="score_threshold"):
        rt.detect(QUERIES[0], 1.5)


def test_class_banks_move_between_the_runtime_and_torch(pair, tmp_path):
    det, rt, _ = pair
    rt.save_classes(tmp_path / "rt.classes")
    det2 = Detector(det.model, det.config)
    det2.load_classes(tmp_path / "rt.classes")
    assert det2.classes == rt.classes
    for a, b in zip(det2.class_entries(), rt.class_entries()):
        assert torch.equal(a.prototype.roi, torch.from_numpy(b.prototype.roi))
        # the file keeps the crops as JPEG
        assert np.abs(a.supports.crops.astype(int) - b.supports.crops).mean() < 2
    det.save_classes(tmp_path / "torch.classes")
    rt2 = OnnxDetector(rt.onnx_dir, threads=1, verify=False)
    rt2.load_classes(tmp_path / "torch.classes")
    assert rt2.classes == det.classes
    for a, b in zip(det.class_entries(), rt2.class_entries()):
        assert isinstance(b.prototype.roi, np.ndarray)
        assert np.array_equal(a.prototype.roi.numpy(), b.prototype.roi)


@pytest.mark.slow
def test_negatives_are_scored_alike_in_torch_and_the_torch_free_runtime(pair):
    det, rt, out = pair
    q = QUERIES[3]
    d = det.detect(q, 0.3)
    name, box = d.names[1], d.boxes_xyxy[1].tolist()
    snapshot_det, snapshot_rt = det.class_entries(), rt.class_entries()
    plain = rt.detect(q, 0.3)
    try:
        det.add_negatives(name, [q], [box])
        rt.add_negatives(name, [q], [box])
        a, b = det.detection_set(), rt.detection_set()
        assert np.abs(a.offsets - b.offsets).max() < 1e-3  # measured the same way on the same box
        from airdet.classes.negatives import negative_inputs
        from airdet.images import load_image

        image = load_image(q)
        ref = det._run_at([image], a.prototypes, 0.05, None, negative_inputs(a))[0]
        got = rt._run_at([image], b.prototypes, 0.05, None, negative_inputs(b))[0]
        assert len(ref) == len(got) == 5 and len(ref[0]) == len(got[0]) > 5
        guarded = np.isfinite(ref[3])  # the negative guards one class: -inf on the others' detections
        assert np.array_equal(guarded, np.isfinite(got[3])) and guarded.any() and not guarded.all()
        assert np.array_equal(guarded, ref[2] == det.classes.index(name))
        assert np.abs(ref[3][guarded] - got[3][guarded]).max() < 1e-3
        assert np.abs(ref[4] - got[4]).max() < 1e-3  # the classes' own logits on their boxes
        assert [n for n in det.detect(q, 0.3).names] == [n for n in rt.detect(q, 0.3).names]
        # an export from before negatives.onnx detects, and refuses negatives with what to do
        old = out.parent / "no_negatives"
        shutil.copytree(out, old)
        manifest = json.loads((old / "manifest.json").read_text())
        del manifest["files"]["negatives.onnx"]
        (old / "negatives.onnx").unlink()
        (old / "manifest.json").write_text(json.dumps(manifest))
        old_rt = OnnxDetector(old, threads=1)
        old_rt.replace_classes(snapshot_rt)
        assert old_rt.detect(q, 0.3).names == plain.names
        old_rt.replace_classes(rt.class_entries())
        with pytest.raises(OnnxEngineError, match="no negatives.onnx .* re-export it"):
            old_rt.detect(q, 0.3)
    finally:
        det.replace_classes(snapshot_det)
        rt.replace_classes(snapshot_rt)


def test_appending_shots_in_the_runtime_equals_registering_them_at_once(pair):
    _, rt, _ = pair
    name, images, boxes = demo_shots()[0]
    other = OnnxDetector(rt.onnx_dir, threads=1, verify=False)
    other.add_class("c", images[:1], boxes[:1])
    assert other.add_shots("c", images[1:], boxes[1:]) == 3
    once = OnnxDetector(rt.onnx_dir, threads=1, verify=False)
    once.add_class("c", images, boxes)
    a, b = other.class_entries()[0].prototype, once.class_entries()[0].prototype
    assert np.abs(a.roi - b.roi).max() < 1e-5
    assert other.add_shots("c", images[:2], boxes[:2], max_shots=3) == 3  # full: two old shots dropped


def test_an_export_without_the_support_graph_is_refused_with_what_to_do(pair, tmp_path):
    _, _, out = pair
    old = tmp_path / "old"
    shutil.copytree(out, old)
    manifest = json.loads((old / "manifest.json").read_text())
    for key in ("supports", "preprocess", "layout", "rpn_stride"):
        manifest.pop(key)
    manifest["format"] = "airdet-onnx/1"
    (old / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(OnnxEngineError, match="older airdet .*re-export it on a machine with torch"):
        OnnxDetector(old)
    with pytest.raises(OnnxEngineError, match="no manifest.json"):
        OnnxDetector(tmp_path / "nothing")


def runtime_python() -> Path | None:
    """The interpreter of a venv with airdet[runtime] and no torch: AIRDET_RUNTIME_PYTHON, or the one
    ``make runtime-venv`` builds (CI does, before the tests)."""
    path = Path(os.environ.get("AIRDET_RUNTIME_PYTHON", ROOT / ".venv-runtime" / "bin" / "python"))
    return path if path.is_file() else None


RUNTIME_SCRIPT = """
import importlib.util, json, sys
assert importlib.util.find_spec("torch") is None, "torch is installed in the runtime venv"
from airdet import Detector
det = Detector.from_onnx(sys.argv[1], threads=1)
det.load_classes(sys.argv[2])
out = []
for q in sys.argv[3:]:
    d = det.detect(q, 0.05)
    out.append({"boxes": d.boxes_xyxy.tolist(), "scores": d.scores.tolist(), "labels": d.labels.tolist()})
assert "torch" not in sys.modules
print(json.dumps({"type": type(det).__name__, "classes": det.classes, "detections": out}))
"""


@pytest.mark.slow
def test_the_runtime_runs_without_torch_and_gives_the_torch_detections(pair, tmp_path):
    python = runtime_python()
    if python is None:
        pytest.skip("no torch-free venv: `make runtime-venv` builds .venv-runtime (CI does)")
    det, _, out = pair
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": ""}
    bin_dir = python.parent
    # the CLI: register a class from boxes, then detect a folder, all on ONNX Runtime
    name, images, boxes = demo_shots()[1]
    bank = tmp_path / "site.classes"
    cmd = [str(bin_dir / "airdet"), "classes", "add", name, "--bank", str(bank), "--onnx-dir", str(out)]
    for im, b in zip(images, boxes):
        cmd += ["--image", str(im), "--box", ",".join(str(v) for v in b)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    folder = tmp_path / "frames"
    folder.mkdir()
    for q in QUERIES[:3]:
        shutil.copy(q, folder / q.name)
    r = subprocess.run([str(bin_dir / "airdet"), "--threads", "1", "detect", "--bank", str(bank), "--source",
                        str(folder), "--onnx-dir", str(out), "--out", str(tmp_path / "det"), "--no-progress"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in (tmp_path / "det" / "detections.jsonl").read_text().splitlines()]
    assert len(lines) == 3
    # the API: the torch venv's bank in the runtime, the same detections as the torch detector
    det.save_classes(tmp_path / "torch.classes")
    r = subprocess.run([str(python), "-c", RUNTIME_SCRIPT, str(out), str(tmp_path / "torch.classes"),
                        *map(str, QUERIES[:3])], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["type"] == "OnnxDetector" and got["classes"] == det.classes
    for q, d in zip(QUERIES[:3], got["detections"]):
        ref = det.detect(q, 0.05)
        assert_same_detections(as_dict(ref), {k: torch.tensor(v) for k, v in d.items()}, unpaired_below=0.15)
    # and the bank the runtime's CLI wrote loads in torch
    det2 = Detector(det.model, det.config)
    det2.load_classes(bank)
    assert det2.classes == [name]
    assert sys.executable != str(python)


@pytest.mark.slow
def test_the_runtime_merges_query_scales_as_torch_does_and_an_export_records_them(pair, tmp_path):
    det, rt, out = pair
    for d in (det, rt):
        d.set_query_scales([720], 96)
    try:
        for q in QUERIES[:2]:
            assert_same_detections(as_dict(det.detect(q, 0.05)), as_dict(rt.detect(q, 0.05)), unpaired_below=0.15)
    finally:
        for d in (det, rt):
            d.set_query_scales()
    # the scales are an export's setting too: a model whose config has them writes them, the runtime reads them
    from tests.conftest import build_tiny

    tiny = build_tiny(extra=["model.input.extra_test_sizes=[192]", "model.input.extra_test_max_box=40",
                             "model.input.extra_test_min_box=8"]).eval()
    export_onnx(tiny, tmp_path / "tiny", sample_size=(128, 160), support_crop=(64, 16))
    qs = OnnxDetector(tmp_path / "tiny", threads=1).query_scales
    assert (qs.min_size, qs.max_size, qs.extra, qs.max_box, qs.min_box) == (128, 192, (192,), 40.0, 8.0)
    pre = json.loads((out / "manifest.json").read_text())["preprocess"]  # the shipped model's: its near pass
    assert (pre["extra_test_sizes"], pre["extra_test_min_box"]) == ([288], 192.0)
