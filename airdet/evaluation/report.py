"""An evaluation report's files: JSON, a Markdown table (mean +/- std over support groups), AP-vs-shots and PR plots."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..images import atomic_write_bytes


def report_markdown(report: dict, title: str = "Few-shot evaluation") -> str:
    """Mean +/- std over groups per shot count, then per-class AP."""
    lines = [f"# {title}", "", f"Dataset `{report['dataset']}`, {report['num_test_images']} test images, "
             f"{len(report['classes'])} classes, {len(report['seeds'])} support groups per shot count.", ""]
    if report["skipped"]:
        lines += ["Skipped while loading: " + ", ".join(f"{n} {r}" for r, n in report["skipped"].items()), ""]
    cols = ("AP", "AP50", "AP75", "APs", "APm", "APl", "APnear", "AR1", "AR10", "AR100")
    lines += ["| shots | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for k, res in sorted(report["shots"].items(), key=lambda kv: int(kv[0])):
        lines.append(f"| {k} | " + " | ".join(f"{res['mean'][m]:.2f} ± {res['std'][m]:.2f}" for m in cols) + " |")
    lines += ["", "Per-class AP (mean over groups):", "", "| class | " + " | ".join(
        f"{k}-shot" for k in sorted(report["shots"], key=int)) + " |", "|---|" + "---|" * len(report["shots"])]
    for c, name in report["classes"].items():
        lines.append(f"| {name} | " + " | ".join(f"{report['shots'][k]['per_class_ap_mean'][c]:.2f}"
                                                  for k in sorted(report["shots"], key=int)) + " |")
    t = report["timing"]
    lines += ["", f"Detection {t['detect_ms_per_image']:.1f} ms per image; evaluator overhead "
              f"{t['overhead_ms_per_image']:.1f} ms per image (loading, registering supports, COCOeval)."]
    return "\n".join(lines) + "\n"


def plot_ap_vs_shots(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = sorted(report["shots"], key=int)
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    for m in ("AP", "AP50"):
        mean = [report["shots"][k]["mean"][m] for k in ks]
        std = [report["shots"][k]["std"][m] for k in ks]
        ax.errorbar([int(k) for k in ks], mean, yerr=std, marker="o", capsize=3, label=m)
    ax.set_xlabel("shots (K)")
    ax.set_ylabel("novel-class metric (%)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_pr_curves(report: dict, path: Path) -> None:
    """Precision-recall at IoU 0.5 per class, averaged over the groups of the largest shot count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = max(report["shots"], key=int)
    groups = report["shots"][k]["groups"]
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    recall = np.linspace(0, 1, 101)
    for c, name in report["classes"].items():
        ax.plot(recall, np.mean([g["pr50"][c] for g in groups], axis=0), label=name)
    ax.set_title(f"{k}-shot, mean of {len(groups)} groups", fontsize=8)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision (IoU 0.5)")
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(report: dict, out_dir: str | Path, title: str = "Few-shot evaluation") -> list[Path]:
    """report.json, report.md and ap_vs_shots.png under out_dir (each written atomically)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "report.json", json.dumps(report, indent=2, default=str).encode())
    atomic_write_bytes(out / "report.md", report_markdown(report, title).encode())
    paths = [out / "report.json", out / "report.md"]
    if report["shots"]:
        plot_ap_vs_shots(report, out / "ap_vs_shots.png")
        plot_pr_curves(report, out / "pr_curves.png")
        paths += [out / "ap_vs_shots.png", out / "pr_curves.png"]
    return paths
