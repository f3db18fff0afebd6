"""The ONNX Runtime engine against the PyTorch engine: same detections on real scenes, dynamic class count and image
size, the engine switch through the public API, banks shared by both engines, refusals."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime", reason="onnxruntime not installed: pip install 'airdet[onnx]' (make test installs it)")

from airdet import Detector  # noqa: E402
from airdet.classes.coco import coco_shots  # noqa: E402
from airdet.cli import main  # noqa: E402
from airdet.images import load_image  # noqa: E402
from airdet.pretrained import DEMO_SET  # noqa: E402
from airdet.runtime import OnnxEngineError, OnnxRuntimeEngine, export_onnx  # noqa: E402

from tests.conftest import build_tiny  # noqa: E402


def demo_shots() -> list[tuple[str, list[Path], list[list[float]]]]:
    """(name, 3 support images, their boxes) for each class of the shipped demo set."""
    return coco_shots(DEMO_SET / "supports" / "instances.json", DEMO_SET / "supports", 3)


def query_tensor(path: Path) -> torch.Tensor:
    return torch.from_numpy(load_image(path)).permute(2, 0, 1).float() / 255


def as_dict(d) -> dict:
    """A ``Detections`` as the model's detection dict (boxes, scores, labels tensors)."""
    return {"boxes": torch.as_tensor(d.boxes_xyxy), "scores": torch.as_tensor(d.scores),
            "labels": torch.as_tensor(d.labels)}


def assert_same_detections(ref: dict, got: dict, unpaired_below: float = 0.0) -> None:
    """Same detections after NMS: labels; each detection's twin within 1 px and 1e-3 in score.

    Detections are paired one to one rather than by position: two of one class whose scores differ by less than
    the engines' float noise may come out of the sort in either order (seen on one machine, not another).
    ``unpaired_below``: detections under this score may lack a twin. The shipped model makes hard choices on
    floats (which pyramid level pools a box of about 112 px, which stride-8 anchors make a class's top 500), and
    the engines' last-digit differences flip a borderline one now and then; what it changes is a low-scoring box.
    """
    unpaired = []
    free = set(range(len(got["scores"])))
    for i in range(len(ref["scores"])):
        twins = [j for j in free if got["labels"][j] == ref["labels"][i]
                 and abs(float(got["scores"][j] - ref["scores"][i])) <= 1e-3
                 and float((got["boxes"][j] - ref["boxes"][i]).abs().max()) <= 1.0]
        if not twins:
            unpaired.append(float(ref["scores"][i]))
            continue
        free.remove(min(twins, key=lambda j: float((got["boxes"][j] - ref["boxes"][i]).abs().max())))
    unpaired += [float(got["scores"][j]) for j in free]
    assert all(score < unpaired_below for score in unpaired), (
        f"detections without a twin within 1 px and 1e-3 in score: {sorted(unpaired, reverse=True)}")


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """The shipped model with the demo set's classes, and its exported engine."""
    det = Detector.from_pretrained()
    for name, images, boxes in demo_shots():
        det.add_class(name, images, boxes)
    out = tmp_path_factory.mktemp("onnx") / "lite0"
    manifest = export_onnx(det.model, out)
    assert not det.model.training  # the export leaves the caller's model in eval mode
    return det, out, manifest


@pytest.mark.slow
def test_onnx_engine_gives_the_torch_detections_on_every_demo_query(shipped):
    det, onnx_dir, _ = shipped
    engine = OnnxRuntimeEngine(det.model, onnx_dir)
    _, protos = det._bank.snapshot()
    queries = sorted((DEMO_SET / "queries").glob("*.jpg"))
    assert len(queries) == 20 and len(protos) >= 5
    total = 0
    for q in queries:
        x = query_tensor(q)
        ref = det.model.detect([x], protos, score_threshold=0.05)[0]
        assert_same_detections(ref, engine.detect([x], protos, score_threshold=0.05)[0], unpaired_below=0.15)
        total += len(ref["scores"])
    assert total > 100  # the comparison covered real detections, not empty outputs


@pytest.mark.slow
def test_class_count_is_a_run_time_input(shipped):
    """One export serves 1 class and 37 classes (traced with 2): adding classes never re-exports."""
    det, onnx_dir, _ = shipped
    engine = OnnxRuntimeEngine(det.model, onnx_dir)
    _, protos = det._bank.snapshot()
    x = query_tensor(DEMO_SET / "queries" / "00003.jpg")
    for idx in ([2], [i % len(protos) for i in range(37)]):
        p = protos.index(idx)
        # distinct classes (repeats would tie exactly, and ties may come out in either order), distinct in direction
        # too (the shared mode's class filter ranks them by cosine, which a scale does not change)
        gen = torch.Generator().manual_seed(len(idx))
        p.roi = p.roi * (1 + 0.02 * torch.arange(len(idx), dtype=torch.float32))[:, None, None, None]
        p.roi = p.roi + 0.05 * p.roi.std() * torch.randn(p.roi.shape, generator=gen)
        ref = det.model.detect([x], p, score_threshold=0.05)[0]
        got = engine.detect([x], p, score_threshold=0.05)[0]
        assert_same_detections(ref, got, unpaired_below=0.15)
        assert int(got["labels"].max()) < len(idx)
    # a threshold nothing reaches: empty outputs, not an error
    empty = engine.detect([x], protos.index([0]), score_threshold=1.0)[0]
    assert empty["boxes"].shape == (0, 4) and len(empty["scores"]) == 0


def test_exported_graphs_are_readable_by_the_group_as_the_manifest(shipped):
    import os
    import stat

    _, onnx_dir, _ = shipped
    umask = os.umask(0)
    os.umask(umask)
    for f in ("query.onnx", "classes.onnx", "supports.onnx", "manifest.json"):
        mode = stat.S_IMODE((onnx_dir / f).stat().st_mode)
        assert mode == 0o644 & ~umask, (f, oct(mode))


def test_image_size_is_dynamic(shipped):
    det, onnx_dir, _ = shipped
    engine = OnnxRuntimeEngine(det.model, onnx_dir)
    _, protos = det._bank.snapshot()
    x = query_tensor(DEMO_SET / "queries" / "00005.jpg")
    for crop in (x[:, :300, :], x[:, :, :350]):  # landscape and portrait sizes unlike the traced 480x640
        ref = det.model.detect([crop], protos, score_threshold=0.05)[0]
        assert_same_detections(ref, engine.detect([crop], protos, score_threshold=0.05)[0], unpaired_below=0.15)


@pytest.mark.slow
def test_engine_switch_through_the_api_and_banks_shared_by_both(shipped, tmp_path):
    det, onnx_dir, _ = shipped
    bank = tmp_path / "bank.safetensors"
    det.save_classes(bank)
    ort = Detector.from_pretrained(engine="onnxruntime", onnx_dir=onnx_dir)
    assert ort.engine == "onnxruntime"
    ort.load_classes(bank)  # saved by the torch detector
    frame = DEMO_SET / "queries" / "00001.jpg"
    a, b = det.detect(frame, score_threshold=0.1), ort.detect(frame, score_threshold=0.1)
    assert len(a.scores) > 0
    assert_same_detections(as_dict(a), as_dict(b), unpaired_below=0.15)
    # a class added under the onnxruntime engine, saved, loaded by a torch detector: same detections
    name, images, boxes = demo_shots()[0]
    ort.add_class("again", images, boxes)  # support crops through the query graph: the same prototypes
    ours = ort._bank.snapshot()[1].index([len(ort.classes) - 1])
    theirs = det._bank.snapshot()[1].index([0])
    assert (ours.roi - theirs.roi).abs().max() < 1e-4
    assert all((ours.rpn_kernels[k] - theirs.rpn_kernels[k]).abs().max() < 1e-4 for k in ours.rpn_kernels)
    ort.save_classes(tmp_path / "bank2.safetensors")
    torch_det = Detector.from_pretrained()
    torch_det.load_classes(tmp_path / "bank2.safetensors")
    c, d = ort.detect(frame, score_threshold=0.1), torch_det.detect(frame, score_threshold=0.1)
    assert_same_detections(as_dict(c), as_dict(d), unpaired_below=0.15)
    ort.set_engine("torch")
    assert ort.engine == "torch"
    assert_same_detections(as_dict(ort.detect(frame, score_threshold=0.1)), as_dict(d))
    with pytest.raises(ValueError, match="engine must be one of"):
        ort.set_engine("tensorrt")
    assert ort.engine == "torch"


def test_refuses_another_models_graphs_and_changed_files(shipped, tmp_path):
    det, onnx_dir, manifest = shipped
    other = build_tiny()
    with pytest.raises(OnnxEngineError, match="another model"):
        OnnxRuntimeEngine(other, onnx_dir)
    with pytest.raises(OnnxEngineError, match="airdet export-onnx"):
        OnnxRuntimeEngine(det.model, tmp_path / "nothing")
    copy = tmp_path / "copy"
    shutil.copytree(onnx_dir, copy)
    with open(copy / "classes.onnx", "r+b") as f:
        f.seek(1000)
        f.write(b"\x00\x01\x02\x03")
    with pytest.raises(OnnxEngineError, match="changed since export"):
        OnnxRuntimeEngine(det.model, copy)
    assert manifest["files"]["classes.onnx"]["bytes"] > 0
    # inference settings are baked into the graphs, and not in the fingerprint: a changed cap is refused
    before = det.model.rpn.post_nms_top_n["test"]
    det.model.rpn.post_nms_top_n["test"] = 50
    try:
        with pytest.raises(OnnxEngineError, match="post_nms_top_n 100 vs 50"):
            OnnxRuntimeEngine(det.model, onnx_dir)
    finally:
        det.model.rpn.post_nms_top_n["test"] = before


# the small-object levels: a stride-8 RPN level and the stride-16 ROI pooling level (P4) for ROIs under 48 px
FINE = ["model.rpn.fine_anchor_sizes=[12,24]", "model.head.fine_pooling_below=48"]


@pytest.mark.parametrize("preset,extra", [
    # orthogonal options share a model (each export costs ~5 s of the suite)
    ("arpn_lite0", []), ("airdet_lite0", ["model.head.roi_pooling=per_roi", "model.module_norm=group"]),
    ("airdet_lite0", ["model.proposals=shared", "model.head.part_suppression=0.8", "model.head.cross_class_nms=0.5"]),
    ("airdet_lite0", ["model.proposals=shared", "model.shared_proposals.filter_k=1",
                      "model.shared_proposals.rpn_classes=1"]),
    ("airdet_lite0", ["model.proposals=shared", "model.head.roi_pooling=per_roi",
                      "model.shared_proposals.rpn_classes=2"]),
    ("airdet_lite0", [*FINE, "model.proposals=shared"]), ("arpn_lite0", FINE),
    ("airdet_lite0", [*FINE, "model.rpn.fine_quota_test=20"]),
    ("airdet_lite0", ["model.agnostic_rpn=true", "model.proposals=agnostic"]),
    ("airdet_lite0", [*FINE, "model.agnostic_rpn=true", "model.proposals=agnostic", "model.agnostic.k=1",
                      "model.agnostic.guided_classes=1"])])
def test_other_model_variants_export_equal(preset, extra, tmp_path):
    """A-RPN (single-scale attention, mean of shots), per-ROI pooling (the ResNet presets' design), GroupNorm in
    SCS, GLR and PRE, and proposals shared by all classes (with the class filter and the ranked fusion; the graph
    is traced with 2 classes and run with 3), the small-object levels, and the part / cross-class suppression."""
    torch.manual_seed(0)
    model = build_tiny(preset, extra=extra).eval()
    if model.pyramid is not None:  # its lateral starts at zero: give P4 something of res4 to differ by
        with torch.no_grad():
            model.pyramid.lateral.weight.normal_(std=0.1)
    gen = torch.Generator().manual_seed(1)
    crops = torch.rand(3, 2, 3, 64, 64, generator=gen)
    boxes = torch.tensor([[8.0, 8.0, 56.0, 56.0]]).expand(3, 2, 4)
    with torch.no_grad():
        protos = model.encode_supports(crops, boxes)
    x = torch.rand(3, 240, 320, generator=gen)
    export_onnx(model, tmp_path / "g", sample_size=(240, 320))
    engine = OnnxRuntimeEngine(model, tmp_path / "g")
    ref = model.detect([x], protos, score_threshold=0.0)[0]
    assert len(ref["scores"]) > 0
    assert_same_detections(ref, engine.detect([x], protos, score_threshold=0.0)[0])


@pytest.mark.slow
def test_cli_export_onnx_and_detect_with_the_onnxruntime_engine(tmp_path, capsys):
    bank = tmp_path / "bank.safetensors"
    name, images, boxes = demo_shots()[1]
    args = ["classes", "add", name, "--bank", str(bank)]
    for im, b in zip(images, boxes):
        args += ["--image", str(im), "--box", ",".join(f"{v:.1f}" for v in b)]
    assert main(args) == 0
    assert main(["export-onnx", "--out", str(tmp_path / "g")]) == 0
    src = tmp_path / "frames"
    src.mkdir()
    for q in sorted((DEMO_SET / "queries").glob("*.jpg"))[:3]:
        shutil.copy(q, src / q.name)
    outs = {}
    for engine in ("torch", "onnxruntime"):
        extra = ["--onnx-dir", str(tmp_path / "g")] if engine == "onnxruntime" else []
        out = tmp_path / engine
        assert main(["detect", "--bank", str(bank), "--source", str(src), "--out", str(out), "--draw", "none",
                     "--score-threshold", "0.1", "--engine", engine, "--no-progress", *extra]) == 0
        outs[engine] = [json.loads(line) for line in (out / "detections.jsonl").read_text().splitlines()]
    assert len(outs["torch"]) == len(outs["onnxruntime"]) == 3
    def names_boxes(line: dict) -> tuple[list[str], np.ndarray]:
        return [d["name"] for d in line["detections"]], np.array([d["box"] for d in line["detections"]])

    for a, b in zip(outs["torch"], outs["onnxruntime"]):
        (na, ba), (nb, bb) = names_boxes(a), names_boxes(b)
        assert na == nb and len(na) > 0 and np.abs(ba - bb).max() <= 1.0
    # --onnx-dir alone: the torch-free detector over the same graphs, the same boxes
    assert main(["detect", "--bank", str(bank), "--source", str(src), "--out", str(tmp_path / "alone"), "--draw",
                 "none", "--score-threshold", "0.1", "--no-progress", "--onnx-dir", str(tmp_path / "g")]) == 0
    alone = [json.loads(line) for line in (tmp_path / "alone" / "detections.jsonl").read_text().splitlines()]
    for a, b in zip(outs["onnxruntime"], alone):
        (na, ba), (nb, bb) = names_boxes(a), names_boxes(b)
        assert na == nb and np.abs(ba - bb).max() <= 1.0
    # the run-time keys compose with a profile on exported graphs too (--set after it wins); the rest are refused
    capsys.readouterr()
    assert main(["detect", "--bank", str(bank), "--source", str(src), "--out", str(tmp_path / "scales"), "--draw",
                 "none", "--no-progress", "--onnx-dir", str(tmp_path / "g"), "--profile", "accurate",
                 "--set", "model.input.extra_test_sizes=[600]"]) == 0
    assert main(["detect", "--bank", str(bank), "--source", str(src), "--onnx-dir", str(tmp_path / "g"),
                 "--set", "model.rpn.nms_thresh=0.5"]) == 2
    assert "model.rpn.nms_thresh cannot change on an opened detector" in capsys.readouterr().err
    capsys.readouterr()
    assert main(["detect", "--bank", str(bank), "--source", str(src), "--engine", "torch", "--onnx-dir",
                 str(tmp_path / "g")]) != 0
    assert "--onnx-dir goes with --engine onnxruntime" in capsys.readouterr().err


def test_torch_compile_engine_is_selected_without_touching_the_model(tmp_path):
    """(Its speed and equality with eager were measured by the torch.compile experiment, docs/experiments.md:
    compiling takes minutes.)"""
    from airdet.runtime import CompiledTorchEngine

    det = Detector.from_pretrained(engine="torch-compile")
    assert det.engine == "torch-compile" and isinstance(det._engine, CompiledTorchEngine)
    assert det.fingerprint == Detector.from_pretrained().fingerprint  # same weights, same banks
    assert sorted(det.model.state_dict()) == sorted(Detector.from_pretrained().model.state_dict())
    with pytest.raises(ValueError, match="onnx_dir goes with"):
        det.set_engine("torch", onnx_dir=tmp_path)
    assert det.engine == "torch-compile"


def test_a_crafted_export_folder_is_refused_with_the_reason(shipped, tmp_path):
    from airdet.images import file_sha256
    from airdet.runtime.graph_files import OnnxEngineError, verify_files, read_manifest

    det, onnx_dir, _ = shipped

    def crafted(edit) -> Path:
        out = tmp_path / f"g{len(list(tmp_path.iterdir()))}"
        shutil.copytree(onnx_dir, out)
        manifest = json.loads((out / "manifest.json").read_text())
        edit(out, manifest)
        (out / "manifest.json").write_text(json.dumps(manifest))
        return out

    def external(out, manifest):  # a graph that names a file outside the folder as its weights, hash recomputed
        with open(out / "classes.onnx", "ab") as f:
            f.write(b"\x0a\x08location\x12\x0b/etc/passwd")
        manifest["files"]["classes.onnx"] = {"bytes": (out / "classes.onnx").stat().st_size,
                                             "sha256": file_sha256(out / "classes.onnx")}

    cases = [
        (crafted(lambda out, m: m.update(files={})), "records no size and SHA-256 of query.onnx"),
        (crafted(lambda out, m: m["files"].update({"../secret": {"bytes": 1, "sha256": "0"}})), "not a file of"),
        (crafted(external), "refers to external data"),
        (crafted(lambda out, m: m.update(num_anchors=10**9)), "num_anchors"),
    ]
    for folder, message in cases:
        with pytest.raises(OnnxEngineError, match=message):
            verify_files(folder, read_manifest(folder))
    assert verify_files(onnx_dir, read_manifest(onnx_dir)) is None  # the export itself passes
