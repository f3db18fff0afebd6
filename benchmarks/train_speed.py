"""Training speed on this machine: iterations per second for 1 and 2 processes, peak memory, checkpoint save time.

    python benchmarks/train_speed.py --preset airdet_lite0 --iters 12 --out docs/benchmarks

Runs the real ``airdet train`` (1 process with 2 threads; then ``torchrun --nproc_per_node 2`` under gloo with 1
thread each) on a throw-away fixture of 640x480 drawn-shape scenes, at the preset's own input sizes, 2-way
5-shot episodes, a global batch of 2 queries, ImageNet-initialised backbone.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from eval_overhead import make_fixture  # noqa: E402


def run(cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-3000:])
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="airdet_lite0")
    parser.add_argument("--iters", type=int, default=12)
    parser.add_argument("--shots", type=int, default=5)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--out", default="docs/benchmarks")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = tmp / "data"
        data.mkdir()
        ann = make_fixture(data, 24)
        common = [f"data.train_json={ann}", f"data.train_images={data / 'images'}", f"data.shots={args.shots}",
                  "data.min_area=0", f"train.batch_size={args.batch}", f"train.max_iter={args.iters}",
                  f"train.checkpoint_period={max(1, args.iters // 2)}", "train.log_period=1", "train.device=cpu"]
        for procs in (1, 2):
            out = tmp / f"run{procs}"
            threads = 2 // procs
            env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
            launcher = [sys.executable, "-m", "airdet.cli"] if procs == 1 else [
                sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29611",
                "-m", "airdet.cli"]
            cmd = [*launcher, "train", args.preset, *common, f"train.output_dir={out}",
                   f"data.num_workers={2 // procs}", "--no-progress"]
            wall = run(cmd, env)
            summary = json.loads((out / "summary.json").read_text())
            log = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
            # Steady state: time from iteration 2 on (the first includes worker start-up and allocator warm-up).
            rows.append({"processes": procs, "threads_per_process": threads, "iterations": summary["iterations"],
                         "iters_per_s": summary["iters_per_s"], "wall_s_incl_startup": wall,
                         "peak_rss_mb_rank0": summary["peak_rss_mb"], "checkpoint_save_s": summary["checkpoint_save_s"],
                         "final_total_loss": log[-1]["total_loss"],
                         "checkpoint_mb": sum(p.stat().st_size for p in out.glob("ckpt_*.safetensors"))
                         / len(list(out.glob("ckpt_*.safetensors"))) / 2**20})
            print(json.dumps(rows[-1]), flush=True)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "train_speed.json").write_text(json.dumps(rows, indent=2))
    cmd = (f"python benchmarks/train_speed.py --preset {args.preset} --iters {args.iters} --shots {args.shots} "
           f"--batch {args.batch} --out {args.out}")
    lines = ["# Training speed", "", f"Measured with `{cmd}` on this 2-core machine, {time.strftime('%Y-%m-%d')}: "
             f"`{args.preset}`, 2-way {args.shots}-shot episodes, global batch {args.batch} queries, "
             f"{args.iters} iterations, ImageNet backbone.", "",
             "| processes | threads each | iterations / s | peak RSS, rank 0 (MB) | checkpoint save (s) | "
             "checkpoint size (MB) |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['processes']} | {r['threads_per_process']} | {r['iters_per_s']:.3f} | "
                     f"{r['peak_rss_mb_rank0']:.0f} | {r['checkpoint_save_s']:.2f} | {r['checkpoint_mb']:.1f} |")
    (out_dir / "train_speed.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out_dir / 'train_speed.md'}")


if __name__ == "__main__":
    main()
