"""Plot the loss curves of training runs from their metrics.jsonl logs (smoothed over 5 logged records).

    python benchmarks/plot_training.py --runs airdet_lite0=docs/benchmarks/train_airdet_lite0.jsonl \
        arpn_lite0=docs/benchmarks/train_arpn_lite0.jsonl --out docs/img/training_losses.png
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

KEYS = ("total_loss", "loss_rpn_cls", "loss_cls", "loss_box_reg")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", nargs="+", required=True, help="label=path/to/metrics.jsonl")
    ap.add_argument("--out", required=True)
    ap.add_argument("--smooth", type=int, default=5)
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(KEYS), figsize=(16, 3.6))
    for spec in args.runs:
        label, path = spec.split("=", 1)
        recs = [json.loads(x) for x in Path(path).read_text().splitlines() if x.strip()]
        recs = [r for r in recs if "total_loss" in r]
        it = np.array([r["iteration"] for r in recs])
        for ax, k in zip(axes, KEYS):
            v = np.array([r[k] for r in recs])
            w = min(args.smooth, len(v))
            sm = np.convolve(v, np.ones(w) / w, mode="valid")
            ax.plot(it[w - 1:], sm, label=label)
    for ax, k in zip(axes, KEYS):
        ax.set_title(k)
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
