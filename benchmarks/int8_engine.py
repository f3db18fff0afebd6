"""The int8 query graph against fp32: quantise the shipped model's query graph (calibrated on renderings of the
base classes' training scenes, never a test set), then time the backbone graph and whole frames with both.

    python benchmarks/int8_engine.py --bench ~/.cache/airdet/synth_default_val --out ~/.cache/airdet/int8
    # accuracy: airdet eval ... --engine onnxruntime --onnx-dir ~/.cache/airdet/int8/int8 (and .../fp32)

Writes OUT/fp32 and OUT/int8 (engine folders), OUT/calibration/*.png and OUT/int8_speed.json; prints the table.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from airdet import Detector
from airdet.bank_tools import coco_shots
from airdet.images import load_image
from airdet.pretrained import DEMO_SET
from airdet.runtime import export_onnx
from airdet.runtime.quantize import quantize_engine
from airdet.synth.synthetic import SyntheticEpisodes
from speed import timed  # the same median-after-warm-up timer as benchmarks/speed.py


def render_calibration(bench: Path, out: Path, count: int, seed: int = 12345) -> list[Path]:
    """``count`` query scenes of the base classes as the trainer renders them (its generator, another seed)."""
    out.mkdir(parents=True, exist_ok=True)
    episodes = SyntheticEpisodes(bench, shots=1, ways=2, seed=seed)
    files = []
    for i in range(count):
        path = out / f"{i:04d}.png"
        if not path.is_file():
            scene, *_ = episodes.query_scene(i * 7919 % len(episodes.assets), np.random.default_rng([seed, i]))
            Image.fromarray(scene).save(path)
        files.append(path)
    return files


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True, help="a built default benchmark (its base classes)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--calibration", type=int, default=100, help="calibration scenes")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--classes", type=int, nargs="+", default=[5, 20])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    det = Detector.from_pretrained()
    if not (args.out / "fp32" / "manifest.json").is_file():
        export_onnx(det.model, args.out / "fp32")
    t0 = time.perf_counter()
    files = render_calibration(args.bench, args.out / "calibration", args.calibration)
    render_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    quantize_engine(det.model, args.out / "int8", files, onnx_dir=args.out / "fp32")
    quantize_s = time.perf_counter() - t0
    frames = [load_image(f) for f in sorted((DEMO_SET / "queries").glob("*.jpg"))[:4]]
    shots = coco_shots(args.bench / "indomain_instance" / "supports" / "instances.json",
                       args.bench / "indomain_instance" / "supports", 3)
    rows = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        for precision in ("fp32", "int8"):
            d = Detector.from_pretrained(engine="onnxruntime", onnx_dir=args.out / precision)
            batches = [d.model.transform([torch.from_numpy(f).permute(2, 0, 1).float() / 255])[0] for f in frames]
            backbone = timed(lambda: [d._engine.run_query(b) for b in batches], args.repeats) / len(frames)
            row = {"threads": threads, "precision": precision, "backbone_ms": backbone}
            for n in args.classes:
                for name in list(d.classes):
                    d.remove_class(name)
                for name, ims, bxs in shots[:n]:
                    d.add_class(name, ims, bxs)
                row[f"frame_ms_{n}"] = timed(lambda: [d.detect(f, 0.05) for f in frames], args.repeats) / len(frames)
            rows.append(row)
            print(json.dumps({k: round(v, 1) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    sizes = {p: (args.out / p / "query.onnx").stat().st_size for p in ("fp32", "int8")}
    result = {"date": time.strftime("%Y-%m-%d"), "calibration_scenes": len(files), "render_s": round(render_s, 1),
              "quantize_s": round(quantize_s, 1), "query_bytes": sizes, "rows": rows}
    (args.out / "int8_speed.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}))


if __name__ == "__main__":
    main()
