"""`airdet demo`: the shipped model on the shipped demo set, offline.

It registers the demo's novel classes (never seen in training) from the first ``shots`` support images of each,
detects them in every demo query, writes annotated images, and scores the detections with pycocotools (the
evaluation protocol's ``run_group`` and ``coco_metrics``): per-class AP50, overall AP / AP50, and the time per image.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .defaults import EVAL_SCORE_THRESHOLD, PROFILES, SCORE_THRESHOLD
from .data.dataset import DatasetError, load_coco
from .data.support import SupportShot
from .images import atomic_write_bytes
from .pretrained import DEMO_SET

# AP is computed on every detection down to EVAL_SCORE_THRESHOLD (airdet.defaults says why); the drawing threshold
# only decides what the annotated images show.


def run_demo(checkpoint: str | Path | None = None, demo_dir: str | Path = DEMO_SET,
             out_dir: str | Path = "outputs/demo", shots: int = 3, device: str = "cpu",
             score_threshold: float = SCORE_THRESHOLD, verbose: bool = True, overrides: list[str] | None = None,
             engine: str = "torch", onnx_dir: str | Path | None = None, profile: str | None = None) -> dict:
    """Run the demo; returns ``{"ap50", "ap", "ap50_per_class", "ms_per_image", ...}``.

    Args:
        checkpoint: a model file; default the shipped ``airdet_lite0``.
        demo_dir: a folder with ``supports/instances.json`` and ``queries/instances.json`` (COCO format).
        out_dir: where the annotated queries and ``demo_results.json`` go.
        shots: support images per class (the first ones of each class in the support file).
        device: torch device.
        score_threshold: detections scoring at least this are drawn (AP uses every detection down to 0.05).
        verbose: print progress and the table.
        overrides: model config overrides (inference settings, e.g. ``model.proposals=shared``).
        engine, onnx_dir: what runs detection (``Detector``'s arguments).
        profile: a named setting (``airdet.defaults.PROFILES``), applied before ``overrides``; None: the model's
            config.
    """
    from .api import Detector
    from .evaluation.coco_metrics import coco_metrics, per_class_ap
    from .evaluation.evaluate import EvalConfig, run_group
    from .pretrained import pretrained_path
    from .structures import check_score_threshold
    from .visualize import draw_detections

    check_score_threshold(score_threshold)
    say = print if verbose else (lambda *a, **k: None)
    demo = Path(demo_dir)
    supports = load_coco(demo / "supports" / "instances.json")
    queries = load_coco(demo / "queries" / "instances.json")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = Path(checkpoint) if checkpoint else pretrained_path("airdet_lite0")
    if profile is not None and profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose from {sorted(PROFILES)}")
    # a profile is config overrides, applied before the given ones (which win), as the shell's --profile and --set
    overrides = [*(PROFILES[profile] if profile else ()), *(overrides or [])] or None
    det = Detector.from_checkpoint(path, device=device, overrides=overrides, engine=engine, onnx_dir=onnx_dir)
    say(f"[airdet demo] model {path.name} ({det.config.name}); classes never seen in training: "
        f"{', '.join(queries.categories.values())}")
    plan = {}  # query category id -> the first `shots` support boxes of that class
    for c, name in queries.categories.items():
        anns = sorted(supports.annotations_of_category(supports.category_id(name)), key=lambda a: a.image_id)[:shots]
        if len(anns) < shots:
            raise DatasetError(f"the demo set has {len(anns)} support images of {name!r}, fewer than --shots {shots}")
        plan[c] = [SupportShot(a.image_id, a.bbox_xyxy, a.id) for a in anns]
    times = []

    def draw(image_id: int, image: np.ndarray, dets, seconds: float) -> None:
        times.append(seconds)
        draw_detections(image, dets, score_threshold=score_threshold).save(
            out / queries.images[image_id].file_name, quality=90)

    say(f"[airdet demo] registering {len(plan)} classes from {shots} shots each, then detecting in "
        f"{len(queries.images)} images")
    results, _, t_register = run_group(det, queries, supports, plan, EvalConfig(score_threshold=EVAL_SCORE_THRESHOLD),
                                       progress=verbose, on_image=draw)
    t_add = t_register / len(plan)
    cat_ids = sorted(queries.categories)
    stats, _, ev = coco_metrics(queries.to_coco_dict(), results, cat_ids, sorted(queries.images))
    per_class = per_class_ap(ev, iou_index=0) if ev is not None else {c: 0.0 for c in cat_ids}
    ms = 1000 * float(np.mean(times[1:] if len(times) > 1 else times))  # the first call pays one-off set-up
    summary = {"model": str(path), "shots": shots, "queries": len(queries.images), "ap": stats["AP"],
               "ap50": stats["AP50"], "ap75": stats["AP75"],
               "ap50_per_class": {queries.categories[c]: v for c, v in per_class.items()},
               "ms_per_image": ms, "ms_per_class_registration": t_add * 1000, "classes": len(cat_ids)}
    atomic_write_bytes(out / "demo_results.json", json.dumps(summary, indent=2).encode())
    width = max(len(n) for n in summary["ap50_per_class"])
    say(f"\n{'class':<{width}}  AP50")
    for name, v in summary["ap50_per_class"].items():
        say(f"{name:<{width}}  {v:5.1f}")
    say(f"{'all (mean)':<{width}}  {stats['AP50']:5.1f}   (AP {stats['AP']:.1f}, AP75 {stats['AP75']:.1f})")
    say(f"\nAP50: average precision (COCO, pycocotools) at box IoU >= 0.5, in percent (0-100; 100 = every object "
        f"found, ranked above every false detection); AP averages IoU 0.5-0.95. AP uses every detection scoring "
        f">= {EVAL_SCORE_THRESHOLD}; the images show only those >= {score_threshold}.")
    say(f"[airdet demo] {ms:.0f} ms per image ({len(cat_ids)} classes, {device}, after the first image), "
        f"{t_add * 1000:.0f} ms per class registration; annotated images and demo_results.json in {out}")
    return summary
