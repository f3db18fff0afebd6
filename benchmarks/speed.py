"""Speed and size: parameters of every preset, and ms per frame on real scenes against the number of classes, per
proposal mode (the paper's per-class proposals, proposals shared by all classes, or class-agnostic ones where the
model has that network), engine (PyTorch, ONNX Runtime, ONNX Runtime with the int8 query graph), threads and shots,
with the stage profile and the ratios to the backbone alone and to the 1-class frame measured in the same run.

    python benchmarks/speed.py --out docs/benchmarks                      # the full table (about 30 minutes)
    python benchmarks/speed.py --classes 1 5 --threads 2 --engines torch  # a quick look

``onnxruntime-int8`` is the ONNX Runtime engine with its query graph quantised (``airdet export-onnx --int8``),
calibrated on renderings of the benchmark's base-class training scenes (never a test set): its accuracy is in
docs/runtime.md (measured by the int8 experiment, docs/experiments.md), its speed here beside the others.

Scenes: the shipped demo set's queries and, where a built default benchmark is found (``--bench``), images of its
in-domain and cross-domain instance test sets, all 640x480, resized by the model's test rule. Classes: registered
from the benchmark's support sets (distinct classes), else from subsets of the demo set's shots. Time it on an idle
machine: every other process on these cores changes the figures.
"""
from __future__ import annotations

import argparse
import itertools
import json
import platform
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from airdet import Detector
from airdet.classes.coco import coco_shots as bank_shots
from airdet.build import build_model
from airdet.config import load_config, preset_names
from airdet.images import load_image
from airdet.pretrained import DEMO_SET
from common import render_calibration, timed

STAGES = ("backbone", "rank_classes", "fusion", "rpn", "agnostic_rpn", "pool_proposals", "pooling", "class_filter",
          "head", "postprocess")
# each mode as the model config overrides that select it (Detector.from_pretrained(..., overrides=...)); agnostic
# needs a model trained with the class-agnostic proposal network (model.agnostic_rpn) and is skipped without one
MODES = {"per_class": ["model.proposals=per_class"], "shared": ["model.proposals=shared"],
         "agnostic": ["model.proposals=agnostic"]}
ORT_STAGES = ("backbone", "fusion", "pooling", "head", "rpn + selection")


def coco_shots(folder: Path, max_shots: int) -> list[tuple[str, list[np.ndarray], list[list[float]]]]:
    """(name, decoded images, XYXY boxes) of every category of a COCO support set, up to max_shots each (decoded
    here, so that add_class timings do not include reading JPEGs)."""
    return [(name, [load_image(p) for p in paths], boxes)
            for name, paths, boxes in bank_shots(folder / "instances.json", folder, max_shots)]


def class_pool(bench: Path | None, count: int, shots: int) -> list[tuple[str, list, list]]:
    """``count`` classes of ``shots`` shots: the benchmark's support sets (distinct classes) where available, then
    shot subsets of the demo set's classes (different subsets give different prototypes)."""
    pool = []
    if bench is not None:
        for name in ("indomain_instance", "crossdomain_instance", "indomain_category", "crossdomain_category"):
            if (bench / name / "supports" / "instances.json").is_file():
                pool += [(f"{name}/{n}", im[:shots], bx[:shots])
                         for n, im, bx in coco_shots(bench / name / "supports", shots)]
    demo = coco_shots(DEMO_SET / "supports", 5)
    for subset in itertools.combinations(range(5), shots):
        pool += [(f"demo/{n}/{subset}", [im[i] for i in subset], [bx[i] for i in subset]) for n, im, bx in demo]
    return pool[:count]


def scenes(bench: Path | None, count: int) -> list[np.ndarray]:
    files = sorted((DEMO_SET / "queries").glob("*.jpg"))
    picked = files[:: max(1, len(files) // count)][:count]
    if bench is not None:
        per = max(1, count // 3)
        picked = picked[: count - 2 * per]
        for name in ("indomain_instance", "crossdomain_instance"):
            test = sorted((bench / name / "test").glob("*.jpg"))
            picked += test[:: max(1, len(test) // per)][:per]
    return [load_image(f) for f in picked]


def stage_profile(det: Detector, frame: np.ndarray) -> dict[str, float]:
    """ms per named stage of one torch-engine detect (torch.profiler over the model's record_function ranges)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        det.detect(frame, score_threshold=0.05)
    totals = {e.key: e.cpu_time_total / 1000 for e in prof.key_averages() if e.key.startswith("airdet.")}
    out = {s: totals.get(f"airdet.{s}", 0.0) for s in STAGES}
    out["head"] -= out["postprocess"]  # postprocess runs inside the head's range
    return out


def ort_stage_profile(det: Detector, frame: np.ndarray) -> dict[str, float]:
    """ms per stage of one onnxruntime-engine detect, from ONNX Runtime's own node profile: the query graph is the
    backbone; class-graph nodes are attributed by the module they were traced from (fusion; classifier and box
    branch = head), RoiAlign is pooling, and the rest is "rpn + selection" (the RPN's convs, whose fused nodes lose
    their module names, top-k, NMS, gathers)."""
    import onnxruntime as ort

    engine = det._engine
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = torch.get_num_threads()
    opts.inter_op_num_threads = 1
    opts.enable_profiling = True
    opts.profile_file_prefix = str(Path(tempfile.gettempdir()) / "airdet_ort_profile")
    saved = engine.query, engine.classes
    engine.query = ort.InferenceSession(str(engine.onnx_dir / "query.onnx"), opts, providers=["CPUExecutionProvider"])
    engine.classes = ort.InferenceSession(str(engine.onnx_dir / "classes.onnx"), opts,
                                          providers=["CPUExecutionProvider"])
    try:
        det.detect(frame, score_threshold=0.05)
        det.detect(frame, score_threshold=0.05)
        files = [engine.query.end_profiling(), engine.classes.end_profiling()]
    finally:
        engine.query, engine.classes = saved
    out = dict.fromkeys(ORT_STAGES, 0.0)
    for graph, f in zip(("query", "classes"), files):
        for ev in json.loads(Path(f).read_text()):
            if ev.get("cat") != "Node" or not ev["name"].endswith("_kernel_time"):
                continue
            ms = ev["dur"] / 1000 / 2  # two runs
            name, op = ev["name"], ev["args"].get("op_name", "")
            if graph == "query":
                stage = "backbone"
            elif op == "RoiAlign":
                stage = "pooling"
            elif "/fusion/" in name or name.startswith("fusion/"):
                stage = "fusion"
            elif any(k in name for k in ("classifier/", "box_branch/")):
                stage = "head"
            else:
                stage = "rpn + selection"
            out[stage] += ms
        Path(f).unlink(missing_ok=True)
    return out


def peak_rss_mb(fn) -> float:
    """Peak resident memory (MB) of this process while ``fn`` runs (Linux: VmHWM, reset before)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        return float("nan")
    fn()
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


INT8 = "onnxruntime-int8"


def open_detector(args: argparse.Namespace, **kw) -> Detector:
    """The benchmarked model: ``--checkpoint`` if given, else the shipped ``--model``."""
    if args.checkpoint is not None:
        return Detector.from_checkpoint(args.checkpoint, **kw)
    return Detector.from_pretrained(args.model, **kw)


def int8_engine_dir(args: argparse.Namespace, overrides: list[str], tmp: Path, made: dict[str, Path]) -> Path:
    """An int8 engine folder for the model with ``overrides``, made once per mode (calibration renderings shared)."""
    key = " ".join(overrides)
    if key not in made:
        from airdet.runtime.quantize import quantize_engine

        if args.bench is None:
            raise SystemExit(f"{INT8} needs a built benchmark (--bench) for its calibration scenes")
        files = render_calibration(args.bench, tmp / "calibration", args.calibration)
        model = open_detector(args, overrides=overrides or None).model
        made[key] = tmp / f"int8_{len(made)}"
        quantize_engine(model, made[key], files)
    return made[key]


def bench_detector(args: argparse.Namespace, frames: list[np.ndarray], onnx_dir: Path) -> dict:
    rows = []
    shots_list = sorted(set(args.shots))
    int8_dirs: dict[str, Path] = {}
    for threads, engine, mode in itertools.product(args.threads, args.engines, args.modes):
        torch.set_num_threads(threads)
        overrides = MODES[mode] + list(args.set)
        if mode == "agnostic" and not has_agnostic_network(args):
            print(f"  {args.checkpoint or args.model} has no class-agnostic proposal network: skipping agnostic")
            continue
        if engine == INT8:
            det = open_detector(args, engine="onnxruntime", overrides=overrides or None,
                                onnx_dir=int8_engine_dir(args, overrides, onnx_dir.parent, int8_dirs))
        else:
            det = open_detector(args, engine=engine, overrides=overrides or None,
                                onnx_dir=onnx_dir if engine == "onnxruntime" and not overrides else None)
        encoded = any("add_class_5shot_ms" in r and (r["engine"], r["threads"]) == (engine, threads) for r in rows)
        if not encoded:  # support encoding, once per engine and threads: the detector's first add_class, then its median
            name, ims, bxs = class_pool(args.bench, 1, 5)[0]
            first = time.perf_counter()
            det.add_class("tmp", ims, bxs)
            first_ms = 1000 * (time.perf_counter() - first)
            rows.append({"engine": engine, "threads": threads, "add_class_5shot_first_ms": first_ms,
                         "add_class_5shot_ms": timed(lambda: det.add_class("tmp", ims, bxs, replace=True),
                                                     args.repeats)})
            det.remove_class("tmp")
        backbone = timed(lambda: [backbone_only(det, f) for f in frames], args.repeats) / len(frames)
        for shots in shots_list:
            pool = class_pool(args.bench, max(args.classes), shots)
            counts = args.classes if shots == 3 else [c for c in args.classes if c == 5]
            for n in counts:
                if len(pool) < n:
                    print(f"  only {len(pool)} classes of {shots} shots available; skipping {n}")
                    continue
                for name in list(det.classes):
                    det.remove_class(name)
                for name, ims, bxs in pool[:n]:
                    det.add_class(name, ims, bxs)
                ms = timed(lambda: [det.detect(f, score_threshold=0.05) for f in frames], args.repeats) / len(frames)
                row = {"engine": engine, "mode": mode, "threads": threads, "shots": shots, "classes": n, "ms": ms,
                       "backbone_ms": backbone, "ratio": ms / backbone}
                row["stages"] = (stage_profile if engine == "torch" else ort_stage_profile)(det, frames[0])
                if n == max(args.classes) and shots == 3:
                    row["peak_rss_mb"] = peak_rss_mb(lambda: det.detect(frames[0], score_threshold=0.05))
                rows.append(row)
                print(json.dumps({k: (round(v, 1) if isinstance(v, float) else v) for k, v in row.items()
                                  if k != "stages"}), flush=True)
    return {"rows": rows}


def has_agnostic_network(args: argparse.Namespace) -> bool:
    return open_detector(args).model.agnostic is not None


@torch.no_grad()
def backbone_only(det: Detector, frame: np.ndarray) -> None:
    """The query's backbone in the detector's engine (ONNX Runtime: its query graph; preprocessing included)."""
    x = torch.from_numpy(frame).permute(2, 0, 1).float() / 255
    batch, _, _ = det.model.transform([x])
    if det.engine == "onnxruntime":  # (the int8 engine too)
        det._engine.run_query(batch)
    else:
        det.model.backbone(batch)


def count_parameters() -> dict[str, dict[str, float]]:
    out = {}
    for preset in preset_names():
        cfg = load_config(preset)
        cfg.model.backbone.weights = None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            model = build_model(cfg.model)
        out[preset] = {name: sum(p.numel() for p in child.parameters()) for name, child in model.named_children()}
        out[preset]["total"] = sum(p.numel() for p in model.parameters())
    return out


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    key = lambda r: (r["engine"], r.get("mode", "per_class"), r["threads"])  # noqa: E731
    for (engine, mode, threads), group in itertools.groupby(
            sorted((r for r in rows if "ms" in r and r["shots"] == 3), key=key), key=key):
        group = sorted(group, key=lambda r: r["classes"])
        line, = ax.plot([r["classes"] for r in group], [r["ms"] for r in group], {"shared": "o-", "agnostic": "^-"}.get(mode, "s--"),
                        label=f"{engine}, {mode}, {threads} thread{'s' * (threads > 1)}")
        ax.axhline(group[0]["backbone_ms"], color=line.get_color(), ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("registered classes (3 shots each)")
    ax.set_ylabel("ms per frame (640x480)")
    ax.set_title("airdet_lite0 on real scenes (dotted: backbone alone)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def write_markdown(result: dict, path: Path, command: str) -> None:
    rows = [r for r in result["timings"]["rows"] if "ms" in r]
    lines = [
        "# Speed and size", "",
        f"Measured with `{command}` on {result['machine']}, torch {result['torch']}, onnxruntime "
        f"{result['onnxruntime']}, {result['date']}; {result['scenes']} real scenes (demo set and benchmark test "
        "images, 640x480, resized to 480x640), classes from the benchmark's support sets; median of the timed runs "
        "after one warm-up; score threshold 0.05.", "",
        "## Milliseconds per frame", "",
        "| mode | engine | threads | shots | classes | ms per frame | frames per second | backbone alone | ratio to "
        "backbone | ratio to 1 class | peak RSS |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    group = lambda r: (r.get("mode", "per_class"), r["engine"], r["threads"], r["shots"])  # noqa: E731
    one = {group(r): r["ms"] for r in rows if r["classes"] == 1}  # the 1-class frame of the same run
    for r in sorted(rows, key=lambda r: (r["threads"], r["shots"], r["classes"], r["engine"], r.get("mode", ""))):
        rss = f"{r['peak_rss_mb']:.0f} MB" if "peak_rss_mb" in r else ""
        to_one = f"{r['ms'] / one[group(r)]:.2f}x" if group(r) in one else ""
        lines.append(f"| {r.get('mode', 'per_class')} | {r['engine']} | {r['threads']} | {r['shots']} | "
                     f"{r['classes']} | {r['ms']:.0f} | {1000 / r['ms']:.1f} | {r['backbone_ms']:.0f} | "
                     f"{r['ratio']:.2f}x | {to_one} | {rss} |")
    adds = [r for r in result["timings"]["rows"] if "add_class_5shot_ms" in r]
    lines += ["", "`add_class` with 5 shots (the onnxruntime engine runs the support crops through its query "
              "graph): " + ", ".join(f"{r['engine']} {r['add_class_5shot_ms']:.0f} ms (first call "
                                    f"{r.get('add_class_5shot_first_ms', float('nan')):.0f} ms) at {r['threads']} "
                                    f"thread{'s' * (r['threads'] > 1)}" for r in adds) + ".",
        "", "![ms per frame against classes](speed_classes.png)", "",
        "## Where the time goes (ms, first scene)", "",
        "PyTorch: torch.profiler over the model's `airdet.*` ranges. ONNX Runtime: its node profile (query graph = "
        "backbone; RoiAlign = pooling; class-graph nodes by the module they were traced from; the rest, the RPN's "
        "fused convs with top-k, NMS and gathers, is 'rpn + selection').", ""]
    for engine, stages in (("torch", STAGES), ("onnxruntime", ORT_STAGES), (INT8, ORT_STAGES)):
        lines += [f"**{engine}**", "", "| mode | threads | shots | classes | " + " | ".join(stages) + " |",
                  "|---|---|---|---|" + "---|" * len(stages)]
        for r in sorted((r for r in rows if "stages" in r and r["engine"] == engine),
                        key=lambda r: (r.get("mode", ""), r["threads"], r["shots"], r["classes"])):
            lines.append(f"| {r.get('mode', 'per_class')} | {r['threads']} | {r['shots']} | {r['classes']} | "
                         + " | ".join(f"{r['stages'].get(s, 0.0):.0f}" for s in stages) + " |")
        lines.append("")
    lines += ["", "## Parameters", "", "| preset | total | backbone | fusion | rpn | aggregator | roi_heads |",
              "|---|---|---|---|---|---|---|"]
    for preset, p in result["parameters"].items():
        lines.append(f"| {preset} | {p['total'] / 1e6:.2f}M | " + " | ".join(
            f"{p.get(k, 0) / 1e6:.2f}M" for k in ("backbone", "fusion", "rpn", "aggregator", "roi_heads")) + " |")
    lines += ["", "Exported ONNX graphs: " + ", ".join(f"{k} {v / 2**20:.1f} MiB"
                                                        for k, v in result["onnx_bytes"].items()) + "."]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="airdet_lite0", help="shipped model name")
    parser.add_argument("--checkpoint", type=Path, default=None, help="a checkpoint instead of the shipped model")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--engines", nargs="+", default=["torch", "onnxruntime", INT8],
                        choices=[*Detector.ENGINES, INT8])
    parser.add_argument("--calibration", type=int, default=50,
                        help=f"base-class training scenes rendered to calibrate {INT8}")
    parser.add_argument("--classes", type=int, nargs="+", default=[1, 5, 20, 50, 100, 200])
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="model config overrides for every mode, e.g. model.shared_proposals.filter_k=2")
    parser.add_argument("--shots", type=int, nargs="+", default=[3, 5],
                        help="3 shots at every class count; the others at 5 classes")
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--bench", type=Path, default=Path.home() / ".cache/airdet/synth_default_val",
                        help="a built default benchmark (real test images and distinct classes); skipped if absent")
    parser.add_argument("--out", default="docs/benchmarks")
    args = parser.parse_args()
    if not (args.bench / "manifest.json").is_file():
        print(f"no benchmark at {args.bench}: demo scenes and classes only")
        args.bench = None
    import onnxruntime

    from airdet.runtime import export_onnx

    frames = scenes(args.bench, args.scenes)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = str(Path(tmp) / "fp32")
        manifest = export_onnx(open_detector(args).model, tmp)
        result = {"torch": torch.__version__, "onnxruntime": onnxruntime.__version__,
                  "machine": platform.processor() or platform.machine(), "date": time.strftime("%Y-%m-%d"),
                  "scenes": len(frames), "parameters": count_parameters(),
                  "onnx_bytes": {k: v["bytes"] for k, v in manifest["files"].items()},
                  "timings": bench_detector(args, frames, Path(tmp))}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "speed.json").write_text(json.dumps(result, indent=2))
    command = "python benchmarks/speed.py " + " ".join(
        f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
        for k, v in vars(args).items() if k not in ("bench", "model") and v not in ([], None))
    plot(result["timings"]["rows"], out / "speed_classes.png")
    write_markdown(result, out / "speed.md", command)
    print(f"wrote {out / 'speed.md'}")


if __name__ == "__main__":
    main()
