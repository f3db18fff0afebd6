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
 Writes background_false_positives.md and .json (the
name gets the checkpoint's stem and the overrides when given).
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
from airdet.bank_tools import coco_shots
from airdet.synth.scenes import background_crop
from airdet.synth.sources import skimage_backgrounds, wallpaper_backgrounds

THRESHOLDS = (0.3, 0.5, 0.7)


def background_photos(count: int, seed: int = 2026, photo_dir: Path | None = None) -> list[np.ndarray]:
    if photo_dir is None:
        pool = skimage_backgrounds() + wallpaper_backgrounds()
    else:
        pool = [("file", str(p)) for p in sorted(photo_dir.rglob("*"))
                if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".webp") and p.stat().st_size > 50_000]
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
    ap.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    overrides = args.set or None
    det = (Detector.from_checkpoint(args.checkpoint, overrides=overrides) if args.checkpoint
           else Detector.from_pretrained(overrides=overrides))
    sup = args.bench / "indomain_instance" / "supports"
    for name, paths, boxes in coco_shots(sup / "instances.json", sup, args.shots):
        det.add_class(name, paths, boxes)
    photos = background_photos(args.photos, photo_dir=args.photo_dir)
    counts = {t: [] for t in THRESHOLDS}
    top = []
    with torch.no_grad():
        for photo in photos:
            d = det.detect(photo, score_threshold=min(THRESHOLDS))
            for t in THRESHOLDS:
                counts[t].append(int((d.scores >= t).sum()))
            top.append(float(d.scores.max()) if len(d.scores) else 0.0)
    result = {"date": time.strftime("%Y-%m-%d"), "model": det.model_name, "overrides": args.set,
              "photo_source": str(args.photo_dir) if args.photo_dir else "the benchmark's background pool",
              "classes": len(det.classes), "shots": args.shots, "photos": len(photos),
              "boxes_per_photo": {str(t): float(np.mean(c)) for t, c in counts.items()},
              "photos_with_a_box": {str(t): float(np.mean([n > 0 for n in c])) for t, c in counts.items()},
              "top_score_median": float(np.median(top)), "wall_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps(result), flush=True)
    tag = f"_{args.checkpoint.stem}" if args.checkpoint else ""
    tag += f"_{args.photo_dir.name}" if args.photo_dir else ""
    for o in args.set:  # e.g. model.head.cross_class_nms=0.5 -> _cross_class_nms-0.5
        key, _, value = o.partition("=")
        tag += "_" + re.sub(r"[^A-Za-z0-9_.]+", "-", f"{key.split('.')[-1]}-{value}")
    args.out.mkdir(parents=True, exist_ok=True)
    stem = f"background_false_positives{tag}"
    (args.out / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    cmd = (f"python benchmarks/background_false_positives.py --bench {args.bench} --photos {args.photos}"
           + (f" --checkpoint {args.checkpoint}" if args.checkpoint else "")
           + (f" --photo-dir {args.photo_dir}" if args.photo_dir else "")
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
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
