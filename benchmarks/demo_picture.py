"""The README's demo picture: `airdet demo` on a few demo scenes, tiled into one image.

    python benchmarks/demo_picture.py [--checkpoint CKPT] [--scenes 00000 00003 ...] [--out docs/img/demo.jpg]

It runs the demo (the shipped model by default; AP is scored as `airdet demo` scores it), keeps the annotated
scenes named by ``--scenes`` and tiles them two per row, each scaled to ``--tile`` pixels wide. The figure's AP50 is
printed so that the README caption can quote the model the picture was made with.
"""
from __future__ import annotations

import argparse
import io
import tempfile
from pathlib import Path

from PIL import Image

from airdet.demo import run_demo
from airdet.images import atomic_write_bytes


def tile(paths: list[Path], width: int, columns: int = 2) -> Image.Image:
    """Scale each image to ``width`` pixels wide (keeping its aspect) and lay them out ``columns`` per row."""
    images = [Image.open(p).convert("RGB") for p in paths]
    images = [im.resize((width, round(im.height * width / im.width)), Image.LANCZOS) for im in images]
    rows = [images[i:i + columns] for i in range(0, len(images), columns)]
    heights = [max(im.height for im in row) for row in rows]
    sheet = Image.new("RGB", (width * columns, sum(heights)), "white")
    y = 0
    for row, h in zip(rows, heights):
        for x, im in enumerate(row):
            sheet.paste(im, (x * width, y))
        y += h
    return sheet


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=None, help="model file (default: the shipped airdet_lite0)")
    ap.add_argument("--scenes", nargs="+", default=["00000", "00001", "00002", "00003"],
                    help="demo query file stems to show, in order")
    ap.add_argument("--score-threshold", type=float, default=0.3, help="draw detections scoring at least this")
    ap.add_argument("--tile", type=int, default=480, help="width of each scene in pixels")
    ap.add_argument("--out", default="docs/img/demo.jpg")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        summary = run_demo(args.checkpoint, out_dir=tmp, score_threshold=args.score_threshold, verbose=False)
        missing = [s for s in args.scenes if not (Path(tmp) / f"{s}.jpg").exists()]
        if missing:
            raise SystemExit(f"no demo scene named {', '.join(missing)} (the demo queries are 00000-00019)")
        sheet = tile([Path(tmp) / f"{s}.jpg" for s in args.scenes], args.tile)
    buf = io.BytesIO()
    sheet.save(buf, format="JPEG", quality=88)
    atomic_write_bytes(Path(args.out), buf.getvalue())
    print(f"{args.out}: {sheet.width}x{sheet.height}, scenes {' '.join(args.scenes)}, drawn >= {args.score_threshold}; "
          f"model {Path(summary['model']).name}: demo AP50 {summary['ap50']:.1f} (AP {summary['ap']:.1f})")


if __name__ == "__main__":
    main()
