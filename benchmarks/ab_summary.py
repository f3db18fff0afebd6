"""Tables for docs/results.md from evaluation reports and training logs: AP / AP50 / AP75 mean ± std over the
support groups per set, the relative AP of each model over a baseline, and each run's module health at its end.

    python benchmarks/ab_summary.py --eval airdet=RUNS/eval/airdet_s0 arpn=RUNS/eval/arpn_s0 --baseline arpn \
        --runs airdet=RUNS/airdet_s0 arpn=RUNS/arpn_s0 --shots 3
    python benchmarks/ab_summary.py --seeds airdet=RUNS/eval/airdet_s0,RUNS/eval/airdet_s1 \
        arpn=RUNS/eval/arpn_s0,RUNS/eval/arpn_s1 --baseline arpn

``--seeds``: per set, the mean over training seeds of each seed's mean over support groups, with both spreads:
the std over training seeds (of the per-seed means) and the support-group std (mean over seeds of each seed's).
"""
from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

HEALTH = ("scs_share", "scs_scale", "glr_weight_spread", "glr_weight_max", "pre_kernel_rms", "grad_ratio/fusion",
          "grad_ratio/rpn", "grad_ratio/aggregator", "grad_ratio/classifier", "grad_ratio/pre", "grad_ratio/box_mlp")


def pairs(items: list[str]) -> dict[str, Path]:
    return {k: Path(v) for k, v in (item.split("=", 1) for item in items)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--eval", nargs="+", default=[], help="NAME=DIR with one report.json per set below it")
    p.add_argument("--baseline", help="NAME of the model the relative AP is against")
    p.add_argument("--runs", nargs="*", default=[], help="NAME=RUN_DIR with a metrics.jsonl")
    p.add_argument("--shots", default="3")
    p.add_argument("--seeds", nargs="*", default=[], help="NAME=DIR,DIR,... one eval folder per training seed")
    args = p.parse_args()
    if args.seeds:
        seed_table(args)
        return
    evals = pairs(args.eval)
    table: dict[tuple[str, str], dict] = {}
    print("| set | model | images | groups | AP | AP50 | AP75 | detect ms / image (1 thread) |")
    print("|---|---|---|---|---|---|---|---|")
    sets = sorted({r.parent.name for d in evals.values() for r in d.glob("*/report.json")})
    for s in sets:
        for name, d in evals.items():
            f = d / s / "report.json"
            if not f.is_file():
                continue
            r = json.loads(f.read_text())
            k = r["shots"][args.shots]
            m, sd = k["mean"], k["std"]
            table[(s, name)] = m
            print(f"| {s} | {name} | {r['num_test_images']} | {len(k['groups'])} | {m['AP']:.2f} ± {sd['AP']:.2f} | "
                  f"{m['AP50']:.2f} ± {sd['AP50']:.2f} | {m['AP75']:.2f} ± {sd['AP75']:.2f} | "
                  f"{r['timing']['detect_ms_per_image']:.0f} |")
    if args.baseline:
        print()
        for (s, name), m in sorted(table.items()):
            base = table.get((s, args.baseline))
            if name != args.baseline and base and base["AP"] > 0:
                print(f"- {s}: {name} {m['AP']:.2f} vs {args.baseline} {base['AP']:.2f} AP, "
                      f"{100 * (m['AP'] / base['AP'] - 1):+.1f} %")
    runs = pairs(args.runs)
    if runs:
        print()
        print("| run | iterations | " + " | ".join(HEALTH) + " | loss_cls (last 5 logs) |")
        print("|---|---|" + "---|" * len(HEALTH) + "---|")
        for name, d in runs.items():
            log = [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines()]
            last = log[-1]
            cls = sum(x["loss_cls"] for x in log[-5:]) / len(log[-5:])
            cells = [f"{last[h]:.3g}" if h in last else "-" for h in HEALTH]
            print(f"| {name} | {last['iteration']} | " + " | ".join(cells) + f" | {cls:.3f} |")


def seed_table(args: argparse.Namespace) -> None:
    models = {k: [Path(d) for d in v.split(",")] for k, v in (item.split("=", 1) for item in args.seeds)}
    sets = sorted({r.parent.name for ds in models.values() for d in ds for r in d.glob("*/report.json")})
    print("| set | model | seeds | images | groups | AP | AP50 | AP75 | AP: seed std | AP: group std (mean) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    means: dict[tuple[str, str], float] = {}
    for s in sets:
        for name, dirs in models.items():
            reports = [json.loads((d / s / "report.json").read_text()) for d in dirs if (d / s / "report.json").is_file()]
            if len(reports) < len(dirs):
                continue  # a seed not evaluated on this set: no mean over seeds
            ks = [r["shots"][args.shots] for r in reports]
            avg = {m: statistics.mean(k["mean"][m] for k in ks) for m in ("AP", "AP50", "AP75")}
            seed_sd = statistics.stdev(k["mean"]["AP"] for k in ks) if len(ks) > 1 else 0.0
            group_sd = statistics.mean(k["std"]["AP"] for k in ks)
            means[(s, name)] = avg["AP"]
            print(f"| {s} | {name} | {len(ks)} | {reports[0]['num_test_images']} | {len(ks[0]['groups'])} | "
                  f"{avg['AP']:.2f} | {avg['AP50']:.2f} | {avg['AP75']:.2f} | {seed_sd:.2f} | {group_sd:.2f} |")
    if args.baseline:
        print()
        for (s, name), ap in sorted(means.items()):
            base = means.get((s, args.baseline))
            if name != args.baseline and base:
                print(f"- {s}: {name} {ap:.2f} vs {args.baseline} {base:.2f} AP (mean over seeds), "
                      f"{100 * (ap / base - 1):+.1f} %")


if __name__ == "__main__":
    main()
