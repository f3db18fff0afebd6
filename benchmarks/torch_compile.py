"""The PyTorch engine with channels_last memory format and torch.compile, on CPU: backbone alone and a 5-class detect.

    python benchmarks/torch_compile.py --threads 2 --out docs/benchmarks

Same scenes and classes as benchmarks/speed.py. ``torch.compile`` compiles the backbone only (the class-conditioned
part has data-dependent shapes: proposals per class, detections), with inductor's default mode; its compile time is
reported apart from the steady-state figures.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from speed import class_pool, scenes, timed  # benchmarks/speed.py (this script's folder is on sys.path)

from airdet import Detector


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--classes", type=int, default=5)
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--bench", type=Path, default=Path.home() / ".cache/airdet/synth_default_val")
    parser.add_argument("--out", default="docs/benchmarks")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    bench = args.bench if (args.bench / "manifest.json").is_file() else None
    frames = scenes(bench, args.scenes)
    rows, reference = [], None
    for variant in ("eager", "channels_last", "compile"):
        det = Detector.from_pretrained()
        for name, ims, bxs in class_pool(bench, args.classes, 3):
            det.add_class(name, ims, bxs)
        compile_s = 0.0
        if variant == "channels_last":
            det.model.backbone.to(memory_format=torch.channels_last)
        if variant == "compile":
            det.model.backbone = torch.compile(det.model.backbone)
            t0 = time.perf_counter()
            for f in frames:  # every distinct input size compiles once
                det.detect(f)
            compile_s = time.perf_counter() - t0

        @torch.no_grad()
        def backbone(frame, det=det, variant=variant):
            x = torch.from_numpy(frame).permute(2, 0, 1).float() / 255
            batch, _, _ = det.model.transform([x])
            if variant == "channels_last":
                batch = batch.contiguous(memory_format=torch.channels_last)
            det.model.backbone(batch)

        row = {"variant": variant, "compile_s": compile_s,
               "backbone_ms": timed(lambda: [backbone(f) for f in frames], args.repeats) / len(frames),
               "detect_ms": timed(lambda: [det.detect(f, score_threshold=0.05) for f in frames],
                                  args.repeats) / len(frames)}
        dets = [det.detect(f, score_threshold=0.05) for f in frames]
        if reference is None:
            reference = dets
        same = all(len(a.scores) == len(b.scores) for a, b in zip(reference, dets))
        row["same_count"] = same
        row["max_score_diff"] = max((float(abs(a.scores - b.scores).max()) for a, b in zip(reference, dets)
                                     if same and len(a.scores)), default=0.0)
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "torch_compile.json").write_text(json.dumps({"threads": args.threads, "rows": rows}, indent=2))
    cmd = (f"python benchmarks/torch_compile.py --threads {args.threads} --classes {args.classes} "
           f"--scenes {args.scenes} --repeats {args.repeats} --out {args.out}")
    lines = ["# channels_last and torch.compile on CPU", "",
             f"`{cmd}` (torch {torch.__version__}, {args.threads} threads, {len(frames)} real 640x480 scenes, "
             f"{args.classes} classes of 3 shots; median of {args.repeats} runs after a warm-up).", "",
             "| variant | backbone ms | detect ms | compile s | same detections as eager | max score diff |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['variant']} | {r['backbone_ms']:.0f} | {r['detect_ms']:.0f} | {r['compile_s']:.0f} | "
              f"{'yes' if r['same_count'] else 'no'} | {r['max_score_diff']:.1e} |" for r in rows]
    (out / "torch_compile.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'torch_compile.md'}")


if __name__ == "__main__":
    main()
