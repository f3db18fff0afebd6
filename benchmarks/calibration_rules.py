"""Which per-class score calibration keeps one threshold's precision alike across classes? One engine pass per
support group over the test images (raw scores down to 0.01), then every rule's per-class logit shift applied to
the same raw output (a calibration is monotone within a class, so AP never moves; only what 0.3 keeps does):

- ``none``: the model's own scores;
- ``shots``: ``ClassRegistry.calibrate`` (the class's own shots left out one at a time against its negatives and
  other classes' first shots; the midpoint of the two in logits becomes 0.5);
- ``calibrate(background)``: ``ClassRegistry.calibrate(background=frames)`` as shipped (the classes run together
  over the frames, ``CALIBRATION_BACKGROUND_RATE``, shift >= 0: the same as ``background 0.2, floor 0``);
- ``background r [floor]``: each class run over object-free frames of the place (here the first
  ``--background-images`` validation images, which hold none of the test classes); the shift puts the class's
  (r x frames)-th highest score there at the threshold 0.3, i.e. every class raises about r false alarms per such
  frame at 0.3; ``floor`` bounds the shift below (0: a class that is quiet on the background is not raised).

    python benchmarks/calibration_rules.py --bench ~/.cache/airdet/synth_default_val --set indomain_instance \\
        --groups 3 --max-images 100 --background-images 30 --out docs/benchmarks

Writes calibration_rules_SET.json and .md into ``--out``.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import math
import time
from pathlib import Path

import numpy as np

from airdet.api import open_detector
from airdet.data.dataset import load_coco
from airdet.defaults import SCORE_THRESHOLD
from airdet.images import load_image
from airdet.registry import _logit as logit

_spec = importlib.util.spec_from_file_location("negatives_mission", Path(__file__).with_name("negatives_mission.py"))
_nm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_nm)

RAW_FLOOR = 0.01
RULES = [("none", 0, 0), ("shots", 0, 0), ("calibrate(background)", 0, 0), ("background", 0.1, None),
         ("background", 0.2, None), ("background", 0.1, 0.0), ("background", 0.2, 0.0), ("background", 0.3, 0.0),
         ("background", 0.1, -1.0)]


def background_shift(scores: list[float], frames: int, rate: float, floor: float | None) -> float:
    """The shift that puts a class's ceil(rate x frames)-th highest background score at the threshold."""
    k = max(1, math.ceil(rate * frames))
    s = sorted(scores, reverse=True)
    at = s[k - 1] if len(s) >= k else RAW_FLOOR
    shift = float(logit(at) - logit(SCORE_THRESHOLD))
    return shift if floor is None else max(shift, floor)


def key(rule) -> str:
    kind, r, floor = rule
    if kind != "background":
        return kind
    return f"background {r:g}" + ("" if floor is None else f", floor {floor:g}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--set", default="indomain_instance")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--engine", default="onnxruntime")
    ap.add_argument("--groups", type=int, default=3)
    ap.add_argument("--max-images", type=int, default=100)
    ap.add_argument("--background-images", type=int, default=30)
    ap.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    args = ap.parse_args()
    t_start = time.perf_counter()
    test, source, ids, pool, gt = _nm.test_set(args.bench / args.set, args.max_images)
    mission = load_coco(args.bench / "val_indomain_instance" / "test" / "instances.json")
    background = [load_image(mission.image_path(i)) for i in sorted(mission.images)[: args.background_images]]
    det = open_detector(args.checkpoint, engine=args.engine)
    table: dict[str, list[dict]] = {}
    cal_s: list[float] = []  # per group: seconds calibrate(background=...) took for every class
    for g in range(args.groups):
        cats = _nm.register_group(det, test, source, pool, ids, g)
        dset = det._detection_set()
        raw = {iid: det._run([load_image(test.image_path(iid))], dset.prototypes, RAW_FLOOR)[0]
               for iid in sorted(test.images)}
        shots = det.calibrate()
        shots_shift = np.array([shots[n] or 0.0 for n in dset.names])
        t_cal = time.perf_counter()
        shipped = det.calibrate(background=background)
        cal_s.append(time.perf_counter() - t_cal)
        shipped_shift = np.array([shipped[n] or 0.0 for n in dset.names])
        det.calibration_background = None  # the next group calibrates from scratch
        bg_scores: list[list[float]] = [[] for _ in dset.names]
        for image in background:
            _, s, lb = det._run([image], dset.prototypes, RAW_FLOOR)[0]
            for score, label in zip(s, lb):
                bg_scores[int(label)].append(float(score))
        for rule in RULES:
            if rule[0] == "none":
                shift = np.zeros(len(dset.names))
            elif rule[0] == "shots":
                shift = shots_shift
            elif rule[0] == "calibrate(background)":
                shift = shipped_shift
            else:
                shift = np.array([background_shift(bg_scores[i], len(background), rule[1], rule[2])
                                  for i in range(len(dset.names))])
            results = []
            for iid, (boxes, scores, labels) in raw.items():
                cal = 1 / (1 + np.exp(-(logit(scores) - shift[labels])))
                for box, score, label in zip(boxes, cal, labels):
                    x1, y1, x2, y2 = (float(v) for v in box)
                    results.append({"image_id": iid, "category_id": cats[int(label)],
                                    "bbox": [x1, y1, x2 - x1, y2 - y1], "score": float(score)})
            table.setdefault(key(rule), []).append(_nm.at_threshold(results, gt, SCORE_THRESHOLD))
        print(json.dumps({"group": g, **{k: v[-1] for k, v in table.items()}}), flush=True)
    cmd = (f"python benchmarks/calibration_rules.py --bench {args.bench} --set {args.set} --groups {args.groups} "
           f"--max-images {args.max_images} --background-images {args.background_images}")
    lines = [f"# Calibration rules: {args.set}", "",
             f"Measured with `{cmd}` ({time.strftime('%Y-%m-%d')}, {time.perf_counter() - t_start:.0f} s): "
             f"{det.model_name}, {len(ids)} classes, 3 shots, {len(test.images)} test images, {args.groups} support "
             f"groups (mean ± std); background: {len(background)} validation images holding none of the classes; "
             f"calibrate(background) took {np.mean(cal_s):.0f} s for the {len(ids)} classes.",
             "", "| rule | std of precision over classes @0.3 | mean F1 over classes @0.3 | precision @0.3 | "
             "recall @0.3 | false positives per image @0.3 |", "|---|---|---|---|---|---|"]
    for k, rows in table.items():
        m = {q: (float(np.mean([r[q] for r in rows])), float(np.std([r[q] for r in rows]))) for q in rows[0]}
        lines.append(f"| {k} | " + " | ".join(f"{100 * m[q][0]:.1f} ± {100 * m[q][1]:.1f} %" for q in (
            "precision_std_over_classes", "f1_mean_over_classes", "precision", "recall"))
            + f" | {m['fp_per_image'][0]:.2f} ± {m['fp_per_image'][1]:.2f} |")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"calibration_rules_{args.set}.md").write_text("\n".join(lines) + "\n")
    (args.out / f"calibration_rules_{args.set}.json").write_text(json.dumps(
        {"command": cmd, "date": time.strftime("%Y-%m-%d"), "rules": table}, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
