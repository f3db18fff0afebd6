"""Where a heads-only training step over the feature cache spends its time: torch.profiler over real cached
episodes, forward + backward + optimizer step, one thread, per model stage and per operator.

    python benchmarks/train_profile_cached.py --bench ~/.cache/airdet/synth_default_val --out docs/benchmarks

The cache of configs/synthetic_airdet_lite0_cached.yaml must exist under --cache (a training run builds it). Stages
are the model's record_function labels (airdet.fusion, airdet.rpn, airdet.pooling, airdet.head) plus the support
encoding, the backward pass and the optimizer step; the forward stages are their CPU time including children.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile, record_function

STAGES = ("episode.load", "episode.supports", "airdet.fusion", "airdet.rpn", "airdet.pooling", "airdet.head",
          "step.backward", "step.optimizer")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bench", required=True)
    p.add_argument("--cache", default="~/.cache/airdet/features")
    p.add_argument("--config", default="configs/synthetic_airdet_lite0_cached.yaml")
    p.add_argument("--overrides", nargs="*", default=[])
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--out", default="docs/benchmarks")
    p.add_argument("--name", default="train_profile_cached")
    args = p.parse_args()
    torch.set_num_threads(1)

    from airdet.build import build_model
    from airdet.config import load_config
    from airdet.engine.feature_cache import CachedEpisodes, cache_spec, cached_inputs, collate_cached
    from airdet.engine.optim import build_optimizer

    cfg = load_config(args.config, [f"data.synthetic={args.bench}", f"data.feature_cache={args.cache}",
                                    *args.overrides])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        model = build_model(cfg.model, seed=0)
    spec = cache_spec(cfg, model.backbone)
    folder = Path(args.cache).expanduser() / spec.key()
    if not (folder / "manifest.json").is_file():
        raise SystemExit(f"no feature cache at {folder}: run a training of {args.config} first (it builds it)")
    episodes = CachedEpisodes(folder, cfg.data.shots, cfg.data.ways, 0)
    t = cfg.train
    opt = build_optimizer(model, t.lr, t.momentum, t.weight_decay, t.head_lr_mult, t.early_backbone_lr_mult,
                          t.optimizer, t.head_modules, t.adam_beta2)
    model.train()

    def step(i: int) -> None:
        with record_function("episode.load"):
            inputs = cached_inputs(collate_cached([episodes[(i % len(episodes), i)]]))
        with record_function("episode.supports"):
            kernels = {lv: inputs["kernels"][lv] for lv in model.fusion.levels}
            protos = model.encode_support_features(kernels, inputs["support_res4"], inputs["crop_boxes"],
                                                   t.support_res5_grad)
        _, losses = model.forward_features(inputs["feats"], inputs["image_sizes"], inputs["box_scales"], protos,
                                           inputs["query_index"], inputs["labels"], inputs["gt_boxes"])
        opt.zero_grad(set_to_none=True)
        with record_function("step.backward"):
            sum(losses.values()).backward()
        with record_function("step.optimizer"):
            opt.step()

    for i in range(args.warmup):
        step(i)
    t0 = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(args.warmup, args.warmup + args.steps):
            step(i)
    wall = (time.perf_counter() - t0) / args.steps
    events = prof.key_averages()
    by_name = {e.key: e for e in events}
    stages = {s: by_name[s].cpu_time_total / 1e3 / args.steps for s in STAGES if s in by_name}
    ops = sorted((e for e in events if not e.key.startswith(("airdet.", "episode.", "step.", "ProfilerStep"))),
                 key=lambda e: e.self_cpu_time_total, reverse=True)[:15]
    top = [{"op": e.key, "self_ms": e.self_cpu_time_total / 1e3 / args.steps, "calls": e.count / args.steps}
           for e in ops]
    result = {"config": args.config, "overrides": args.overrides, "steps": args.steps, "ms_per_step": wall * 1e3,
              "stages_ms": stages, "top_ops": top}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.name}.json").write_text(json.dumps(result, indent=2))
    lines = [f"# Where a cached training step goes ({args.config})", "",
             f"`python benchmarks/train_profile_cached.py --bench BENCH --out {args.out}"
             + (f" --overrides {' '.join(args.overrides)}" if args.overrides else "") + f"`: {args.steps} steps "
             f"after {args.warmup} warm-up steps, one thread, under torch.profiler (which adds its own overhead). "
             f"**{wall * 1e3:.0f} ms per step** ({1 / wall:.2f} episodes/s).", "",
             "| stage | ms per step | share |", "|---|---|---|"]
    lines += [f"| {s} | {ms:.0f} | {100 * ms / (wall * 1e3):.0f} % |" for s, ms in stages.items()]
    lines += ["", "Operators by self time:", "", "| operator | self ms per step | calls per step |", "|---|---|---|"]
    lines += [f"| `{o['op']}` | {o['self_ms']:.1f} | {o['calls']:.0f} |" for o in top]
    (out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
