"""An exported engine folder as files: its manifest, the integrity of its graphs, and ONNX Runtime sessions on them.

Torch-free: the PyTorch-backed ``OnnxRuntimeEngine`` and the torch-free ``OnnxDetector`` both open their graphs here.

A folder holds ``query.onnx`` (the query image's class-independent maps), ``classes.onnx`` (those maps and the class
bank's prototypes -> detections), ``supports.onnx`` (a class's support crops -> its prototype; since format 2),
``negatives.onnx`` (the negatives scored on a frame's detections; since 2026-12-22, optional: a folder without it
detects with no negative) and ``manifest.json`` (format, the model's fingerprint, the graphs' inputs and outputs, their SHA-256, and what the
torch-free runtime needs to prepare inputs: the query resizing, normalisation and support cropping).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..images import file_sha256

FORMAT = "airdet-onnx/2"
READABLE_FORMATS = ("airdet-onnx/1", FORMAT)  # format 1: no supports.onnx and no preprocessing record
QUERY_FILE, CLASSES_FILE, SUPPORTS_FILE, MANIFEST_FILE = "query.onnx", "classes.onnx", "supports.onnx", "manifest.json"
NEGATIVES_FILE = "negatives.onnx"
OPTIMIZATION_LEVELS = ("disable", "basic", "extended", "all")
# A graph file's largest size (protobuf's own limit) and the protobuf bytes of an external-data reference (the
# "location" key of a TensorProto's external_data): an export is self-contained, and a crafted graph must not make
# ONNX Runtime read a file outside the folder as weights.
MAX_GRAPH_BYTES = 2**31 - 1
EXTERNAL_DATA_KEY = b"\x0a\x08location"
# The manifest's numbers the runtime computes with, and their bounds.
MANIFEST_NUMBERS = {"num_anchors": (1, 64), "pre_nms_top_n": (1, 100_000), "detections_per_image": (1, 10_000),
                    "rpn_stride": (1, 256)}


class OnnxEngineError(RuntimeError):
    """An exported engine that is missing, damaged, or made from another model."""


def read_manifest(onnx_dir: str | Path) -> dict:
    """The manifest of an exported engine; OnnxEngineError naming what is wrong if the folder is not one."""
    path = Path(onnx_dir) / MANIFEST_FILE
    if not path.is_file():
        raise OnnxEngineError(f"{onnx_dir}: no {MANIFEST_FILE}; write the engine with "
                              f"`airdet export-onnx --checkpoint MODEL --out {onnx_dir}`")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise OnnxEngineError(f"{path}: unreadable manifest ({e})") from e
    if manifest.get("format") not in READABLE_FORMATS:
        raise OnnxEngineError(f"{path}: format {manifest.get('format')!r}, expected one of {READABLE_FORMATS}")
    for key, (lo, hi) in MANIFEST_NUMBERS.items():
        v = manifest.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi):
            raise OnnxEngineError(f"{path}: {key} {v!r}, expected a whole number in [{lo}, {hi}]; re-export the engine")
    return manifest


def verify_files(onnx_dir: str | Path, manifest: dict, required: tuple[str, ...] = (QUERY_FILE, CLASSES_FILE)
                 ) -> None:
    """Check the graphs against the manifest: every file the runtime opens (``required``) listed with its size and
    SHA-256, each listed file of that size (at most ``MAX_GRAPH_BYTES``) and hash, none referring to external data.

    Raises:
        OnnxEngineError: naming the first file that is unlisted, missing, changed or not self-contained.
    """
    files = manifest.get("files")
    if not isinstance(files, dict):
        raise OnnxEngineError(f"{onnx_dir}: the manifest lists no files; re-export the engine")
    for name in required:
        rec = files.get(name)
        if not isinstance(rec, dict) or not isinstance(rec.get("sha256"), str) or not isinstance(rec.get("bytes"), int):
            raise OnnxEngineError(f"{onnx_dir}: the manifest records no size and SHA-256 of {name}, which the runtime "
                                  "opens; re-export the engine")
    for name, rec in files.items():
        path = Path(onnx_dir) / name
        if Path(name).name != name or not path.is_file():
            raise OnnxEngineError(f"{path}: missing, or not a file of the folder; re-export the engine")
        size = path.stat().st_size
        if not isinstance(rec, dict) or size != rec.get("bytes") or size > MAX_GRAPH_BYTES:
            want = rec.get("bytes") if isinstance(rec, dict) else None
            raise OnnxEngineError(f"{path}: {size} bytes, not the manifest's {want} (or over {MAX_GRAPH_BYTES}); "
                                  "re-export the engine")
        if file_sha256(path) != rec.get("sha256"):
            raise OnnxEngineError(f"{path}: changed since export (SHA-256 differs from the manifest); re-export the "
                                  "engine")
        if name.endswith(".onnx") and EXTERNAL_DATA_KEY in path.read_bytes():
            raise OnnxEngineError(f"{path} refers to external data; the runtime takes self-contained graphs only "
                                  "(as airdet export-onnx writes them)")


def default_threads() -> int:
    """ONNX Runtime's intra-op threads when none are given: OMP_NUM_THREADS (``airdet --threads`` sets it), else
    0 (ONNX Runtime's own choice, one per core)."""
    try:
        return max(int(os.environ.get("OMP_NUM_THREADS", "0")), 0)
    except ValueError:
        return 0


def open_sessions(onnx_dir: str | Path, manifest: dict, files: tuple[str, ...], threads: int | None = None,
                  optimization: str = "all") -> list[Any]:
    """ONNX Runtime CPU sessions on ``files`` of an engine folder, in order.

    Raises:
        OnnxEngineError: onnxruntime is not installed, or a graph it cannot load (naming the file and, for an int8
            graph, that re-exporting without --int8 helps).
        ValueError: an unknown optimisation level.
    """
    try:
        import onnxruntime as ort
    except ImportError as e:
        raise OnnxEngineError("the onnxruntime engine needs the onnxruntime package: pip install 'airdet[runtime]'"
                              ) from e
    if optimization not in OPTIMIZATION_LEVELS:
        raise ValueError(f"optimization must be one of {OPTIMIZATION_LEVELS}, got {optimization!r}")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = default_threads() if threads is None else threads
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = {
        "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL, "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED, "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    }[optimization]
    sessions = []
    for name in files:
        try:
            sessions.append(ort.InferenceSession(str(Path(onnx_dir) / name), opts, providers=["CPUExecutionProvider"]))
        except Exception as e:  # onnxruntime raises its own classes (NotImplemented, Fail, InvalidGraph)
            what = manifest.get("quantized", {}).get(name.split(".")[0])
            hint = (f"its {what} graph needs kernels this ONNX Runtime build lacks: re-export without --int8"
                    if what else "re-export it with this version of airdet")
            raise OnnxEngineError(f"{Path(onnx_dir) / name}: ONNX Runtime {ort.__version__} cannot load it "
                                  f"({type(e).__name__}: {str(e).splitlines()[0][:200]}); {hint}") from e
    return sessions


def check_query_size(manifest: dict, height: int, width: int, stride: int) -> None:
    """The class graph takes the top ``pre_nms_top_n`` anchors of each branch: the res4 map must have that many."""
    anchors = (height // stride) * (width // stride) * manifest["num_anchors"]
    if anchors < manifest["pre_nms_top_n"]:
        raise ValueError(f"query resized to {height}x{width} has {anchors} anchors, fewer than the exported "
                         f"pre_nms_top_n {manifest['pre_nms_top_n']}: use a larger image")


def run_class_graph(session: Any, maps: dict[str, Any], image_size: tuple[int, int], kernels: dict[str, Any],
                    prototypes: Any, score_threshold: float, detections_per_image: int, class_chunk: int = 0
                    ) -> list[Any]:
    """The class graph on one image's query maps and N classes: [boxes [D, 4] resized pixels, scores [D], labels [D]
    int64], by score.

    Args:
        session: the ``classes.onnx`` session.
        maps: the query graph's outputs by name.
        image_size: the resized (h, w) before padding.
        kernels: level -> [N, C_level] float32; prototypes: [N, C5, a, a] float32.
        class_chunk: run this many classes at a time (0: all at once) and keep the best ``detections_per_image``
            of the merge: the same detections for per-class proposals (NMS is per class), never for shared ones.
    """
    import numpy as np

    feeds = dict(maps)
    accepted = {i.name for i in session.get_inputs()}
    feeds["image_size"] = np.asarray(image_size, dtype=np.float32)
    feeds["score_threshold"] = np.asarray(score_threshold, dtype=np.float32)
    n = len(prototypes)
    step = class_chunk or n
    parts = []
    for s in range(0, n, step):
        for lv, k in kernels.items():
            feeds[f"kernel_{lv}"] = k[s: s + step]
        feeds["prototypes"] = prototypes[s: s + step]
        # only the graph's own inputs: the agnostic mode's class graph reads no RPN kernel (the exporter drops them)
        boxes, scores, labels = session.run(None, {k: v for k, v in feeds.items() if k in accepted})
        parts.append((boxes, scores, labels.astype(np.int64) + s))
    if len(parts) == 1:
        return list(parts[0])
    boxes, scores, labels = (np.concatenate(x) for x in zip(*parts))
    top = np.argsort(-scores, kind="stable")[:detections_per_image]
    return [boxes[top], scores[top], labels[top]]


def negatives_session(onnx_dir: str | Path, manifest: dict, threads: int | None, optimization: str) -> Any:
    """The ``negatives.onnx`` session of an export that has one (``verify_files`` checked it with the rest), else
    None: such a folder detects, and refuses negatives with ``no_negatives_graph``."""
    if NEGATIVES_FILE not in (manifest.get("files") or {}):
        return None
    return open_sessions(onnx_dir, manifest, (NEGATIVES_FILE,), threads, optimization)[0]


def no_negatives_graph(onnx_dir: str | Path) -> OnnxEngineError:
    return OnnxEngineError(f"{onnx_dir} has no {NEGATIVES_FILE} (exported before negatives were scored on the "
                           "detections): re-export it to detect with negatives (airdet export-onnx --checkpoint MODEL "
                           f"--out {onnx_dir})")


def run_frames(sessions: tuple[Any, ...], manifest: dict, frames: list[Any], prepare: Any, kernels: dict[str, Any],
               prototypes: Any, score_threshold: float, class_chunk: int = 0, negatives: Any = None
               ) -> list[tuple[Any, ...]]:
    """The ONNX frame loop, the same for the PyTorch-side engine and the torch-free detector: each frame through
    ``prepare``, the query graph and the class graph (``run_class_graph``), and with ``negatives`` the negatives
    graph on its detections.

    Args:
        sessions: the (query, classes) sessions, and the negatives session where ``negatives`` is given.
        manifest: the export's manifest (its query outputs, stride and detection cap).
        frames: the images, in whatever ``prepare`` takes.
        prepare: frame -> (the query graph's [1, 3, H', W'] float32 input, the resized (h, w) before padding, what
            the resized boxes are divided by to come back to the frame's pixels: a scalar or [4] XYXY factors).
        kernels, prototypes, score_threshold, class_chunk: as ``run_class_graph``.
        negatives: a ``NegativeInputs`` of numpy arrays (guards indexing the prototypes' classes), or None.

    Returns:
        Per frame (boxes [D, 4] XYXY in its pixels, scores [D], labels [D] int64), by score; with negatives also
        (negative_logits [D], class_logits [D]) (``AirDet.score_negatives``).
    """
    import numpy as np

    query, classes = sessions[:2]
    outputs = manifest["query"]["outputs"]
    out = []
    for frame in frames:
        batch, (h, w), divisor = prepare(frame)
        check_query_size(manifest, h, w, manifest["rpn_stride"])
        maps = dict(zip(outputs, query.run(None, {"image": batch})))
        boxes, scores, labels = run_class_graph(classes, maps, (h, w), kernels, prototypes, float(score_threshold),
                                                manifest["detections_per_image"], class_chunk)
        if negatives is None:
            out.append((boxes / divisor, scores, labels))
            continue
        if not len(boxes):  # nothing to score (and no empty axis to feed the graph)
            out.append((boxes / divisor, scores, labels, np.zeros(0, np.float32), np.zeros(0, np.float32)))
            continue
        graph = sessions[2]
        feeds = {name: maps[name] for name in outputs if name.startswith("roi_")}
        feeds.update(boxes=np.asarray(boxes, np.float32), labels=np.asarray(labels, np.int64),
                     prototypes=np.asarray(prototypes, np.float32), negatives=np.asarray(negatives.roi, np.float32),
                     negative_guards=np.asarray(negatives.guards, np.int64),
                     negative_slack=np.asarray(negatives.slack, np.float32))
        neg, own = graph.run(None, feeds)
        out.append((boxes / divisor, scores, labels, neg, own))
    return out
