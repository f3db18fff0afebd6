"""False positives on object-free photos: register the in-domain instance set's classes (3 shots each, its first
support group), detect them on background photographs that hold none of them, count the boxes at or above a score.

    python benchmarks/background_false_positives.py --bench ~/.cache/airdet/synth_default_val --out docs/benchmarks
    python benchmarks/background_false_positives.py ... --checkpoint RUN.safetensors --set model.input.min_size_test=720

Photos: 640x480 crops of the benchmark's background pool (KDE / GNOME wallpapers and scikit-image's photos, the
backgrounds every benchmark scene is composed on), drawn with a fixed seed, with no object pasted. A robot sees such
views most of the time; each box on them is a false alarm. Training composes its scenes on that same pool, so
``--photo-dir`` measures on photographs no training scene was composed on as well, e.g. MATE's wallpapers (GPL
photographs, used here and never committed: ``apt-get install mate-backgrounds``):

    python benchmarks/background_false_positives.py --bench B --photo-dir /usr/share/backgrounds/mate

``--calibrate N`` first calibrates the classes against N other crops of the same source (another seed: frames of
the same place, as an operator would give them; ``calibrate(background=..., rate=--rate)``, scores calibrated);
with ``--calibrate-dir DIR`` (``pool``: the benchmark's pool) the frames come from another place, which measures
whether a calibration made in one place holds in the next; ``--calibrate-shots`` calibrates against the frames
the classes' shots were boxed in, their objects left out (``calibrate(background=..., ignore=...)``: what an
operator has without giving any more frames),
and ``--recall-images M`` measures what that costs: the share of the in-domain test set's boxes (first M images,
the same classes) found at >= 0.3 and IoU >= 0.5, with and without the calibration.

Writes background_false_positives.md and .json (the name gets the checkpoint's stem, the photo folder, the
calibration and the overrides when given).
"""
from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path

import numpy as np
import torch

from airdet import Detector
from airdet.classes.coco import coco_shots
from airdet.data.dataset import load_coco
from airdet.images import load_image
from airdet.synth.scenes import background_crop
from airdet.synth.sources import photo_backgrounds, skimage_backgrounds, wallpaper_backgrounds

THRESHOLDS = (0.3, 0.5, 0.7)
CALIBRATION_SEED = 7  # the calibration frames' crops; the measured photos use the default seed


def box_recall(det: Detector, set_dir: Path, images: int, threshold: float = 0.3) -> float:
    """Share of the set's non-crowd test boxes (first ``images`` images) that a detection of their class scoring
    >= ``threshold`` covers at IoU >= 0.5."""
    from torchvision.ops import box_iou

    test = load_coco(set_dir / "test" / "instances.json")
    hits = total = 0
    for image_id in sorted(test.images)[:images]:
        anns = [a for a in test.annotations_of_image(image_id) if not a.iscrowd]
        if not anns:
            continue
        d = det.detect(load_image(test.image_path(image_id)), score_threshold=threshold)
        names = d.names
        for a in anns:
            mine = [i for i, n in enumerate(names) if n == test.categories[a.category_id]]
            total += 1
            if mine:
                iou = box_iou(torch.tensor([a.bbox_xyxy]), torch.from_numpy(d.boxes_xyxy[mine]).float())
                hits += int(iou.max() >= 0.5)
    return hits / max(total, 1)


def background_photos(count: int, seed: int = 2026, photo_dir: Path | None = None) -> list[np.ndarray]:
    if photo_dir is None:
        pool = skimage_backgrounds() + wallpaper_backgrounds()
    else:
        pool = photo_backgrounds(photo_dir)
        if not pool:
            raise SystemExit(f"--photo-dir {photo_dir}: no .jpg/.png/.webp photographs over 50 kB in it")
    rng = np.random.default_rng(seed)
    return [background_crop(rng, pool, 480, 640) for _ in range(count)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True, help="a built default benchmark")
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped airdet_lite0")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="model config overrides")
    ap.add_argument("--photos", type=int, default=60)
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--photo-dir", type=Path, default=None,
                    help="crop the photos from the photographs in this folder instead of the benchmark's pool")
    ap.add_argument("--calibrate", type=int, default=0, metavar="N",
                    help="calibrate the classes against N other crops of the photo source first")
    ap.add_argument("--calibrate-dir", default=None, metavar="DIR",
                    help="--calibrate's frames from this folder ('pool': the benchmark's pool) instead of the "
                         "photo source: a calibration made in another place")
    ap.add_argument("--calibrate-shots", action="store_true",
                    help="calibrate against the shots' own frames, their annotated objects left out")
    ap.add_argument("--rate", type=float, default=0.2, help="--calibrate's false alarms per frame per class")
    ap.add_argument("--recall-images", type=int, default=0, metavar="M",
                    help="also measure recall at 0.3 on the in-domain test set's first M images")
    ap.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    overrides = args.set or None
    det = (Detector.from_checkpoint(args.checkpoint, overrides=overrides) if args.checkpoint
           else Detector.from_pretrained(overrides=overrides))
    sup = args.bench / "indomain_instance" / "supports"
    shot_frames: list[Path] = []
    for name, paths, boxes in coco_shots(sup / "instances.json", sup, args.shots):
        det.add_class(name, paths, boxes)
        shot_frames += [Path(p) for p in paths]
    photos = background_photos(args.photos, photo_dir=args.photo_dir)
    recall = {}
    if args.recall_images:
        recall["raw"] = box_recall(det, args.bench / "indomain_instance", args.recall_images)
    if args.calibrate_shots:
        shots = load_coco(sup / "instances.json")
        by_file = {Path(shots.image_path(i)).name: i for i in shots.images}
        objects = [[a.bbox_xyxy for a in shots.annotations_of_image(by_file[f.name])] for f in shot_frames]
        det.calibrate(background=shot_frames, rate=args.rate, ignore=objects)
        det.set_calibrated_scores(True)
        if args.recall_images:
            recall["calibrated"] = box_recall(det, args.bench / "indomain_instance", args.recall_images)
    elif args.calibrate:
        where = args.photo_dir if args.calibrate_dir is None else (
            None if args.calibrate_dir == "pool" else Path(args.calibrate_dir))
        frames = background_photos(args.calibrate, seed=CALIBRATION_SEED, photo_dir=where)
        det.calibrate(background=frames, rate=args.rate)
        det.set_calibrated_scores(True)
        if args.recall_images:
            recall["calibrated"] = box_recall(det, args.bench / "indomain_instance", args.recall_images)
    counts = {t: [] for t in THRESHOLDS}
    top = []
    by_class: dict[str, int] = {}  # boxes >= the lowest threshold, per registered class
    with torch.no_grad():
        for photo in photos:
            d = det.detect(photo, score_threshold=min(THRESHOLDS))
            for name in d.names:
                by_class[name] = by_class.get(name, 0) + 1
            for t in THRESHOLDS:
                counts[t].append(int((d.scores >= t).sum()))
            top.append(float(d.scores.max()) if len(d.scores) else 0.0)
    result = {"date": time.strftime("%Y-%m-%d"), "model": det.model_name, "overrides": args.set,
              "photo_source": str(args.photo_dir) if args.photo_dir else "the benchmark's background pool",
              "classes": len(det.classes), "shots": args.shots, "photos": len(photos),
              "boxes_per_photo": {str(t): float(np.mean(c)) for t, c in counts.items()},
              "photos_with_a_box": {str(t): float(np.mean([n > 0 for n in c])) for t, c in counts.items()},
              "top_score_median": float(np.median(top)),
              "boxes_by_class": dict(sorted(by_class.items(), key=lambda kv: -kv[1])),
              "calibration": ({"frames": len(shot_frames), "rate": args.rate, "source": "the shots' frames"}
                              if args.calibrate_shots else
                              {"frames": args.calibrate, "rate": args.rate,
                               "source": args.calibrate_dir or "the photo source"} if args.calibrate else None),
              "recall_at_0.3": recall or None, "recall_images": args.recall_images or None,
              "wall_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps(result), flush=True)
    tag = f"_{args.checkpoint.stem}" if args.checkpoint else ""
    tag += f"_{args.photo_dir.name}" if args.photo_dir else ""
    tag += f"_calibrated{args.calibrate}-{args.rate:g}" if args.calibrate else ""
    tag += f"-on-{Path(args.calibrate_dir).name}" if args.calibrate and args.calibrate_dir else ""
    tag += f"_calibrated-on-shots-{args.rate:g}" if args.calibrate_shots else ""
    for o in args.set:  # e.g. model.head.cross_class_nms=0.5 -> _cross_class_nms-0.5
        key, _, value = o.partition("=")
        tag += "_" + re.sub(r"[^A-Za-z0-9_.]+", "-", f"{key.split('.')[-1]}-{value}")
    args.out.mkdir(parents=True, exist_ok=True)
    stem = f"background_false_positives{tag}"
    (args.out / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    cmd = (f"python benchmarks/background_false_positives.py --bench {args.bench} --photos {args.photos}"
           + (f" --checkpoint {args.checkpoint}" if args.checkpoint else "")
           + (f" --photo-dir {args.photo_dir}" if args.photo_dir else "")
           + (f" --calibrate {args.calibrate} --rate {args.rate:g}" if args.calibrate else "")
           + (f" --calibrate-dir {args.calibrate_dir}" if args.calibrate and args.calibrate_dir else "")
           + (f" --calibrate-shots --rate {args.rate:g}" if args.calibrate_shots else "")
           + (f" --recall-images {args.recall_images}" if args.recall_images else "")
           + "".join(f" --set {s}" for s in args.set) + f" --out {args.out}")
    lines = ["# False positives on object-free photos", "",
             f"Measured with `{cmd}` ({result['date']}, {result['wall_s']:.0f} s): {result['model']}, "
             f"{result['classes']} classes registered ({args.shots} shots each), {len(photos)} photos "
             f"(640x480 crops of {result['photo_source']}) holding none of them.", "",
             "| score >= | boxes per photo | photos with a box |", "|---|---|---|"]
    for t in THRESHOLDS:
        lines.append(f"| {t} | {result['boxes_per_photo'][str(t)]:.2f} | "
                     f"{100 * result['photos_with_a_box'][str(t)]:.0f} % |")
    lines += ["", f"Median of each photo's top score: {result['top_score_median']:.2f}."]
    if args.calibrate_shots:
        lines += ["", f"Scores calibrated first against the {len(shot_frames)} frames the shots were boxed in, "
                  f"their objects left out (`calibrate(background=..., ignore=..., rate={args.rate:g})`)."]
    elif args.calibrate:
        source = "the same source" if args.calibrate_dir is None else (
            "the benchmark's pool" if args.calibrate_dir == "pool" else args.calibrate_dir)
        lines += ["", f"Scores calibrated first against {args.calibrate} other crops of {source} "
                  f"(`calibrate(background=..., rate={args.rate:g})`)."]
    if recall:
        lines += ["", "Recall at >= 0.3 (IoU >= 0.5) on the in-domain test set's first "
                  f"{args.recall_images} images: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in recall.items())
                  + "."]
    total = sum(by_class.values())
    if total:
        worst = list(result["boxes_by_class"].items())[:3]
        share = sum(n for _, n in worst) / total
        lines += ["", f"Boxes >= {min(THRESHOLDS)} by class: {len(by_class)} of the {len(det.classes)} classes raise "
                  f"any; the three that raise most ({', '.join(f'{k}: {n}' for k, n in worst)}) raise "
                  f"{100 * share:.0f} % of the {total}."]
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
