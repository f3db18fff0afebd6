"""Training episodes per second on this machine: live rendering vs the feature cache (issue 11's 10x target).

    python benchmarks/train_speed_cached.py --bench ~/.cache/airdet/synth_default_val --out docs/benchmarks

Runs the real ``airdet train`` with one thread per process, the machine otherwise idle: the shipped end-to-end
recipe (configs/synthetic_airdet_lite0.yaml, rendering on the fly), the live heads-only recipe
(configs/synthetic_airdet_lite0_heads.yaml), and the cached recipe (configs/synthetic_airdet_lite0_cached.yaml) in
one process and in two side by side (one per core, as the A/B runs). The cache must exist (or is built first, which
is not timed: the loop's own rate is reported). Steady state: the trainer's iterations per second over its loop.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

RECIPES = {  # name -> (config, episodes per iteration, iterations)
    "end to end, live rendering (shipped recipe)": ("configs/synthetic_airdet_lite0.yaml", 2, 6),
    "heads only, live rendering": ("configs/synthetic_airdet_lite0_heads.yaml", 1, 12),
    "heads only, feature cache": ("configs/synthetic_airdet_lite0_cached.yaml", 1, 150),
}
BASELINE_EPISODES_PER_S = 0.227 * 2  # issue 11: 0.227 iterations/s, 2 episodes each, 2 processes on 2 cores


def launch(config: str, bench: str, out: Path, iters: int, extra: list[str]) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "airdet.cli", "--threads", "1", "train", config, f"data.synthetic={bench}",
           f"train.output_dir={out}", f"train.max_iter={iters}", f"train.checkpoint_period={iters}",
           f"train.log_period={iters}", "data.num_workers=0", *extra, "--no-progress"]
    return subprocess.Popen(cmd, env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, out: Path) -> dict:
    _, err = proc.communicate()
    if proc.returncode:
        raise RuntimeError(err[-3000:])
    return json.loads((out / "summary.json").read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench", required=True, help="a built default benchmark")
    parser.add_argument("--cache", default="~/.cache/airdet/features", help="data.feature_cache root")
    parser.add_argument("--out", default="docs/benchmarks")
    parser.add_argument("--report-only", action="store_true", help="rewrite the .md from the .json")
    args = parser.parse_args()
    if args.report_only:
        write_report(json.loads((Path(args.out) / "train_speed_cached.json").read_text()), Path(args.out))
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for k, (name, (config, per_iter, iters)) in enumerate(RECIPES.items()):
            extra = [f"data.feature_cache={args.cache}"] if "cache" in name else []
            s = finish(launch(config, args.bench, tmp / f"one{k}", iters, extra), tmp / f"one{k}")
            rows.append({"recipe": name, "processes": 1, "iterations": iters,
                         "episodes_per_s": s["iters_per_s"] * per_iter, "peak_rss_mb": s["peak_rss_mb"]})
            print(json.dumps(rows[-1]), flush=True)
            if "cache" in name:  # both cores: two runs side by side, as the A/B does
                procs = [(launch(config, args.bench, tmp / f"two{i}", iters, extra + [f"train.seed={i}"]), i)
                         for i in range(2)]
                summaries = [finish(p, tmp / f"two{i}") for p, i in procs]
                rows.append({"recipe": name, "processes": 2, "iterations": iters,
                             "episodes_per_s": sum(x["iters_per_s"] for x in summaries) * per_iter,
                             "peak_rss_mb": max(x["peak_rss_mb"] for x in summaries)})
                print(json.dumps(rows[-1]), flush=True)
    write_report(rows, Path(args.out))


def write_report(rows: list[dict], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "train_speed_cached.json").write_text(json.dumps(rows, indent=2))
    shipped = next(r["episodes_per_s"] for r in rows if r["recipe"].startswith("end to end"))
    lines = ["# Training episodes per second: live rendering vs the feature cache", "",
             f"Measured with `python benchmarks/train_speed_cached.py --bench BENCH --out {out}` on this 2-core "
             "machine, 2026-12-13, otherwise idle (the A/B runs paused); one thread per process; 2-way 5-shot "
             "episodes, `airdet_lite0`. Two baselines: issue 11's 0.227 iterations/s of the shipped recipe with 2 "
             f"processes (2 episodes per iteration) = {BASELINE_EPISODES_PER_S:.3f} episodes/s on the 2 cores, and "
             f"the shipped recipe measured in this run ({shipped:.3f} episodes/s on one core).", "",
             "| recipe | processes | episodes / s | x issue baseline (same cores) | x shipped recipe here (same cores) "
             "| peak RSS (MB) |", "|---|---|---|---|---|---|"]
    for r in rows:
        base = BASELINE_EPISODES_PER_S * r["processes"] / 2
        lines.append(f"| {r['recipe']} | {r['processes']} | {r['episodes_per_s']:.3f} | "
                     f"{r['episodes_per_s'] / base:.1f} | {r['episodes_per_s'] / (shipped * r['processes']):.1f} | "
                     f"{r['peak_rss_mb']:.0f} |")
    lines += ["", "Two processes share the memory bandwidth and the page cache of the memory maps, so they do not "
              "double one process's rate. The cache build itself (1,200 scenes, 600 classes x 8 shots, 1.82 GiB) "
              "took 1,077 s with 2 worker processes, once; every run of the same spec reuses it (docs/training.md)."]
    (out / "train_speed_cached.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
