"""Where a detection's time goes, on real scenes: ms per frame by stage against the number of classes, shots and
threads, the ratio to the backbone alone, add_class time, peak memory, and the proposal cap's speed / accuracy.

    python benchmarks/speed_profile.py --threads 1 2 --classes 1 5 20 50 --shots 1 5 --out docs/benchmarks

Frames: the demo set's 20 real 640x480 scenes (the first --frames of them). Classes: the demo set's 5 novel classes,
repeated under new names (with other shots) up to 50, so every class has real supports. Stages come from the
`airdet.*` record_function markers in AirDet.forward, read with torch.profiler (CPU time per stage, per frame);
"total" is wall time without the profiler, median over the frames. The proposal cap (`model.rpn.post_nms_top_n_test`,
proposals kept per class) is swept at 20 classes for speed and evaluated on the demo set with the paper's protocol
(3 shots, 5 support groups, COCO AP50): that set is small (20 images, 5 classes), so accuracy differences under a
few points are noise there, and the benchmark's test sets are what should decide a default.
"""
from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import time
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

from airdet import Detector
from airdet.data.dataset import load_coco
from airdet.images import load_image
from airdet.model.transform import to_unit_float
from airdet.pretrained import DEMO_SET

STAGES = ["backbone", "fusion", "rpn", "pooling", "head", "postprocess"]


def register(det: Detector, supports, n: int, shots: int) -> float:
    """Register n classes of `shots` shots (the demo's 5, repeated with rotated shots); returns ms per add_class."""
    cats = sorted(supports.categories)
    times = []
    for i in range(len(det.classes), n):
        cid = cats[i % len(cats)]
        anns = sorted(supports.annotations_of_category(cid), key=lambda a: a.id)
        chosen = [anns[(i // len(cats) + j) % len(anns)] for j in range(shots)]
        t0 = time.perf_counter()
        det.add_class(f"{supports.categories[cid]} #{i}", [supports.image_path(a.image_id) for a in chosen],
                      [a.bbox_xyxy for a in chosen])
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times) if times else float("nan")


def backbone_ms(det: Detector, frames) -> float:
    times = []
    with torch.no_grad():
        for f in frames:
            x = to_unit_float(torch.from_numpy(f).permute(2, 0, 1))
            t0 = time.perf_counter()
            batch, _, _ = det.model.transform([x])
            det.model.backbone(batch)
            times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


def detect_ms(det: Detector, frames) -> float:
    times = []
    for f in frames:
        t0 = time.perf_counter()
        det.detect(f, score_threshold=0.05)
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


def stage_ms(det: Detector, frames) -> dict[str, float]:
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for f in frames:
            det.detect(f, score_threshold=0.05)
    totals = {e.key: e.cpu_time_total / 1000 / len(frames) for e in prof.key_averages() if e.key.startswith("airdet.")}
    out = {s: totals.get(f"airdet.{s}", 0.0) for s in STAGES}
    out["head"] -= out["postprocess"]  # the head's marker encloses post-processing
    return {k: round(v, 1) for k, v in out.items()}


def cap_sweep(det_factory, supports, queries, caps: list[int], frames) -> list[dict]:
    from airdet.engine.evaluate import EvalConfig, evaluate

    rows = []
    for cap in caps:
        det = det_factory()
        det.model.rpn.post_nms_top_n["test"] = cap
        report = evaluate(det, queries, sorted(queries.categories), support_source=supports,
                          cfg=EvalConfig(shots=[3], seeds=list(range(5))), progress=False)
        res = report["shots"][3] if 3 in report["shots"] else report["shots"]["3"]
        register(det, supports, 20, 3)
        det.detect(frames[0])
        rows.append({"cap": cap, "ms_20_classes": round(detect_ms(det, frames), 1),
                     "demo_ap50_mean": round(res["mean"]["AP50"], 2), "demo_ap50_std": round(res["std"]["AP50"], 2),
                     "demo_ap_mean": round(res["mean"]["AP"], 2)})
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--classes", type=int, nargs="+", default=[1, 5, 20, 50])
    ap.add_argument("--shots", type=int, nargs="+", default=[1, 5])
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--caps", type=int, nargs="*", default=[100, 50, 30, 20, 10])
    ap.add_argument("--out", default="docs/benchmarks")
    args = ap.parse_args()
    supports = load_coco(DEMO_SET / "supports" / "instances.json")
    queries = load_coco(DEMO_SET / "queries" / "instances.json")
    frames = [load_image(queries.image_path(i)) for i in sorted(queries.images)][: args.frames]
    rows = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        for shots in args.shots:
            det = Detector.from_pretrained()
            bb = backbone_ms(det, frames)
            for n in args.classes:
                add_ms = register(det, supports, n, shots)
                det.detect(frames[0])  # warm-up at this class count
                total = detect_ms(det, frames)
                stages = stage_ms(det, frames[:2])
                rows.append({"threads": threads, "shots": shots, "classes": n, "backbone_only_ms": round(bb, 1),
                             "total_ms": round(total, 1), "ratio_to_backbone": round(total / bb, 2),
                             "add_class_ms": round(add_ms, 1), "stages_ms": stages})
                print(rows[-1], flush=True)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    torch.set_num_threads(max(args.threads))
    caps = cap_sweep(Detector.from_pretrained, supports, queries, args.caps, frames) if args.caps else []
    command = (f"python benchmarks/speed_profile.py --threads {' '.join(map(str, args.threads))} --classes "
               f"{' '.join(map(str, args.classes))} --shots {' '.join(map(str, args.shots))} --frames {args.frames}"
               + (f" --caps {' '.join(map(str, args.caps))}" if args.caps else " --caps"))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"command": command, "cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
              "rows": rows, "peak_rss_mb": round(peak_mb), "caps": caps}
    (out / "speed_profile.json").write_text(json.dumps(record, indent=2))
    lines = ["# Speed on real scenes, by stage", "", f"`{command}` (torch {torch.__version__}, shipped airdet_lite0, "
             f"640x480 demo scenes; peak RSS of the whole run {round(peak_mb)} MB).", "",
             "| threads | shots | classes | total ms | x backbone | backbone | fusion | rpn | pooling | head | "
             "post | add_class ms |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        s = r["stages_ms"]
        lines.append(f"| {r['threads']} | {r['shots']} | {r['classes']} | {r['total_ms']} | {r['ratio_to_backbone']} | "
                     + " | ".join(str(s[k]) for k in STAGES) + f" | {r['add_class_ms']} |")
    if caps:
        lines += ["", "## Proposals kept per class (`model.rpn.post_nms_top_n_test`)", "",
                  "| cap | ms per frame, 20 classes | demo AP50 (mean +/- std, 5 groups, 3 shots) | demo AP |",
                  "|---|---|---|---|"]
        for c in caps:
            lines.append(f"| {c['cap']} | {c['ms_20_classes']} | {c['demo_ap50_mean']} +/- {c['demo_ap50_std']} | "
                         f"{c['demo_ap_mean']} |")
    (out / "speed_profile.md").write_text("\n".join(lines) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for threads in args.threads:
            for shots in args.shots:
                sel = [r for r in rows if r["threads"] == threads and r["shots"] == shots]
                ax.plot([r["classes"] for r in sel], [r["total_ms"] for r in sel], marker="o",
                        label=f"{threads} thread{'s' * (threads > 1)}, {shots} shot{'s' * (shots > 1)}")
                ax.axhline(sel[0]["backbone_only_ms"], ls=":", lw=0.8, color=ax.lines[-1].get_color())
        ax.set_xlabel("registered classes")
        ax.set_ylabel("ms per 640x480 frame")
        ax.set_title("airdet_lite0 on a CPU (dotted: backbone alone)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "speed_vs_classes.png", dpi=100)
    except ImportError:
        pass
    print("\n".join(lines))


if __name__ == "__main__":
    main()
