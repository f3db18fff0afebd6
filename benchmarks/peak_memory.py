"""Peak resident memory of a process that holds the shipped model and N registered classes, during one detect on a
real scene, per engine (each in its own process, so one engine's allocations do not count against the other).

    python benchmarks/peak_memory.py --classes 50 --out docs/benchmarks
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

PROBE = """
import json, sys
from pathlib import Path
sys.path.insert(0, {bench_dir!r})
import torch
from speed import class_pool, peak_rss_mb, scenes
from airdet import Detector
torch.set_num_threads({threads})
bench = Path({bench!r}) if Path({bench!r}, "manifest.json").is_file() else None
det = Detector.from_pretrained(engine={engine!r})
for name, ims, bxs in class_pool(bench, {classes}, 3):
    det.add_class(name, ims, bxs)
frame = scenes(bench, 1)[0]
det.detect(frame)
rss = int([x for x in Path("/proc/self/status").read_text().splitlines() if x.startswith("VmRSS")][0].split()[1])
print(json.dumps({{"before_mb": rss / 1024, "peak_mb": peak_rss_mb(lambda: det.detect(frame, score_threshold=0.05))}}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--classes", type=int, nargs="+", default=[5, 20, 50])
    parser.add_argument("--engines", nargs="+", default=["torch", "onnxruntime"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--bench", default=str(Path.home() / ".cache/airdet/synth_default_val"))
    parser.add_argument("--out", default="docs/benchmarks")
    args = parser.parse_args()
    rows = []
    for engine in args.engines:
        for n in args.classes:
            code = PROBE.format(bench_dir=str(Path(__file__).parent), threads=args.threads, bench=args.bench,
                                engine=engine, classes=n)
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
            row = {"engine": engine, "classes": n, **json.loads(out.stdout.strip().splitlines()[-1])}
            rows.append(row)
            print(json.dumps(row), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "peak_memory.json").write_text(json.dumps(rows, indent=2))
    cmd = (f"python benchmarks/peak_memory.py --classes {' '.join(map(str, args.classes))} --engines "
           f"{' '.join(args.engines)} --threads {args.threads} --out {args.out}")
    lines = ["# Peak memory during a detect", "", f"`{cmd}`: one process per row (model loaded, classes of 3 "
             "shots registered, one warm-up detect), Linux VmHWM reset before the measured detect on a real 640x480 "
             "scene; inference works in chunks of 8 classes (and 1,024 ROIs in PyTorch).", "",
             "| engine | classes | resident before | peak during detect |", "|---|---|---|---|"]
    lines += [f"| {r['engine']} | {r['classes']} | {r['before_mb']:.0f} MB | {r['peak_mb']:.0f} MB |" for r in rows]
    (out / "peak_memory.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'peak_memory.md'}")


if __name__ == "__main__":
    main()
