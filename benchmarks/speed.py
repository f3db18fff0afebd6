"""Speed and size of the presets: parameters, ms per frame against the number of classes, add_class time.

    python benchmarks/speed.py --threads 2 --out docs/benchmarks

Timings use random weights where no pretrained file is available (the ResNets here): the cost of a forward pass
does not depend on the weight values. Each query is a 640x480 frame, resized by the preset's test-time rule.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from airdet import Detector
from airdet.build import build_model
from airdet.config import load_config, preset_names


def build(preset: str) -> Detector:
    cfg = load_config(preset)
    if not cfg.model.backbone.name.startswith("efficientnet"):
        cfg.model.backbone.weights = None  # no ResNet weights offline; timing does not depend on values
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return Detector(build_model(cfg.model), cfg)


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def bench_preset(preset: str, classes: list[int], repeats: int, rng: np.random.Generator) -> dict:
    det = build(preset)
    frame = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    supports = [rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(5)]
    boxes = [[100, 80, 300, 320]] * 5
    row: dict = {"preset": preset}
    row["add_class_5shot_ms"] = timed(lambda: det.add_class("tmp", supports, boxes, replace=True), repeats)
    det.remove_class("tmp")
    x = torch.from_numpy(frame).permute(2, 0, 1).float()[None] / 255

    @torch.no_grad()
    def backbone_only():
        batch, _, _ = det.model.transform([x[0]])
        det.model.backbone(batch)

    row["backbone_ms"] = timed(backbone_only, repeats)
    for n in classes:
        for i in range(len(det.classes), n):
            det.add_class(f"c{i}", supports[:3], boxes[:3])
        row[f"detect_{n}_classes_ms"] = timed(lambda: det.detect(frame, score_threshold=0.05), repeats)
    # The per-class loop of the release, for comparison, at the largest class count.
    _, protos = det._bank.snapshot()
    row[f"loop_{classes[-1]}_classes_ms"] = timed(
        lambda: det.model.detect([x[0]], protos, batched=False), max(1, repeats // 2))
    row["input_size"] = list(det.model.transform([x[0]])[1][0].tolist())
    return row


def count_parameters() -> dict[str, float]:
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


def write_markdown(result: dict, path: Path, command: str) -> None:
    classes = result["classes"]
    lines = [
        "# Speed and size", "",
        f"Measured with `{command}` on {result['machine']} ({result['threads']} threads), "
        f"torch {result['torch']}, {result['date']}.",
        "Query: one 640x480 frame, resized by each preset's test rule (input size column); classes registered "
        "from 3 shots each; median of the timed runs after one warm-up.", "",
        "## Parameters", "", "| preset | total | backbone | fusion | rpn | aggregator | roi_heads |",
        "|---|---|---|---|---|---|---|",
    ]
    for preset, p in result["parameters"].items():
        lines.append(f"| {preset} | {p['total'] / 1e6:.2f}M | " + " | ".join(
            f"{p.get(k, 0) / 1e6:.2f}M" for k in ("backbone", "fusion", "rpn", "aggregator", "roi_heads")) + " |")
    lines += ["", "## Milliseconds per frame", "",
              "| preset | input (h, w) | backbone only | " + " | ".join(f"{n} class{'es' * (n > 1)}" for n in classes)
              + f" | per-class loop, {classes[-1]} classes | add_class, 5 shots |",
              "|---|---|---|" + "---|" * len(classes) + "---|---|"]
    for row in result["timings"]:
        lines.append(f"| {row['preset']} | {tuple(row['input_size'])} | {row['backbone_ms']:.0f} | " + " | ".join(
            f"{row[f'detect_{n}_classes_ms']:.0f}" for n in classes)
            + f" | {row[f'loop_{classes[-1]}_classes_ms']:.0f} | {row['add_class_5shot_ms']:.0f} |")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--presets", nargs="+", default=["airdet_lite0", "airdet_r101"])
    parser.add_argument("--classes", type=int, nargs="+", default=[1, 5, 20])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="docs/benchmarks")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    result = {"threads": args.threads, "torch": torch.__version__, "machine": platform.processor() or platform.machine(),
              "date": time.strftime("%Y-%m-%d"), "classes": args.classes, "parameters": count_parameters(),
              "timings": []}
    for preset in args.presets:
        print(f"timing {preset} ...", flush=True)
        result["timings"].append(bench_preset(preset, args.classes, args.repeats, rng))
        print(json.dumps(result["timings"][-1]), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "speed.json").write_text(json.dumps(result, indent=2))
    command = "python benchmarks/speed.py " + " ".join(
        f"--{k} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in vars(args).items())
    write_markdown(result, out / "speed.md", command)
    print(f"wrote {out / 'speed.md'}")


if __name__ == "__main__":
    main()
