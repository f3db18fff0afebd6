"""The ONNX Runtime engine: AirDet exported as two graphs, the class bank fed to the second at run time.

    export_onnx(model, "airdet_onnx/")                 # query.onnx, classes.onnx, manifest.json
    engine = OnnxRuntimeEngine(model, "airdet_onnx/")  # or Detector(..., engine="onnxruntime")
    engine.detect([image], prototypes, 0.3)

``query.onnx``: the normalised, padded query [1, 3, H, W] (H, W dynamic) -> the fusion's maps and the ROI source.
``classes.onnx``: those maps, the resized image size, the prototypes (N dynamic) and the score threshold -> boxes,
scores, labels. ``negatives.onnx``: the ROI maps, a frame's detections, the prototypes and the negatives (M
dynamic) -> each detection's best negative logit and its class's (``AirDet.score_negatives``). ``supports.onnx``: one class's K support crops (K dynamic) -> its prototype, for the torch-free
``OnnxDetector``. Here the image resizing and normalisation stay in PyTorch (``ImageTransform``), so both engines
see the same input tensors; the manifest records them for the torch-free runtime (``preprocess``).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ..checkpoint import model_fingerprint
from ..defaults import ONNX_CLASS_CHUNK, SUPPORT_CONTEXT, SUPPORT_SIZE
from ..images import atomic_write_bytes, file_sha256
from ..model.airdet import AirDet
from ..version import __version__
from ..structures import ClassPrototypes, NegativeInputs
from .graph_files import (CLASSES_FILE, FORMAT, MANIFEST_FILE, NEGATIVES_FILE, OPTIMIZATION_LEVELS, QUERY_FILE,
                          SUPPORTS_FILE, OnnxEngineError, negatives_session, no_negatives_graph, open_sessions,
                          read_manifest, run_frames, verify_files)
from .graphs import (NEGATIVES_INPUTS, NEGATIVES_OUTPUTS, ClassGraph, NegativesGraph, QueryGraph, SupportGraph,
                     class_input_names, query_output_names, roi_source_names, support_output_names)

OPSET = 17
__all__ = ["CLASSES_FILE", "FORMAT", "MANIFEST_FILE", "QUERY_FILE", "SUPPORTS_FILE", "OnnxEngineError",
           "OnnxRuntimeEngine", "export_onnx", "read_manifest"]


def code_hash() -> str:
    """SHA-256 (16 hex) of the source the graphs are traced from (``airdet/model`` and ``airdet/runtime``): an engine
    cached by an older revision of that code is re-exported, not reused."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for f in sorted([*(root / "model").rglob("*.py"), *(root / "runtime").rglob("*.py")]):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def inference_settings(model: AirDet) -> dict:
    """The model's inference settings that the export bakes into its graphs (they are not weights, so the
    fingerprint does not see them): an engine exported under other settings is refused."""
    rpn, heads = model.rpn, model.roi_heads
    return {"pre_nms_top_n": rpn.pre_nms_top_n["test"], "post_nms_top_n": rpn.post_nms_top_n["test"],
            "rpn_nms_thresh": rpn.nms_thresh, "min_box_size": rpn.min_box_size, "nms_thresh": heads.nms_thresh,
            "detections_per_image": heads.detections_per_image, "roi_pooling": model.roi_pooling,
            "pooler_size": model.pooler_size, "proposals": model.proposals,
            "part_suppression": heads.part_suppression, "cross_class_nms": heads.cross_class_nms,
            **({"fine_pre_nms_top_n": rpn.fine_pre_nms_top_n["test"]} if rpn.fine else {}),
            **({"fine_quota": rpn.fine_quota["test"]} if rpn.fine and rpn.fine_quota["test"] else {}),
            **({"fine_pooling_below": model.pyramid.fine_below} if model.pyramid is not None else {}),
            **({f"shared_{k}": v for k, v in dataclasses.asdict(model.shared).items()} if model.proposals == "shared" else {}),
            **({"agnostic_k": model.agnostic_k, "agnostic_pool_size": model.agnostic.rpn.post_nms_top_n["test"],
                "agnostic_guided": model.agnostic_guided, "agnostic_guided_proposals": model.agnostic_guided_proposals}
               if model.proposals == "agnostic" else {})}


def _export(module: torch.nn.Module, args: tuple, path: Path, input_names: list[str], output_names: list[str],
            dynamic_axes: dict) -> None:
    """Trace ``module`` into an ONNX file, written under a temporary name and renamed (a crash leaves no half file)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with warnings.catch_warnings():
            # The tracer warns about every Python int it reads from a shape; the graphs were written so that the
            # ones it freezes are constants of the model (pre_nms_top_n, the SCS pooling ratio).
            warnings.simplefilter("ignore")
            torch.onnx.export(module, args, tmp, input_names=input_names, output_names=output_names,
                              dynamic_axes=dynamic_axes, opset_version=OPSET, do_constant_folding=True, dynamo=False)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o644 & ~umask)  # mkstemp made it 0600: the graphs are read by the group, as the manifest is
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _sample_prototypes(model: AirDet, n: int, feats: tuple[Tensor, ...]) -> list[Tensor]:
    """Prototype tensors of the right shapes for tracing (values do not matter to the graph)."""
    gen = torch.Generator().manual_seed(0)
    kernels = [torch.rand(n, f.shape[1], generator=gen) for f in feats[: len(model.fusion.levels)]]
    a = model.pooler_size
    c5 = model.roi_heads.classifier.channels
    return kernels + [torch.rand(n, c5, a, a, generator=gen)]


@torch.no_grad()
def export_onnx(model: AirDet, out_dir: str | Path, sample_size: tuple[int, int] = (480, 640),
                support_crop: tuple[int, int] = (SUPPORT_SIZE, SUPPORT_CONTEXT)) -> dict:
    """Write ``query.onnx``, ``classes.onnx``, ``supports.onnx``, ``negatives.onnx`` and ``manifest.json`` for ``model`` (fp32) into
    ``out_dir``.

    Args:
        model: the model to export (its weights are baked into the graphs; its prototypes are not).
        out_dir: created if needed; files are replaced atomically.
        sample_size: (h, w) of the tracing input; the graphs accept any size.
        support_crop: (side, context) of the support crops (the config's ``model.input.support_size`` and
            ``support_context``), recorded for the torch-free runtime, which cuts the crops itself.

    Returns:
        The manifest (also written): format, model fingerprint, opset, input / output names, file sizes and SHA-256.
    """
    # The wrappers must be in eval mode: the exporter puts a module back in the mode it found it in, and a wrapper
    # built in training mode would leave the caller's model in training mode after the export.
    import importlib.util

    for module, extra in (("onnx", "onnx"), ("onnxruntime", "onnx")):  # torch's exporter needs onnx, and says only
        if importlib.util.find_spec(module) is None:                  # "Module onnx is not installed!"
            raise ImportError(f"exporting to ONNX needs the {module} package: pip install 'airdet[{extra}]'")
    model = model.eval().float()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    h, w = (int(np.ceil(s / 32) * 32) for s in sample_size)
    batch = torch.zeros(1, 3, h, w)
    qnames = query_output_names(model)
    query = QueryGraph(model).eval()
    feats = query(batch)
    level_axes = {name: {2: f"{name}_h", 3: f"{name}_w"} for name in qnames}
    _export(query, (batch,), out / QUERY_FILE, ["image"], qnames,
            {"image": {2: "height", 3: "width"}, **level_axes})
    pnames = class_input_names(model)
    protos = _sample_prototypes(model, 2, feats)
    args = (*feats, torch.tensor([float(h), float(w)]), *protos, torch.tensor(0.05))
    in_names = [*qnames, "image_size", *pnames, "score_threshold"]
    axes = {**level_axes, **{name: {0: "classes"} for name in pnames},
            "boxes": {0: "detections"}, "scores": {0: "detections"}, "labels": {0: "detections"}}
    _export(ClassGraph(model).eval(), args, out / CLASSES_FILE, in_names, ["boxes", "scores", "labels"], axes)
    s, context = support_crop
    snames = support_output_names(model)
    crops = torch.rand(2, 3, s, s, generator=torch.Generator().manual_seed(0))
    shot_boxes = torch.tensor([[s * 0.2, s * 0.25, s * 0.8, s * 0.7], [s * 0.1, s * 0.1, s * 0.6, s * 0.9]])
    _export(SupportGraph(model).eval(), (crops, shot_boxes), out / SUPPORTS_FILE, ["crops", "boxes"], snames,
            {"crops": {0: "shots"}, "boxes": {0: "shots"}, "shot_kernels": {0: "shots"}})
    rnames = roi_source_names(model)
    sources = feats[len(qnames) - len(rnames):]
    nargs = (*sources, torch.tensor([[8.0, 8.0, 200.0, 160.0], [40.0, 30.0, 120.0, 150.0], [0.0, 0.0, 60.0, 60.0]]),
             torch.tensor([0, 1, 1]), protos[-1], torch.rand(2, *protos[-1].shape[1:], generator=torch.Generator()
                                                            .manual_seed(1)),
             torch.tensor([1, -1]), torch.tensor([0.05, 0.3]))
    _export(NegativesGraph(model).eval(), nargs, out / NEGATIVES_FILE, [*rnames, *NEGATIVES_INPUTS], NEGATIVES_OUTPUTS,
            {**{name: level_axes[name] for name in rnames}, "boxes": {0: "detections"}, "labels": {0: "detections"},
             "prototypes": {0: "classes"}, "negatives": {0: "negatives"}, "negative_guards": {0: "negatives"},
             "negative_slack": {0: "negatives"}, "negative_logits": {0: "detections"},
             "class_logits": {0: "detections"}})
    t = model.transform
    manifest = {
        "format": FORMAT, "fingerprint": model_fingerprint(model), "opset": OPSET, "torch": torch.__version__,
        "airdet": __version__, "code": code_hash(), "settings": inference_settings(model),
        "query": {"file": QUERY_FILE, "inputs": ["image"], "outputs": qnames},
        "classes": {"file": CLASSES_FILE, "inputs": in_names, "outputs": ["boxes", "scores", "labels"]},
        "supports": {"file": SUPPORTS_FILE, "inputs": ["crops", "boxes"], "outputs": snames},
        "negatives": {"file": NEGATIVES_FILE, "inputs": [*rnames, *NEGATIVES_INPUTS], "outputs": NEGATIVES_OUTPUTS},
        "pre_nms_top_n": model.rpn.pre_nms_top_n["test"], "num_anchors": int(model.rpn.base_anchors.shape[0]),
        "rpn_stride": model.rpn.stride, "detections_per_image": model.roi_heads.detections_per_image,
        # what the torch-free runtime restates in numpy (airdet.runtime.preprocess), and the bank files it reads
        "preprocess": {"pixel_mean": t.mean.flatten().tolist(), "pixel_std": t.std.flatten().tolist(),
                       "channel_order": t.channel_order, "min_size_test": t.min_size_test,
                       "max_size": t.max_size, "size_divisible": t.size_divisible,
                       "support_size": s, "support_context": context,
                       # merged after the graphs (airdet.query_scales), by the runtime's own code
                       "extra_test_sizes": list(t.extra_test_sizes), "extra_test_max_box": t.extra_test_max_box,
                       "extra_test_min_box": t.extra_test_min_box,
                       "rival_factor": model.roi_heads.rival_factor, "rival_iou": model.roi_heads.rival_iou},
        "layout": {"roi": list(protos[-1].shape[1:]),
                   **{f"kernel.{lv}": [int(k.shape[1])] for lv, k in zip(model.fusion.levels, protos)}},
        "files": {f: {"bytes": (out / f).stat().st_size, "sha256": file_sha256(out / f)}
                  for f in (QUERY_FILE, CLASSES_FILE, SUPPORTS_FILE, NEGATIVES_FILE)},
    }
    atomic_write_bytes(out / MANIFEST_FILE, (json.dumps(manifest, indent=2) + "\n").encode())
    return manifest


class OnnxRuntimeEngine:
    """Runs an exported AirDet with ONNX Runtime; ``detect`` has ``AirDet.detect``'s contract.

    Args:
        model: the PyTorch model the graphs were exported from (its ``transform`` prepares the inputs, and its
            fingerprint must match the manifest's: an engine of another model would pair prototypes with weights
            that did not make them).
        onnx_dir: the folder ``export_onnx`` wrote.
        threads: intra-op threads for ONNX Runtime (default: torch's current setting).
        optimization: ONNX Runtime's graph optimisation level: "disable", "basic", "extended" or "all".
        verify: check each graph file's SHA-256 against the manifest before loading it.
        class_chunk: run the class graph for this many classes at a time (0: all at once) and merge: NMS is per
            class and each call keeps its best ``detections_per_image``, which contain the image's best, so the
            detections are the same while the memory stops growing with the class count. Per-class proposals only:
            with shared proposals the frame's pool is built from every class at once, so the graph runs once.
        fingerprint: the model's ``model_fingerprint`` when the caller has it (default: computed here).
    """

    name = "onnxruntime"
    LEVELS = OPTIMIZATION_LEVELS

    def __init__(self, model: AirDet, onnx_dir: str | Path, threads: int | None = None, optimization: str = "all",
                 verify: bool = True, class_chunk: int = ONNX_CLASS_CHUNK, fingerprint: str | None = None) -> None:
        if optimization not in self.LEVELS:
            raise ValueError(f"optimization must be one of {self.LEVELS}, got {optimization!r}")
        if class_chunk < 0:
            raise ValueError(f"class_chunk must be >= 0, got {class_chunk}")
        self.class_chunk = class_chunk if model.proposals == "per_class" else 0
        self.model = model.eval()
        self.onnx_dir = Path(onnx_dir)
        self.manifest = read_manifest(onnx_dir)
        fingerprint = fingerprint or model_fingerprint(model)
        if self.manifest["fingerprint"] != fingerprint:
            raise OnnxEngineError(f"{onnx_dir} was exported from another model (fingerprint "
                                  f"{self.manifest['fingerprint']}, this model's is {fingerprint}); re-export it")
        settings = inference_settings(model)
        if self.manifest.get("settings") != settings:
            theirs = self.manifest.get("settings") or {}
            diff = ", ".join(f"{k} {theirs.get(k)!r} vs {v!r}" for k, v in settings.items() if theirs.get(k) != v)
            raise OnnxEngineError(f"{onnx_dir} was exported with other inference settings ({diff}: the graph's vs "
                                  f"this model's); re-export it")
        if verify:
            verify_files(self.onnx_dir, self.manifest)
        sessions = open_sessions(self.onnx_dir, self.manifest, (QUERY_FILE, CLASSES_FILE),
                                 threads if threads is not None else torch.get_num_threads(), optimization)
        self.query, self.classes = sessions
        self.negatives = negatives_session(self.onnx_dir, self.manifest, threads if threads is not None else
                                           torch.get_num_threads(), optimization)
        self.query_outputs = self.manifest["query"]["outputs"]
        self.levels = [name for name in self.query_outputs if not name.startswith("roi_")]

    def run_query(self, batch: Tensor) -> dict[str, np.ndarray]:
        """[1, 3, H, W] normalised, padded -> the query graph's outputs by name."""
        outs = self.query.run(None, {"image": batch.numpy()})
        return dict(zip(self.query_outputs, outs))

    def support_backbone(self, crops: Tensor) -> dict[str, Tensor]:
        """The query graph as the support crops' backbone: normalised [M, 3, S, S] -> {level: [M, C, h, w]} for the
        fusion's levels and res4 (``AirDet.encode_supports``' ``backbone``). One crop per run: the graph's batch is 1.
        """
        runs = [self.run_query(crop[None].float().contiguous()) for crop in crops.cpu()]
        levels = dict.fromkeys([*self.levels, "res4"])
        return {lv: torch.from_numpy(np.concatenate([r[lv] for r in runs])) for lv in levels}

    @torch.no_grad()
    def detect(self, images: list[Tensor], prototypes: ClassPrototypes, score_threshold: float | None = None,
               size: tuple[int, int] | None = None, negatives: NegativeInputs | None = None) -> list[dict]:
        """Detect all N classes of ``prototypes`` in every image ([3, H, W] RGB in [0, 1]); labels index them.
        ``size``: the query's (short side, long-side cap) instead of the model's test scale (the graphs take any);
        ``negatives``: as ``AirDet.detect``'s."""
        if negatives is not None and self.negatives is None:
            raise no_negatives_graph(self.onnx_dir)
        threshold = self.model.roi_heads.score_threshold if score_threshold is None else float(score_threshold)

        def prepare(image: Tensor) -> tuple[np.ndarray, tuple[int, int], np.floating]:
            batch, sizes, scales = self.model.transform([image.cpu().float()], size)
            return batch.numpy(), (int(sizes[0][0]), int(sizes[0][1])), scales[0].numpy()

        kernels = {lv: prototypes.rpn_kernels[lv].float().cpu().numpy() for lv in self.levels}
        numpy_negatives = None if negatives is None else NegativeInputs(
            *(torch.as_tensor(x).cpu().numpy() for x in (negatives.roi, negatives.guards, negatives.slack)))
        runs = run_frames((self.query, self.classes, self.negatives),
                          {**self.manifest, "rpn_stride": self.model.rpn.stride}, images, prepare, kernels,
                          prototypes.roi.float().cpu().numpy(), threshold, self.class_chunk, numpy_negatives)
        keys = ("boxes", "scores", "labels", "negative_logits", "class_logits")
        return [{k: torch.from_numpy(np.asarray(v)) for k, v in zip(keys, run)} for run in runs]
