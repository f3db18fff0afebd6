"""How far the training scenes are from the test scenes: box sizes, objects per scene, the photo / drawing mix of
the annotated objects and the share of object-free scenes, for the feature cache's base-class scenes against each
test set of the benchmark. Reads files only (the cache's scene records and the sets' COCO json); nothing renders.

    python benchmarks/scene_mix.py --bench ~/.cache/airdet/synth_default_val \
        --cache ~/.cache/airdet/features/039e815025be40d5 --empty 300 --out docs/benchmarks

Writes scene_mix.md and scene_mix.json. Sizes are sqrt(w * h) in scene pixels; COCO's small / medium / large
are areas under 32^2 / to 96^2 / above. It also counts the photographs among the benchmark's sources that no
split uses: what "more photographic base classes" could draw on without touching the test sets.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from airdet.synth.sources import ObjectAsset
from airdet.synth.synthetic import SyntheticEpisodes

SETS = ("indomain_instance", "crossdomain_instance", "indomain_category", "crossdomain_category",
        "val_indomain_instance")


def summarise(sizes: list[float], per_scene: list[int], objects: list[int], photo: list[bool], scenes: int) -> dict:
    s = np.asarray(sizes, np.float64)
    area = s ** 2
    return {
        "scenes": scenes, "boxes": int(len(s)), "boxes_per_scene": float(np.mean(per_scene)) if per_scene else 0.0,
        "objects_per_scene": float(np.mean(objects)) if objects else 0.0,
        "object_free_share": float(np.mean([n == 0 for n in per_scene])) if per_scene else 0.0,
        "size_p10": float(np.percentile(s, 10)), "size_p50": float(np.percentile(s, 50)),
        "size_p90": float(np.percentile(s, 90)),
        "under_16px": float(np.mean(s < 16)), "small": float(np.mean(area < 32 ** 2)),
        "medium": float(np.mean((area >= 32 ** 2) & (area <= 96 ** 2))), "large": float(np.mean(area > 96 ** 2)),
        "photo_share": float(np.mean(photo)) if photo else 0.0,
    }


def cache_scenes(cache: Path, bench: Path, empty: int) -> dict[str, dict]:
    manifest = json.loads((cache / "manifest.json").read_text())
    spec = manifest["spec"]
    episodes = SyntheticEpisodes(bench, 1, 2, spec["support_size"], spec["support_context"], spec["seed"])
    rows = {}
    records = []
    for name in sorted(manifest["shards"]):
        if name.startswith("scenes_"):
            records += json.loads((cache / name / "meta.json").read_text())["records"]
    free = []
    for name in sorted(n for n in manifest["shards"] if n.startswith("empty_")):
        free += json.loads((cache / name / "meta.json").read_text())["records"]
    for label, recs in (("training scenes", records), (f"training + {empty} object-free", records + free[:empty])):
        sizes, per_scene, objects, photo = [], [], [], []
        for r in recs:
            domain = episodes.assets[r["positive"]].domain if r["positive"] is not None else None
            for x0, y0, x1, y1 in r["boxes"]:
                sizes.append(float(np.sqrt(max(x1 - x0, 0) * max(y1 - y0, 0))))
                photo.append(domain == "photo")
            per_scene.append(len(r["boxes"]))
            # the positive class's boxes plus one unannotated object per other class present
            objects.append(len(r["boxes"]) + len(r["present"]) - (r["positive"] is not None))
        rows[label] = summarise(sizes, per_scene, objects, photo, len(recs))
    return rows


def test_set(bench: Path, name: str) -> dict | None:
    path = bench / name / "test" / "instances.json"
    if not path.is_file():
        return None
    coco = json.loads(path.read_text())
    # every novel category of a set is of one domain (its name says which source it comes from)
    photo_cat = {c["id"]: c["name"].startswith("photo") for c in coco["categories"]}
    counts = {im["id"]: 0 for im in coco["images"]}
    objects = dict(counts)
    sizes, photo = [], []
    for a in coco["annotations"]:
        objects[a["image_id"]] += 1  # crowd boxes too: mostly hidden objects, still there
        if a.get("iscrowd"):
            continue
        sizes.append(float(np.sqrt(a["bbox"][2] * a["bbox"][3])))
        photo.append(photo_cat[a["category_id"]])
        counts[a["image_id"]] += 1
    return summarise(sizes, list(counts.values()), list(objects.values()), photo, len(coco["images"]))


def unused_photos(bench: Path) -> dict:
    meta = json.loads((bench / "splits.json").read_text())
    used = set()
    for classes in meta["novel"].values():
        for c in classes:
            used |= set(c["query_assets"]) | set(c["support_assets"])
    base = [ObjectAsset(**meta["base_assets"][n]) for n in meta["base"]]
    stats = json.loads((bench / "stats.json").read_text()) if (bench / "stats.json").is_file() else {}
    kept = next((int(line.split(",")[1].split()[0]) for line in stats.get("sources", [])
                 if line.startswith("photo:")), None)  # "photo: 796 found, 224 kept"
    return {"base_photo_classes": sum(a.domain == "photo" for a in base),
            "photo_assets_in_novel_splits": sum(n.startswith("photo:") for n in used), "photo_assets_kept": kept}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--cache", type=Path, required=True, help="a feature cache folder (ROOT/<key>)")
    ap.add_argument("--empty", type=int, default=300, help="object-free scenes of the recipe that uses them")
    ap.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    args = ap.parse_args()
    rows = cache_scenes(args.cache, args.bench, args.empty)
    for name in SETS:
        row = test_set(args.bench, name)
        if row is not None:
            rows[f"test: {name}"] = row
    photos = unused_photos(args.bench)
    lines = ["# Training scenes against test scenes", "",
             f"`python benchmarks/scene_mix.py --bench {args.bench} --cache {args.cache} --empty {args.empty}`", "",
             "| scenes | n | boxes / scene | objects / scene | object-free | size p10 / p50 / p90 px | < 16 px "
             "| small | medium | large | photo |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, r in rows.items():
        lines.append(f"| {label} | {r['scenes']} | {r['boxes_per_scene']:.2f} | {r['objects_per_scene']:.2f} | "
                     f"{100 * r['object_free_share']:.0f} % | "
                     f"{r['size_p10']:.0f} / {r['size_p50']:.0f} / {r['size_p90']:.0f} | "
                     f"{100 * r['under_16px']:.0f} % | {100 * r['small']:.0f} % | {100 * r['medium']:.0f} % | "
                     f"{100 * r['large']:.0f} % | {100 * r['photo_share']:.0f} % |")
    hist = json.loads((args.bench / "stats.json").read_text()).get("objects_per_scene", {})
    total = sum(hist.values())
    clutter = sum(int(k) * n for k, n in hist.items()) / total if total else float("nan")
    lines += ["", "Objects / scene counts every object in a training scene (its class's boxes and the unannotated "
              "others) but only the annotated (novel-class) objects of a test scene; with the unannotated "
              f"distractors a test scene holds {clutter:.2f} objects on average (the build's stats.json, all sets)."]
    lines += ["", f"Photographs: {photos['base_photo_classes']} base classes are photographs; the novel splits use "
              f"{photos['photo_assets_in_novel_splits']} photo assets of the {photos['photo_assets_kept']} the sources "
              "kept."]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scene_mix.md").write_text("\n".join(lines) + "\n")
    (args.out / "scene_mix.json").write_text(json.dumps({"rows": rows, "photos": photos}, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
