"""``airdet bench``: the synthetic few-shot benchmark (build, the demo set, the validation split, photographic base
classes, near splits) and the real-photo set."""
from __future__ import annotations

import argparse
from pathlib import Path

from .options import add_progress, positive_float, positive_int, unit_float


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="the synthetic few-shot benchmark")
    bench = p.add_subparsers(dest="bench_command", required=True,
                             metavar="{build,demo-set,demo-bag,validation,photo-base,near,same-kind,real}")
    b = bench.add_parser("build", help="render the benchmark's stored test sets and write its manifest")
    b.add_argument("--preset", default="default", choices=("tiny", "default"))
    b.add_argument("--out", default="data/synth")
    b.add_argument("--seed", type=int, default=0)
    add_progress(b)
    b.set_defaults(func=build)
    b = bench.add_parser("demo-set", help="render the shipped demo set from a built default benchmark's splits")
    b.add_argument("--bench", required=True, help="a folder built by: airdet bench build --preset default")
    b.add_argument("--out", default="airdet/assets/demo")
    b.add_argument("--classes", type=positive_int, default=5)
    b.add_argument("--queries", type=positive_int, default=20)
    b.set_defaults(func=demo_set)
    b = bench.add_parser("demo-bag", help="the shipped demo scenes as a ROS bag (ROS 1 .bag, or --ros2 a folder) on "
                                          "/camera/image_raw, to try airdet detect --source BAG without a robot")
    b.add_argument("--out", required=True, help="the bag to write: demo.bag (ROS 1) or, with --ros2, a folder")
    b.add_argument("--ros2", action="store_true", help="a ROS 2 bag folder (sqlite3) instead of a ROS 1 .bag")
    b.add_argument("--fps", type=positive_float, default=2.0, help="message rate")
    b.add_argument("--repeat", type=positive_int, default=1, help="write the 20 scenes this many times over")
    b.set_defaults(func=demo_bag)
    b = bench.add_parser("validation", help="carve a validation novel split out of a built benchmark's base classes "
                                            "(test sets untouched; training then excludes those classes)")
    b.add_argument("--bench", required=True)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--group-fraction", type=unit_float, default=0.05, help="share of base groups held out")
    add_progress(b)
    b.set_defaults(func=validation)
    b = bench.add_parser("photo-base", help="add the benchmark's unused photographs (outside the cross-domain test "
                                            "classes' folders) to its base classes (test sets untouched)")
    b.add_argument("--bench", required=True)
    add_progress(b)
    b.set_defaults(func=photo_base)
    b = bench.add_parser("near", help="near test splits: the instance classes' test scenes with objects near the camera "
                                      "(filling the frame, cut by its edges), their own support pools")
    b.add_argument("--bench", required=True)
    b.add_argument("--near-prob", type=unit_float, default=None, help="share of objects drawn near (default 0.6)")
    add_progress(b)
    b.set_defaults(func=near)
    b = bench.add_parser("same-kind", help="same-kind test splits: instance classes four to a category (four fish, "
                                           "each its own class), rivals of one kind competing for boxes")
    b.add_argument("--bench", required=True)
    add_progress(b)
    b.set_defaults(func=same_kind)
    b = bench.add_parser("real", help="the real-photo set: real camera frames (a calibration board held close, walkers "
                                      "in a street) boxed without the detector, from Debian's opencv-doc samples")
    b.add_argument("--out", required=True, help="the folder to build it in")
    b.add_argument("--samples", default=None,
                   help="OpenCV's examples/data folder (default: /usr/share/doc/opencv-doc/examples/data)")
    add_progress(b)
    b.set_defaults(func=real)


def build(args: argparse.Namespace) -> int:
    from ..synth.build import build as build_bench

    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise FileExistsError(f"--out {args.out} is a file; give a folder for the benchmark")
    manifest = build_bench(args.preset, args.out, seed=args.seed, progress=not args.no_progress)
    print(f"built {args.preset!r} in {manifest['build_seconds']} s, {manifest['size_mb']} MB -> {args.out} "
          f"({len(manifest['files'])} files; see stats.md and contact_sheet.jpg)")
    return 0


def demo_set(args: argparse.Namespace) -> int:
    from ..synth.demo_set import build_demo_set

    print(build_demo_set(args.bench, args.out, num_classes=args.classes, num_queries=args.queries))
    return 0


def demo_bag(args: argparse.Namespace) -> int:
    from ..pretrained import DEMO_SET
    from ..synth.demo_bag import write_demo_bag

    r = write_demo_bag(args.out, sorted((DEMO_SET / "queries").glob("*.jpg")), ros2=args.ros2, fps=args.fps,
                       repeat=args.repeat)
    print(f"wrote {r['path']}: {r['messages']} sensor_msgs/Image (rgb8) on {r['topic']} at {args.fps:g} Hz "
          f"({'ROS 2' if r['ros2'] else 'ROS 1'}); try: airdet detect --bank BANK --source {r['path']} "
          f"--topic {r['topic']}")
    return 0


def validation(args: argparse.Namespace) -> int:
    from ..synth.validation import build_validation

    r = build_validation(args.bench, seed=args.seed, group_fraction=args.group_fraction, progress=not args.no_progress)
    print(f"validation split: {len(r['held_out_base'])} base classes of {len(r['held_out_groups'])} groups held out "
          f"({r['base_remaining']} left for training); " + ", ".join(
              f"{s}: {len(c)} classes" for s, c in r["splits"].items()) + f"; {r['build_seconds']} s")
    return 0


def near(args: argparse.Namespace) -> int:
    from ..synth.near import NEAR_FILE, NEAR_PROB, build_near

    r = build_near(args.bench, args.near_prob or NEAR_PROB, progress=not args.no_progress)
    print(f"{NEAR_FILE}: " + ", ".join(f"{s} ({r['stats']['splits'][s]['test']['boxes']} boxes)" for s in r["splits"])
          + f", {r['near_prob']:g} of the objects near; {r['build_seconds']} s")
    return 0


def same_kind(args: argparse.Namespace) -> int:
    from ..synth.same_kind import SAME_KIND_FILE, build_same_kind

    r = build_same_kind(args.bench, progress=not args.no_progress)
    print(f"{SAME_KIND_FILE}: " + ", ".join(
        f"{s} ({len(r['kinds'][s])} classes of {len(set(r['kinds'][s].values()))} kinds, "
        f"{r['stats']['splits'][s]['test']['boxes']} boxes)" for s in r["splits"]) + f"; {r['build_seconds']} s")
    return 0


def real(args: argparse.Namespace) -> int:
    from ..data.real_photos import OPENCV_SAMPLES, build_real

    r = build_real(args.out, args.samples or OPENCV_SAMPLES, progress=not args.no_progress)
    print(f"real-photo set in {args.out}: " + ", ".join(
        f"{s} {st['images']} images ({st['chessboard']['queries']} of the board, {st['person']['boxes']} walkers)"
        for s, st in r["stats"].items()) + f"; {r['build_seconds']} s (see stats.md and contact_sheet.jpg)")
    return 0


def photo_base(args: argparse.Namespace) -> int:
    from ..synth.photo_base import PHOTO_BASE_FILE, build_photo_base

    r = build_photo_base(args.bench, progress=not args.no_progress)
    print(f"{PHOTO_BASE_FILE}: {len(r['base'])} photographs added to the base classes; left out: " + ", ".join(
        f"{n} {why}" for why, n in r["excluded"].items()) + f"; {r['build_seconds']} s")
    return 0
