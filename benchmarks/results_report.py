"""Turn the raw cells of ``benchmarks/results_grid.py`` into the tables and plots of docs/results.md.

Metrics are pycocotools COCOeval per support group on the first N test images of a set (N given per table), then
mean and standard deviation over the groups. Writes ``OUT/results.json`` (every group's 12 metrics),
``OUT/results_tables.md`` and ``OUT/results_ap_vs_shots.png``.

    python benchmarks/results_report.py --bench /tmp/synth_default --raw /tmp/results_raw --out docs/benchmarks \
        --table-images 40 --curve-images 20
"""
from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from airdet.data.dataset import load_coco
from airdet.evaluation.coco_metrics import coco_metrics
from airdet.images import atomic_write_bytes

SETS = ("indomain_instance", "crossdomain_instance", "indomain_category", "crossdomain_category")
SET_TITLES = {"indomain_instance": "in-domain, instance", "crossdomain_instance": "cross-domain (photos), instance",
              "indomain_category": "in-domain, category", "crossdomain_category": "cross-domain (photos), category"}
METHOD_ORDER = ("airdet_lite0", "arpn_lite0", "template", "features")


def cell_metrics(bench: Path, raw: Path, n_images: int) -> dict:
    """(method, set, shots) -> list over groups of {metric: value}, on the first ``n_images`` test images."""
    out: dict = defaultdict(list)
    gts = {}
    for path in sorted(raw.glob("*/*/k*_g*.json")):
        cell = json.loads(path.read_text())
        split = cell["set"]
        if len(cell["image_ids"]) < n_images:
            continue  # this cell was run on fewer images than the table needs
        if split not in gts:
            test = load_coco(bench / split / "test" / "instances.json")
            keep = set(sorted(test.images)[:n_images])
            gts[split] = (test.subset(keep).to_coco_dict(), sorted(test.categories), sorted(keep))
        gt, ids, keep = gts[split]
        kept = set(keep)
        results = [r for r in cell["results"] if r["image_id"] in kept]
        stats, _, _ = coco_metrics(gt, results, ids, keep)
        stats["detect_ms_per_image"] = 1000 * cell["detect_s"] / len(cell["image_ids"])
        out[(cell["method"], split, int(cell["shots"]))].append((int(cell["group"]), stats))
    return {k: [s for _, s in sorted(v)] for k, v in out.items()}


def mean_std(groups: list[dict], metric: str) -> tuple[float, float]:
    v = np.array([g[metric] for g in groups])
    return float(v.mean()), float(v.std())


def fmt(groups: list[dict], metric: str) -> str:
    m, s = mean_std(groups, metric)
    return f"{m:.2f} ± {s:.2f}"


def methods_in(cells: dict, main_only: bool = False) -> list[str]:
    """The methods present, the four compared ones first; diagnostics (e.g. airdet_lite0_glr_mean) after them."""
    found = {m for m, _, _ in cells}
    return [m for m in METHOD_ORDER if m in found] + ([] if main_only else sorted(found - set(METHOD_ORDER)))


def shot_table(cells: dict, shots: int, n_images: int) -> list[str]:
    lines = [f"### {shots} shots, first {n_images} test images of each set, mean ± std over the support groups", "",
             "| set | method | groups | AP | AP50 | AP75 | APs | detect ms / image |", "|---|---|---|---|---|---|---|---|"]
    for split in SETS:
        for m in methods_in(cells):
            g = cells.get((m, split, shots))
            if not g:
                continue
            lines.append(f"| {SET_TITLES[split]} | {m} | {len(g)} | {fmt(g, 'AP')} | {fmt(g, 'AP50')} | "
                         f"{fmt(g, 'AP75')} | {fmt(g, 'APs')} | {mean_std(g, 'detect_ms_per_image')[0]:.0f} |")
    lines.append("")
    if any(m == "arpn_lite0" for m, _, _ in cells):
        lines += ["Relative AP gain of airdet_lite0 over arpn_lite0 (the issue's bar: at least +20 %):", ""]
        for split in SETS:
            a, b = cells.get(("airdet_lite0", split, shots)), cells.get(("arpn_lite0", split, shots))
            if a and b:
                ma, mb = mean_std(a, "AP")[0], mean_std(b, "AP")[0]
                gain = f"{100 * (ma / mb - 1):+.1f} %" if mb > 0 else "n/a (A-RPN AP is 0)"
                lines.append(f"- {SET_TITLES[split]}: {ma:.2f} vs {mb:.2f} AP, {gain}")
        lines.append("")
    return lines


def curve_table(cells: dict, n_images: int, metric: str = "AP") -> list[str]:
    shots = sorted({k for _, _, k in cells})
    lines = [f"### {metric} against shots, first {n_images} test images, mean ± std over the support groups", "",
             "| set | method | " + " | ".join(f"{k} shots" for k in shots) + " |",
             "|---|---|" + "---|" * len(shots)]
    for split in SETS:
        for m in methods_in(cells, main_only=True):
            row = [fmt(cells[(m, split, k)], metric) + ("" if len(cells[(m, split, k)]) == 5 else
                                                         f" ({len(cells[(m, split, k)])} g)")
                   if (m, split, k) in cells else "-" for k in shots]
            if any(r != "-" for r in row):
                lines.append(f"| {SET_TITLES[split]} | {m} | " + " | ".join(row) + " |")
    return lines + [""]


def plot(cells: dict, path: Path, n_images: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(18, 4.2), sharey=False)
    for ax, split in zip(axes, SETS):
        for m in methods_in(cells, main_only=True):
            ks = sorted(k for mm, s, k in cells if mm == m and s == split)
            if not ks:
                continue
            ms = [mean_std(cells[(m, split, k)], "AP") for k in ks]
            ax.errorbar(ks, [v[0] for v in ms], yerr=[v[1] for v in ms], marker="o", capsize=3, label=m)
        ax.set_title(SET_TITLES[split])
        ax.set_xlabel("shots (K)")
        ax.set_xscale("log")
        ax.set_xticks([1, 2, 3, 5, 10], ["1", "2", "3", "5", "10"])
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"novel AP (first {n_images} test images)")
    axes[0].legend()
    fig.suptitle("Novel-class AP against shots on the synthetic benchmark, mean ± std over support groups")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bench", required=True)
    ap.add_argument("--raw", required=True)
    ap.add_argument("--out", default="docs/benchmarks")
    ap.add_argument("--table-images", type=int, default=40)
    ap.add_argument("--table-shots", type=int, default=3)
    ap.add_argument("--curve-images", type=int, default=20)
    args = ap.parse_args()
    bench, raw, out = Path(args.bench), Path(args.raw), Path(args.out)
    table = cell_metrics(bench, raw, args.table_images)
    curve = cell_metrics(bench, raw, args.curve_images)
    lines = shot_table({k: v for k, v in table.items() if k[2] == args.table_shots}, args.table_shots,
                       args.table_images)
    lines += curve_table(curve, args.curve_images, "AP") + curve_table(curve, args.curve_images, "AP50")
    # The same 3-shot comparison on the curves' images, where the inference-time diagnostics were run.
    lines += shot_table({k: v for k, v in curve.items() if k[2] == args.table_shots}, args.table_shots,
                        args.curve_images)
    atomic_write_bytes(out / "results_tables.md", "\n".join(lines).encode())
    blob = {"table_images": args.table_images, "curve_images": args.curve_images,
            "table": {f"{m}/{s}/{k}": g for (m, s, k), g in table.items()},
            "curve": {f"{m}/{s}/{k}": g for (m, s, k), g in curve.items()}}
    atomic_write_bytes(out / "results.json", json.dumps(blob, indent=1).encode())
    plot(curve, out / "results_ap_vs_shots.png", args.curve_images)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
