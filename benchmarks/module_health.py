"""Are SCS, GLR and PRE doing anything? Per-module health of a model on real demo episodes, and where Lite0's res4
cells are centred in the input (for the anchor offset).

    python benchmarks/module_health.py --out docs/benchmarks                          # presets at initialisation
    python benchmarks/module_health.py --checkpoint airdet/assets/models/airdet_lite0.safetensors --out ...

For each model: 2-way 5-shot episodes built from the shipped demo set (each query's first class against another),
one training-mode forward and backward each (BatchNorm in batch mode, as in training), the health figures of
``airdet.engine.health`` averaged over the episodes: SCS's share of the RPN input, GLR's shot-weight spread, PRE's
kernel rms, and every module's gradient / weight ratio. Writes module_health.md and .json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from airdet.build import build_model
from airdet.checkpoint import load_checkpoint
from airdet.config import load_config
from airdet.data.dataset import load_coco
from airdet.images import support_tensors
from airdet.engine.health import ModuleHealth
from airdet.images import load_image
from airdet.model.transform import to_unit_float
from airdet.pretrained import DEMO_SET


def demo_episodes(shots: int = 5, count: int = 6) -> list[dict]:
    sup = load_coco(DEMO_SET / "supports" / "instances.json")
    qry = load_coco(DEMO_SET / "queries" / "instances.json")
    cats = sorted(qry.categories)

    def support_set(cat: int):
        anns = sorted(sup.annotations_of_category(sup.category_id(qry.categories[cat])), key=lambda a: a.image_id)
        return [(load_image(sup.image_path(a.image_id)), a.bbox_xyxy) for a in anns[:shots]]

    episodes = []
    for image_id in sorted(qry.images)[:count]:
        anns = qry.annotations_of_image(image_id)
        pos = anns[0].category_id
        neg = cats[(cats.index(pos) + 1) % len(cats)]
        episodes.append({"image": torch.from_numpy(load_image(qry.image_path(image_id))).permute(2, 0, 1),
                         "gt": torch.tensor([a.bbox_xyxy for a in anns if a.category_id == pos]).reshape(-1, 4),
                         "supports": [support_set(pos), support_set(neg)]})
    return episodes


def measure(model, episodes: list[dict], support_size: int, context: int) -> dict[str, float]:
    model.train()
    health = ModuleHealth(model)
    rows = []
    for ep in episodes:
        crops, boxes = zip(*(support_tensors(s, support_size, context) for s in ep["supports"]))
        health.arm()
        model.zero_grad(set_to_none=True)
        protos = model.encode_supports(to_unit_float(torch.stack(crops)), torch.stack(boxes))
        _, losses = model([to_unit_float(ep["image"])], protos, torch.tensor([0, 0]), torch.tensor([0, 1]),
                          [ep["gt"], torch.zeros(0, 4)])
        sum(losses.values()).backward()
        rows.append(health.collect())
    health.close()
    return {k: float(np.mean([r[k] for r in rows if k in r])) for k in rows[0]}


def receptive_field_offsets(model, cells=((10, 10), (15, 20), (20, 30))) -> list[float]:
    """Centroid of |d res4[i, j] / d input| minus 16 * (i, j), per cell, in input pixels (y and x)."""
    model.eval()
    x = torch.rand(1, 3, 480, 640, generator=torch.Generator().manual_seed(0), requires_grad=True)
    res4 = model.backbone(model.transform.normalize(x))["res4"]
    yy, xx = torch.meshgrid(torch.arange(480.0), torch.arange(640.0), indexing="ij")
    offsets = []
    for i, j in cells:
        (g,) = torch.autograd.grad(res4[0, :, i, j].sum(), x, retain_graph=True)
        w = g.abs().sum(1)[0]
        offsets += [float((w * yy).sum() / w.sum()) - 16 * i, float((w * xx).sum() / w.sum()) - 16 * j]
    return offsets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", nargs="*", default=[], help="trained models to measure (default: none)")
    ap.add_argument("--presets", nargs="*", default=["airdet_lite0"], help="presets measured at initialisation")
    ap.add_argument("--init", nargs="*", default=["release", "active"], help="module_init schemes for the presets")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="docs/benchmarks")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    episodes = demo_episodes()
    results = {}
    for preset in args.presets:
        for init in args.init:
            cfg = load_config(preset, [f"model.module_init={init}"])
            results[f"{preset}, init {init} (scs_init_scale {cfg.model.scs_init_scale:g})"] = measure(
                build_model(cfg, seed=0), episodes, cfg.model.input.support_size, cfg.model.input.support_context)
    for path in args.checkpoint:
        model, cfg = load_checkpoint(path)
        results[f"trained: {Path(path).name}"] = measure(model, episodes, cfg.model.input.support_size,
                                                         cfg.model.input.support_context)
    offsets = receptive_field_offsets(build_model(load_config("airdet_lite0"), seed=0))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "module_health.json").write_text(json.dumps({"models": results, "res4_centre_offsets": offsets}, indent=2))
    keys = sorted({k for r in results.values() for k in r})
    cmd = "python benchmarks/module_health.py " + " ".join(
        ([f"--checkpoint {' '.join(args.checkpoint)}"] if args.checkpoint else [])
        + [f"--presets {' '.join(args.presets)}", f"--init {' '.join(args.init)}", f"--threads {args.threads}",
           f"--out {args.out}"])
    lines = ["# Module health", "", f"Measured with `{cmd}` ({time.strftime('%Y-%m-%d')}, "
             f"{time.perf_counter() - t0:.0f} s): mean over {len(episodes)} 2-way 5-shot episodes of the demo set, "
             "one training-mode forward + backward each. Figures as defined in `airdet/engine/health.py`.", "",
             "| figure | " + " | ".join(results) + " |", "|---|" + "---|" * len(results)]
    for k in keys:
        lines.append(f"| {k} | " + " | ".join(f"{r[k]:.3g}" if k in r else "-" for r in results.values()) + " |")
    ys, xs = offsets[0::2], offsets[1::2]
    lines += ["", f"EfficientNet-Lite0 res4 receptive-field centres (gradient centroid) sit at 16 x index + "
              f"{np.mean(ys):.1f} px (y) and + {np.mean(xs):.1f} px (x) on a 640x480 input (cells "
              f"(10,10), (15,20), (20,30)); torchvision's anchors assume + 0."]
    (out / "module_health.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
