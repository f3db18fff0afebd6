"""On-the-fly rendering throughput of the synthetic benchmark, against the training step it must feed.

    python benchmarks/render_speed.py --bench data/synth --episodes 20 --out docs/benchmarks

Renders 2-way K-shot training episodes (1 query scene + 2K support scenes each) in this process, one thread, and
with a 2-worker DataLoader, and reports scenes per second and seconds per episode. Compare with the training step
time in docs/benchmarks/train_speed.md (a batch of B queries needs B episodes per iteration).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from airdet.synth.synthetic import SyntheticEpisodes
from airdet.data.episodes import EpisodeSampler, collate_episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench", default="data/synth")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--shots", type=int, default=5)
    parser.add_argument("--support-size", type=int, default=256)
    parser.add_argument("--out", default="docs/benchmarks")
    args = parser.parse_args()
    torch.set_num_threads(1)
    ds = SyntheticEpisodes(args.bench, shots=args.shots, ways=2, support_size=args.support_size, seed=0)
    scenes_per_episode = 1 + 2 * args.shots
    ds[(0, 10_000)]  # warm the source caches, as a long training run has
    rows = []
    t0 = time.perf_counter()
    for d in range(args.episodes):
        ds[(d % len(ds), d)]
    t = time.perf_counter() - t0
    rows.append({"mode": "main process", "episodes_per_s": args.episodes / t,
                 "scenes_per_s": args.episodes * scenes_per_episode / t})
    loader = DataLoader(ds, batch_size=1, sampler=EpisodeSampler(len(ds), num_draws=args.episodes + 4),
                        num_workers=2, collate_fn=collate_episodes)
    it = iter(loader)
    for _ in range(4):  # worker start-up and cache warm-up
        next(it)
    t0 = time.perf_counter()
    n = sum(1 for _ in it)
    t = time.perf_counter() - t0
    rows.append({"mode": "DataLoader, 2 workers", "episodes_per_s": n / t, "scenes_per_s": n * scenes_per_episode / t})
    for r in rows:
        print(json.dumps(r))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "render_speed.json").write_text(json.dumps(rows, indent=2))
    cmd = (f"python benchmarks/render_speed.py --bench {args.bench} --episodes {args.episodes} --shots {args.shots} "
           f"--support-size {args.support_size} --out {args.out}")
    lines = ["# On-the-fly rendering speed", "", f"Measured with `{cmd}` ({time.strftime('%Y-%m-%d')}), 2-way "
             f"{args.shots}-shot episodes = {scenes_per_episode} rendered scenes each, "
             f"{ds.scene_size[1]}x{ds.scene_size[0]} scenes.", "",
             "| mode | episodes / s | scenes / s |", "|---|---|---|"]
    lines += [f"| {r['mode']} | {r['episodes_per_s']:.2f} | {r['scenes_per_s']:.1f} |" for r in rows]
    (out / "render_speed.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
