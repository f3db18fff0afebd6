"""The torch-free detector: ``airdet export-onnx``'s graphs run by ONNX Runtime, with numpy around them.

For a robot's computer that cannot or should not carry torch (an ARM board, a Jetson without a matching torch
build): ``pip install 'airdet[runtime]'`` (numpy, Pillow, onnxruntime) and a folder exported on another machine.

    >>> from airdet.runtime.onnx_detector import OnnxDetector    # or airdet.Detector.from_onnx(DIR)
    >>> det = OnnxDetector("airdet_onnx/")
    >>> det.add_class("helmet", ["a.jpg", "b.jpg"], [[10, 20, 110, 200], [5, 5, 90, 80]])
    >>> det.detect("frame.jpg").names

It is ``Detector``'s class-bank and detection API (``ClassRegistry``): class banks move between the two either
way (the graphs carry the model's fingerprint), and the detections are the PyTorch engine's within float rounding
(``tests/runtime/test_torch_free.py``). Nothing here imports torch.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..query_scales import QueryScales
from ..classes import ClassRegistry
from ..defaults import ONNX_CLASS_CHUNK
from ..structures import ClassPrototypes, NegativeInputs
from .graph_files import (CLASSES_FILE, QUERY_FILE, SUPPORTS_FILE, OnnxEngineError, negatives_session,
                          no_negatives_graph, open_sessions, read_manifest, run_frames, verify_files)
from .preprocess import prepare_query, prepare_supports


class OnnxDetector(ClassRegistry):
    """Few-shot detection with a run-time class bank, on ONNX Runtime alone.

    Args:
        onnx_dir: the folder ``airdet export-onnx`` wrote (format 2: with ``supports.onnx``).
        threads: ONNX Runtime's intra-op threads (default: OMP_NUM_THREADS, which ``airdet --threads`` sets, else
            one per core).
        verify: check each graph's SHA-256 against the manifest before loading it.
        optimization: ONNX Runtime's graph optimisation level ("disable", "basic", "extended", "all").

    Raises:
        OnnxEngineError: a folder that is not an export, lacks the support graph (exported by an older airdet),
            has a changed file, or that this ONNX Runtime cannot load.
    """

    engine = "onnxruntime"
    ENGINES = ("onnxruntime",)

    def __init__(self, onnx_dir: str | Path, threads: int | None = None, verify: bool = True,
                 optimization: str = "all") -> None:
        super().__init__()
        self.onnx_dir = Path(onnx_dir)
        self.manifest = read_manifest(onnx_dir)
        missing = [k for k in ("supports", "preprocess", "layout", "rpn_stride") if k not in self.manifest]
        if missing:
            raise OnnxEngineError(f"{onnx_dir} was exported by an older airdet ({self.manifest['format']}, without "
                                  f"{', '.join(missing)}), which the torch-free runtime needs; re-export it on a "
                                  f"machine with torch: airdet export-onnx --checkpoint MODEL --out {onnx_dir}")
        if verify:
            verify_files(self.onnx_dir, self.manifest, (QUERY_FILE, CLASSES_FILE, SUPPORTS_FILE))
        self.query, self.classes_graph, self.supports_graph = open_sessions(
            self.onnx_dir, self.manifest, (QUERY_FILE, CLASSES_FILE, SUPPORTS_FILE), threads, optimization)
        self.negatives_graph = negatives_session(self.onnx_dir, self.manifest, threads, optimization)
        self.fingerprint = self.manifest["fingerprint"]
        self.model_name = f"airdet ONNX export {self.onnx_dir.name} (fingerprint {self.fingerprint})"
        pre = self.manifest["preprocess"]
        self.preprocess = pre
        self.support_size, self.support_context = int(pre["support_size"]), int(pre["support_context"])
        self.query_outputs = self.manifest["query"]["outputs"]
        self.levels = [n for n in self.query_outputs if not n.startswith("roi_")]
        self.support_outputs = self.manifest["supports"]["outputs"]
        st = self.manifest["settings"]
        # per-class proposals: NMS is per class, so chunks of classes give the same detections in less memory
        self.class_chunk = ONNX_CLASS_CHUNK if st.get("proposals") == "per_class" else 0
        self.query_scales = QueryScales(int(pre["min_size_test"]), int(pre["max_size"]),
                                        tuple(int(v) for v in pre.get("extra_test_sizes", ())),
                                        float(pre.get("extra_test_max_box", 0.0)),
                                        float(st["nms_thresh"]), float(st.get("part_suppression", 0.0)),
                                        int(self.manifest["detections_per_image"]),
                                        float(pre.get("extra_test_min_box", 0.0)),
                                        # an export from before the rule: off, as it detected then
                                        float(pre.get("rival_factor", 1.0)), float(pre.get("rival_iou", 0.5)))

    @classmethod
    def from_onnx(cls, onnx_dir: str | Path, threads: int | None = None, verify: bool = True) -> OnnxDetector:
        """``Detector.from_onnx``'s spelling, so that the same code runs with torch installed or without."""
        return cls(onnx_dir, threads=threads, verify=verify)

    @classmethod
    def from_pretrained(cls, *args: object, **kwargs: object) -> OnnxDetector:
        raise ImportError("this install has no torch, so it cannot load PyTorch checkpoints: export the model on a "
                          "machine with torch (airdet export-onnx --out DIR) and use Detector.from_onnx(DIR) here, "
                          "or pip install 'airdet[torch]'")

    from_checkpoint = from_preset = from_pretrained

    def prototype_layout(self) -> dict[str, tuple[int, ...]]:
        return {k: tuple(v) for k, v in self.manifest["layout"].items()}

    def _encode(self, crops: np.ndarray, boxes: np.ndarray) -> tuple[ClassPrototypes, np.ndarray]:
        outs = dict(zip(self.support_outputs, self.supports_graph.run(
            None, {"crops": prepare_supports(crops), "boxes": np.asarray(boxes, np.float32)})))
        proto = ClassPrototypes({lv: outs[f"kernel_{lv}"] for lv in self.levels}, outs["prototypes"])
        return proto, outs["shot_kernels"]

    def _run_at(self, images: list[np.ndarray], prototypes: ClassPrototypes, score_threshold: float,
                size: tuple[int, int] | None = None, negatives: NegativeInputs | None = None
                ) -> list[tuple[np.ndarray, ...]]:
        if negatives is not None and self.negatives_graph is None:
            raise no_negatives_graph(self.onnx_dir)
        kernels = {lv: np.asarray(prototypes.rpn_kernels[lv], np.float32) for lv in self.levels}
        pre = self.preprocess if size is None else {**self.preprocess, "min_size_test": size[0], "max_size": size[1]}

        def prepare(arr: np.ndarray) -> tuple[np.ndarray, tuple[int, int], np.ndarray]:
            batch, hw, (sx, sy) = prepare_query(arr, pre)
            return batch, hw, np.asarray([sx, sy, sx, sy], np.float32)

        return run_frames((self.query, self.classes_graph, self.negatives_graph), self.manifest, images, prepare,
                          kernels, np.asarray(prototypes.roi, np.float32), score_threshold, self.class_chunk, negatives)
