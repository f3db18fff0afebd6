"""``airdet classes``: class banks from the shell (add from boxes or a COCO file, add shots to a class, calibrate the
scores, list, remove, show)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..defaults import CALIBRATION_BACKGROUND_RATE, CALIBRATION_FRAMES, MAX_SHOTS
from .options import add_engine_options, add_model_options, add_onnx_dir, add_progress, open_model, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("classes", help="class banks: add classes from a few boxes or a COCO file, list, remove, "
                                       "show their support crops")
    cls = p.add_subparsers(dest="classes_command", required=True,
                           metavar="{add,add-shots,add-negatives,calibrate,list,remove,undo,show}")
    c = cls.add_parser("add", help="add a class from K (image, box) shots, or every category of a COCO file")
    c.add_argument("name", nargs="?", help="the class name (not with --from-coco)")
    c.add_argument("--image", action="append", help="a support image (repeat for more shots)")
    c.add_argument("--box", action="append", help="its box X1,Y1,X2,Y2 in pixels (one per --image)")
    c.add_argument("--from-coco", help="a COCO JSON: register each category from its first --shots boxes")
    c.add_argument("--images", help="image folder of --from-coco (default: the JSON's folder)")
    c.add_argument("--shots", type=positive_int, default=5, help="boxes per category with --from-coco")
    c.add_argument("--bank", required=True, help="the bank file (created if missing), e.g. site.classes")
    add_model_options(c)
    add_onnx_dir(c)
    c.add_argument("--replace", action="store_true", help="replace a class of the same name")
    add_keep_frames(c)
    add_progress(c)
    c.set_defaults(func=add)
    c = cls.add_parser("add-shots", help="append (image, box) shots to a class of a bank and re-encode it over all "
                                         "its shots (at most --max-shots; the earlier shot most like the others "
                                         "goes first)")
    c.add_argument("name", help="a class of the bank")
    c.add_argument("--image", action="append", required=True, help="a support image (repeat for more shots)")
    c.add_argument("--box", action="append", required=True, help="its box X1,Y1,X2,Y2 in pixels (one per --image)")
    c.add_argument("--bank", required=True, help="the bank file")
    c.add_argument("--max-shots", type=positive_int, default=MAX_SHOTS, help="the most shots the class keeps")
    add_keep_frames(c)
    add_model_options(c)
    add_onnx_dir(c)
    c.set_defaults(func=add_shots)
    c = cls.add_parser("add-negatives", help="mark (image, box) regions that look like a class but are not: "
                                             "detections more like one of them than like the class are dropped")
    c.add_argument("name", nargs="?", help="a class of the bank (omit with --all)")
    c.add_argument("--all", action="store_true", help="background that guards every class, later ones included")
    c.add_argument("--image", action="append", required=True, help="an image (repeat for more regions)")
    c.add_argument("--box", action="append", required=True, help="its box X1,Y1,X2,Y2 in pixels (one per --image)")
    c.add_argument("--bank", required=True, help="the bank file")
    add_model_options(c)
    add_onnx_dir(c)
    c.set_defaults(func=add_negatives)
    c = cls.add_parser("calibrate", help="calibrate every class's scores against frames of the place (a per-class "
                                         "shift; detect with --calibrated-scores)")
    c.add_argument("--bank", required=True, help="the bank file")
    c.add_argument("--background", help="an image, folder or glob of frames holding none of the classes")
    c.add_argument("--from-coco", help="a COCO JSON of frames of the place (e.g. the shots' own): their annotated "
                                       "objects left out, the rest is background")
    c.add_argument("--images", help="image folder of --from-coco (default: the JSON's folder)")
    c.add_argument("--shots-frames", action="store_true",
                   help="the frames the shots were boxed on, kept beside the bank (--keep-frames), their boxes left out")
    c.add_argument("--frames", type=positive_int, default=CALIBRATION_FRAMES, help="use at most this many frames, spread evenly")
    c.add_argument("--rate", type=float, default=CALIBRATION_BACKGROUND_RATE,
                   help="false alarms per frame a class may raise at the default threshold (0.3)")
    add_model_options(c)
    add_engine_options(c, "the calibration (detect with the same engine and --profile)")
    c.set_defaults(func=calibrate)
    c = cls.add_parser("list", help="the classes of a bank and the model that made it")
    c.add_argument("--bank", required=True)
    c.set_defaults(func=list_)
    c = cls.add_parser("remove", help="remove a class from a bank")
    c.add_argument("name")
    c.add_argument("--bank", required=True)
    c.set_defaults(func=remove)
    c = cls.add_parser("undo", help="put a bank back as it was before its last change (by this shell, the console or "
                                    "a ROS node); a second undo redoes it")
    c.add_argument("--bank", required=True)
    c.set_defaults(func=undo)
    c = cls.add_parser("show", help="a contact sheet PNG of every class's support crops (what the model was given)")
    c.add_argument("--bank", required=True)
    c.add_argument("--out", help="PNG path (default: the bank's path with .png)")
    c.set_defaults(func=show)


def add_keep_frames(c: argparse.ArgumentParser) -> None:
    c.add_argument("--keep-frames", action="store_true",
                   help="keep the --image files beside the bank (BANK.frames/, at most 50 frames and 200 MB, the "
                        "oldest dropped first) for `calibrate --shots-frames`")


def _kept(args: argparse.Namespace, boxes: list[list[float]]) -> None:
    """``--keep-frames``: the shots' images kept beside the bank, once the class change is saved."""
    if not getattr(args, "keep_frames", False):
        return
    from ..classes.shot_frames import frames_dir, keep_frames

    r = keep_frames(args.bank, args.name, args.image, boxes)
    print(f"kept {len(args.image)} shot frame{'s' if len(args.image) != 1 else ''} in {frames_dir(args.bank)} "
          f"({r['frames']} in all" + (f", the {r['dropped']} oldest dropped" if r["dropped"] else "") + ")")


def _shots(k: int) -> str:
    return f"{k} shot{'s' if k != 1 else ''}"


def _classes(n: int) -> str:
    return f"{n} class{'es' if n != 1 else ''}"


def parse_box(text: str) -> list[float]:
    """``"X1,Y1,X2,Y2"`` -> four floats (pixels)."""
    try:
        box = [float(v) for v in text.replace(" ", "").split(",")]
    except ValueError as e:
        raise ValueError(f"--box {text!r}: expected X1,Y1,X2,Y2 in pixels, e.g. --box 10,20,110,220") from e
    if len(box) != 4:
        raise ValueError(f"--box {text!r}: expected 4 numbers X1,Y1,X2,Y2, got {len(box)}")
    return box


def _live(args: argparse.Namespace, engine: bool = False, create: bool = False):
    """The model the options name, live over ``--bank`` (every change saved all or nothing, as the console's)."""
    from ..classes import check_bank_path
    from ..live import LiveDetector

    check_bank_path(args.bank, create)
    return LiveDetector(open_model(args, engine=engine), args.bank)


def add(args: argparse.Namespace) -> int:
    from ..classes.coco import coco_shots

    if args.from_coco:
        if args.name or args.image or args.box:
            raise ValueError("--from-coco registers every category of the file: give no NAME, --image or --box")
        if args.keep_frames:
            raise ValueError("--keep-frames keeps --image files; a --from-coco file boxes its frames already: "
                             "calibrate with --from-coco FILE")
    else:
        if not args.name:
            raise ValueError("give a class NAME with --image F --box X1,Y1,X2,Y2 (repeat for more shots), or "
                             "--from-coco FILE")
        if not args.image or len(args.image) != len(args.box or []):
            raise ValueError(f"give one --box per --image (got {len(args.image or [])} images and "
                             f"{len(args.box or [])} boxes)")
    boxes = [parse_box(b) for b in args.box or []]
    live = _live(args, create=True)
    if args.from_coco:
        added = live.add_classes(coco_shots(args.from_coco, args.images, args.shots), replace=args.replace,
                                 progress=not args.no_progress)
        print("added " + ", ".join(f"{n} ({_shots(k)})" for n, k in added))
    else:
        live.add_class(args.name, args.image, boxes, replace=args.replace)
        print(f"added {args.name!r} ({_shots(len(args.image))})")
        if args.replace:  # the replaced class's frames are no frames of its shots any more
            from ..classes.shot_frames import forget_class

            forget_class(args.bank, args.name)
        _kept(args, boxes)
    print(f"{args.bank}: {_classes(len(live.classes))} for model {live.detector.model_name}")
    return 0


def _banked(args: argparse.Namespace) -> tuple:
    """(the live detector over ``--bank``, the parsed ``--box`` list) for a command that changes a class of an
    existing bank; the arguments, the bank and the class (``args.name``, when given) checked first."""
    if len(args.image) != len(args.box):
        raise ValueError(f"give one --box per --image (got {len(args.image)} images and {len(args.box)} boxes)")
    if not Path(args.bank).is_file():
        raise ValueError(f"--bank {args.bank}: no such bank file (create it with `airdet classes add`)")
    boxes = [parse_box(b) for b in args.box]
    live = _live(args)
    if args.name and args.name not in live.classes:
        raise ValueError(f"{args.bank} has no class {args.name!r}; its classes: {', '.join(live.classes)}")
    return live, boxes


def add_shots(args: argparse.Namespace) -> int:
    live, boxes = _banked(args)
    shots = live.add_shots(args.name, args.image, boxes, max_shots=args.max_shots)
    print(f"{args.name!r}: {_shots(shots)} (added {len(args.image)}); {args.bank}: {_classes(len(live.classes))}")
    _kept(args, boxes)
    return 0


def add_negatives(args: argparse.Namespace) -> int:
    if bool(args.name) == args.all:
        raise ValueError("give a class NAME, or --all for negatives that guard every class")
    live, boxes = _banked(args)
    count = live.add_negatives(args.name, args.image, boxes)
    whose = repr(args.name) if args.name else "every class"
    print(f"{whose}: {count} negative{'s' if count != 1 else ''} (added {len(args.image)}); {args.bank}: "
          f"{_classes(len(live.classes))}")
    return 0


def calibrate(args: argparse.Namespace) -> int:
    from ..classes import check_bank_path
    from ..classes.coco import coco_frames, evenly

    if bool(args.background) + bool(args.from_coco) + args.shots_frames != 1:
        raise ValueError("give --background (frames holding none of the classes), --from-coco (frames with "
                         "their objects boxed) or --shots-frames (the frames kept with --keep-frames), one of them")
    if args.images and not args.from_coco:
        raise ValueError("--images is the folder of --from-coco's images")
    from ..commands import check_rate

    check_rate(args.rate, "--rate")  # finite, in (0, 100]: --rate inf ended in an OverflowError
    check_bank_path(args.bank)
    if not Path(args.bank).is_file():
        raise ValueError(f"--bank {args.bank}: no such bank file (create it with `airdet classes add`)")
    if args.shots_frames:
        from ..classes.shot_frames import shots_frames_coco

        frames, ignore = coco_frames(shots_frames_coco(args.bank), None, args.frames)
    elif args.from_coco:
        frames, ignore = coco_frames(args.from_coco, args.images, args.frames)
    else:
        from ..sources.files import ImageFiles

        frames, ignore = evenly(ImageFiles(args.background).paths, args.frames), None
    live = _live(args, engine=True)
    if not live.classes:
        raise ValueError(f"{args.bank} holds no class to calibrate")
    what = "their objects left out" if ignore is not None else "holding none of the classes"
    print(f"calibrating {_classes(len(live.classes))} against {len(frames)} frames ({what}), "
          f"{args.rate:g} false alarms per frame at 0.3")
    report = live.calibrate(args.rate, frames, ignore)
    for name, shift in report.shifts.items():
        lost, raw = report.shots_below.get(name, (0, 0))
        print(f"  {name}  shift {shift:.2f}" + ("  (quiet there: not raised)" if shift == 0 else "")
              + (f"  {raw - lost} of the {raw} shots it detected at 0.3 still detected" if raw else ""))
    for w in report.warnings:
        print(f"airdet: warning: {w}", file=sys.stderr)
    print(f"{args.bank}: calibrated; report calibrated scores with `airdet detect --calibrated-scores`")
    return 0


def list_(args: argparse.Namespace) -> int:
    from ..classes import read_header

    meta = read_header(args.bank)
    print(f"{args.bank}: {_classes(len(meta['names']))}, model {meta['model_name'] or '?'} "
          f"(fingerprint {meta['model_fingerprint']})")
    for name, k, m in zip(meta["names"], meta["shots"], meta["negatives"]):
        # a bank written elsewhere may hold any string: escapes are shown, never sent to the terminal
        neg = f", {m} negative{'s' if m != 1 else ''}" if m else ""
        print(f"  {name if name.isprintable() else ascii(name)}  ({_shots(k)}{neg})")
    if meta["shared_negatives"]:
        print(f"  negatives guarding every class: {meta['shared_negatives']}")
    return 0


def remove(args: argparse.Namespace) -> int:
    from ..classes.bank_file import remove_from_file

    from ..classes.shot_frames import forget_class

    from ..classes.bank_undo import bank_bytes, keep_for_undo

    before = bank_bytes(args.bank)
    left = remove_from_file(args.bank, args.name, on_change=lambda: keep_for_undo(args.bank, before))
    forget_class(args.bank, args.name)
    print(f"removed {args.name!r}; {args.bank} has {_classes(len(left))}: {', '.join(left)}")
    return 0


def undo(args: argparse.Namespace) -> int:
    from ..classes.bank_undo import undo_bank_file

    before, after = undo_bank_file(args.bank)
    changes = [f"{', '.join(map(repr, names))} {verb}" for names, verb in
               (([n for n in before if n not in after], "removed"), ([n for n in after if n not in before], "back"))
               if names] or ["the same classes; their shots, negatives or calibration as before"]
    now = f"has {_classes(len(after))}: {', '.join(after)}" if after else "is gone (there was none before)"
    print(f"undid the last change to {args.bank} ({'; '.join(changes)}); it {now}. `airdet classes undo` again "
          "redoes it.")
    return 0


def show(args: argparse.Namespace) -> int:
    from ..classes.bank_file import bank_entries
    from ..classes.contact_sheet import contact_sheet

    meta, entries = bank_entries(args.bank)
    out = args.out or str(Path(args.bank).with_suffix(".png"))
    contact_sheet(entries, out, title=f"{Path(args.bank).name}: {len(entries)} classes, model "
                                      f"{meta['model_name'] or meta['model_fingerprint']}")
    print(f"wrote {out}")
    return 0
