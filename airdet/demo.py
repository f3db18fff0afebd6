"""`airdet demo`: the shipped model on the shipped demo set, offline.

It registers the demo's novel classes (never seen in training) from the first ``shots`` support images of each,
detects them in every demo query, writes annotated images, and scores the detections with pycocotools: per-class
AP50, overall AP / AP50, and the time per image.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .data.dataset import load_coco
from .io import atomic_write_bytes, load_image
from .pretrained import DEMO_SET


def run_demo(checkpoint: str | Path | None = None, demo_dir: str | Path = DEMO_SET, out_dir: str | Path = "outputs/demo",
             shots: int = 3, device: str = "cpu", draw_threshold: float = 0.3, verbose: bool = True) -> dict:
    """Run the demo; returns ``{"ap50", "ap", "ap50_per_class", "ms_per_image", ...}``.

    Args:
        checkpoint: a model file; default the shipped ``airdet_lite0``.
        demo_dir: a folder with ``supports/instances.json`` and ``queries/instances.json`` (COCO format).
        out_dir: where the annotated queries and ``demo_results.json`` go.
        shots: support images per class (the first ones of each class in the support file).
        device: torch device.
        draw_threshold: score above which a detection is drawn (AP uses every detection above 0.05).
        verbose: print progress and the table.
    """
    from .api import Detector
    from .engine.evaluate import coco_metrics, per_class_ap
    from .pretrained import pretrained_path
    from .visualize import draw_detections

    say = print if verbose else (lambda *a, **k: None)
    demo = Path(demo_dir)
    supports = load_coco(demo / "supports" / "instances.json")
    queries = load_coco(demo / "queries" / "instances.json")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = Path(checkpoint) if checkpoint else pretrained_path("airdet_lite0")
    det = Detector.from_checkpoint(path, device=device)
    say(f"[airdet demo] model {path.name} ({det.config.name}); classes never seen in training: "
        f"{', '.join(queries.categories.values())}")
    t0 = time.perf_counter()
    for c, name in supports.categories.items():
        anns = sorted(supports.annotations_of_category(c), key=lambda a: a.image_id)[:shots]
        if len(anns) < shots:
            raise ValueError(f"the demo set has {len(anns)} support images of {name!r}, fewer than --shots {shots}")
        det.add_class(name, [load_image(supports.image_path(a.image_id)) for a in anns], [a.bbox_xyxy for a in anns])
    t_add = (time.perf_counter() - t0) / len(supports.categories)
    say(f"[airdet demo] registered {len(det.classes)} classes from {shots} shots each ({t_add * 1000:.0f} ms per class)")
    name_to_id = {n: c for c, n in queries.categories.items()}
    results, times = [], []
    for image_id in sorted(queries.images):
        image = load_image(queries.image_path(image_id))
        t0 = time.perf_counter()
        dets = det.detect(image, score_threshold=0.05)
        times.append(time.perf_counter() - t0)
        for box, score, name in zip(dets.boxes_xyxy.tolist(), dets.scores.tolist(), dets.names):
            results.append({"image_id": image_id, "category_id": name_to_id[name],
                            "bbox": [box[0], box[1], box[2] - box[0], box[3] - box[1]], "score": float(score)})
        draw_detections(image, dets, min_score=draw_threshold).save(out / queries.images[image_id].file_name,
                                                                     quality=90)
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
    say(f"\n[airdet demo] {ms:.0f} ms per image ({len(cat_ids)} classes, {device}, after the first image); "
        f"annotated images and demo_results.json in {out}")
    return summary
