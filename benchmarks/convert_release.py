"""Conversion of a full-size released AirDet checkpoint and MSRA ResNet-101 .pkl: coverage and time on this machine.

    python benchmarks/convert_release.py --out docs/benchmarks

The real files cannot be downloaded here, so it writes files with their exact key names, shapes and containers
(a randomised airdet_r101_release model in the release's layout, saved the way PyTorch 1.5 saved it; a Caffe2-style
dict of float32 arrays, pickled), then times ``airdet convert`` on them in a fresh process (``--threads 2``).
"""
from __future__ import annotations

import argparse
import json
import pickle
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch


def release_file(path: Path) -> int:
    from airdet.build import build_model
    from airdet.config import load_config
    from airdet.convert import release as rel

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        model = build_model(load_config("airdet_r101_release").model, seed=0)
    state = rel.to_release(model.state_dict(), rel.release_links(101))
    state["pixel_mean"] = torch.tensor([103.530, 116.280, 123.675]).view(3, 1, 1)
    state["pixel_std"] = torch.ones(3, 1, 1)
    torch.save({"model": state, "iteration": 79999}, path, _use_new_zipfile_serialization=False)
    return len(state)


def msra_file(path: Path) -> int:
    from torchvision.models import resnet101

    from airdet.convert.files import msra_names

    with torch.device("meta"):
        shapes = {k: tuple(v.shape) for k, v in resnet101().state_dict().items()}
    rng = np.random.default_rng(0)
    blobs = {}
    for blob, name in msra_names(101).items():
        blobs[blob] = rng.standard_normal(shapes[name], dtype=np.float32) * 0.01
        blobs[blob + "_momentum"] = np.zeros_like(blobs[blob])
    path.write_bytes(pickle.dumps(blobs, protocol=2))
    return len(blobs)


def timed(cmd: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(r.stderr[-2000:])
    return time.perf_counter() - t0, r.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/benchmarks")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for kind, name, make, what, lines in (
                ("release", "model_final.pth", release_file, "release layout, ResNet-101", 2),
                ("msra", "R-101.pkl", msra_file, "MSRA layout, with momentum blobs", 1)):
            n = make(tmp / name)
            size = (tmp / name).stat().st_size / 2**20
            wall, out = timed([sys.executable, "-m", "airdet.cli", "--threads", "2", "convert", kind,
                               str(tmp / name), "--out", str(tmp / f"{kind}.safetensors")])
            rows.append({"file": f"{name} ({what})", "keys": n, "mb": size, "wall_s": wall,
                         "report": out.strip().splitlines()[:lines]})
    for r in rows:
        print(json.dumps(r))
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = ["# Converting the released files", "",
             f"Measured with `python benchmarks/convert_release.py --out {args.out}` on this 2-core machine, "
             f"{time.strftime('%Y-%m-%d')}, machine otherwise idle; wall time of the whole command in a fresh "
             "process (start-up, reading, checking, converting, writing).", "",
             "| file | keys / blobs | size (MB) | `airdet convert` wall (s) | its report |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['file']} | {r['keys']} | {r['mb']:.0f} | {r['wall_s']:.1f} | "
                     f"{' '.join(r['report']).replace('|', '/')} |")
    (out_dir / "convert_release.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
