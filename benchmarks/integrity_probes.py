"""Hostile and careless inputs against what the detector loads and accepts: tampered class banks and checkpoints,
bad API arguments. Counts, per kind: tried / refused with a clear error / state kept / accepted wrongly / other.

    python benchmarks/integrity_probes.py --out docs/benchmarks

"Clear error" is one of the project's error types (ClassBankError, CheckpointError, FileNotFoundError) or a
ValueError / TypeError / KeyError / RuntimeError whose message names the argument; "state kept" means the
detector's classes (names and prototypes) are unchanged after the refusal; "accepted wrongly" is a tampered file
that loaded and changed what the detector does, or a bad argument that was taken. The shipped airdet_lite0 is the
model; the bank holds the demo set's 5 classes from 3 shots.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import random
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load as load_st
from safetensors.torch import save as save_st

from airdet import Detector
from airdet.checkpoint import CheckpointError, config_path, load_checkpoint
from airdet.classes import ClassBankError
from airdet.classes.bank_file import header_sha256
from airdet.data.dataset import load_coco
from airdet.pretrained import pretrained_path
from airdet.runtime.graph_files import OnnxEngineError

DEMO = Path(__file__).resolve().parents[1] / "airdet" / "assets" / "demo"
CLEAR = (ClassBankError, CheckpointError, OnnxEngineError, FileNotFoundError, ValueError, TypeError, KeyError, RuntimeError)


def state(det: Detector) -> tuple:
    names, protos = det._bank.snapshot()
    return tuple(names), None if protos is None else float(protos.roi.double().sum())


class Tally:
    def __init__(self) -> None:
        self.rows: dict[str, dict[str, int]] = {}

    def add(self, kind: str, outcome: str, kept: bool | None = None) -> None:
        r = self.rows.setdefault(kind, {"tried": 0, "refused": 0, "state kept": 0, "accepted wrongly": 0,
                                        "accepted, unchanged": 0, "other exception": 0})
        r["tried"] += 1
        r[outcome] += 1
        if kept:
            r["state kept"] += 1


def bank_probes(det: Detector, bank: Path, tmp: Path, tally: Tally, rng: random.Random) -> None:
    data = bank.read_bytes()
    tensors = load_st(data)
    from safetensors import safe_open

    with safe_open(str(bank), framework="pt") as f:
        meta = dict(f.metadata())
    names = json.loads(meta["names"])
    variants: list[bytes] = []
    labels: list[str] = []
    edits = [("names", json.dumps(names + ["extra"])), ("names", json.dumps(names[:1])),
             ("names", json.dumps([names[0]] * len(names))), ("names", json.dumps("a string")),
             ("names", json.dumps(list(range(len(names))))), ("names", json.dumps([""] * len(names))),
             ("names", "not json"), ("shots", json.dumps([3] * (len(names) - 1))), ("shots", json.dumps([0] * len(names))),
             ("shots", json.dumps(["3"] * len(names))), ("format", "airdet-classes/9"), ("model_fingerprint", "0" * 16)]
    for key, value in edits:
        for keep_hash in (True, False):
            m = {**meta, key: value}
            if not keep_hash:
                m.pop("content_sha256", None)
            variants.append(save_st(tensors, metadata=m))
            labels.append(f"header {key}={value[:30]} ({'hash kept' if keep_hash else 'hash removed'})")
    # the format-2 fields as a crafter writes them: the header's own SHA-256 recomputed (it is unkeyed), so only the
    # bounds on each field stand between the file and the allocation it asks for
    n = len(names)
    crafted_header = [("shots", json.dumps([10**12] * n)), ("negatives", json.dumps([10**9] * n)),
                      ("negatives", json.dumps([-1] * n)), ("shared_negatives", "99999999999"),
                      ("shared_negatives", "x"), ("calibration", json.dumps([1e300] * n)),
                      ("calibration", json.dumps(["x"] * n)), ("calibration", json.dumps([10**400] * n)),
                      ("calibration", "[" * 5000 + "]" * 5000), ("negative_offsets", "another rule"),
                      ("names", json.dumps(["a\x1b[31m"] + names[1:])), ("model_name", "\x1b[2J" * 1000)]
    for key, value in crafted_header:
        m = {**meta, key: value}
        m["header_sha256"] = header_sha256(m)
        variants.append(save_st(tensors, metadata=m))
        labels.append(f"format-2 header {key}={value[:30]} (header hash recomputed)")
    nohash = {k: v for k, v in meta.items() if k != "content_sha256"}
    first = next(k for k in tensors if k.startswith("kernel."))
    crafted = [("extra tensor", {**tensors, "extra": tensors["roi"].clone()}),
               ("roi missing", {k: v for k, v in tensors.items() if k != "roi"}),
               ("roi int32", {**tensors, "roi": tensors["roi"].to(torch.int32)}),
               ("roi NaN", {**tensors, "roi": tensors["roi"] * float("nan")}),
               ("roi channels cut", {**tensors, "roi": tensors["roi"][:, :5].clone()}),
               ("kernel rows cut", {**tensors, first: tensors[first][:2].clone()}),
               ("roi values x1.01", {**tensors, "roi": tensors["roi"] * 1.01})]
    for label, t in crafted:
        variants.append(save_st(t, metadata=nohash))  # a crafted file: consistent header, no content hash
        labels.append(f"{label}, header without content hash")
        variants.append(save_st(t, metadata=meta))
        labels.append(f"{label}, original header")
    for _ in range(50):
        b = bytearray(data)
        i = rng.randrange(len(b))
        b[i] ^= rng.randrange(1, 256)
        variants.append(bytes(b))
        labels.append(f"byte {i} flipped")
    for _ in range(20):
        n = rng.randrange(len(data))
        variants.append(data[:n])
        labels.append(f"truncated to {n} bytes")
    variants += [b"", b"\x00" * 100, b"not a bank"]
    labels += ["empty file", "zeros", "text"]
    reference = state(det)
    for i, blob in enumerate(variants):
        path = tmp / f"bank{i}.classes"
        path.write_bytes(blob)
        try:
            det.load_classes(path)
        except CLEAR:
            tally.add("class banks", "refused", state(det) == reference)
            continue
        except Exception:
            tally.add("class banks", "other exception")
            det.load_classes(bank)
            continue
        outcome = "accepted, unchanged" if state(det) == reference else "accepted wrongly"
        effect = "the classes changed" if outcome == "accepted wrongly" else "the same classes"
        print(f"bank probe {i} was accepted ({effect}): {labels[i]}")
        tally.add("class banks", outcome)
        det.load_classes(bank)


def checkpoint_probes(ckpt: Path, tmp: Path, tally: Tally, rng: random.Random) -> None:
    blob = ckpt.read_bytes()
    side = json.loads(config_path(ckpt).read_text())
    state_dict = load_st(blob)
    name = next(k for k, v in state_dict.items() if v.is_floating_point() and v.numel() > 100)

    def pair(data: bytes, sidecar: str | None, fix_hash: bool = False) -> Path:
        d = tmp / f"c{rng.randrange(10**9)}"
        d.mkdir()
        p = d / "m.safetensors"
        p.write_bytes(data)
        if sidecar is not None:
            if fix_hash:
                s = json.loads(sidecar)
                s["sha256"] = hashlib.sha256(data).hexdigest()
                sidecar = json.dumps(s)
            config_path(p).write_text(sidecar)
        return p

    raw = json.dumps(side)
    cases = []
    for _ in range(10):  # flipped bytes in the weights
        b = bytearray(blob)
        b[rng.randrange(len(b) // 2, len(b))] ^= rng.randrange(1, 256)
        cases.append(pair(bytes(b), raw))
    for _ in range(4):
        cases.append(pair(blob[: rng.randrange(len(blob))], raw))
    cases.append(pair(save_st(state_dict), None))  # no JSON and no embedded config
    cases.append(pair(blob, "[1, 2]"))
    cases.append(pair(blob, "not json"))
    cases.append(pair(blob, json.dumps({**side, "config": {"model": 5}})))
    cases.append(pair(blob, json.dumps({**side, "config": {"train": {"max_iter": -5}}})))
    cases.append(pair(blob, json.dumps({**side, "config": {"model": {"head": {"nms_thresh": 5.0}}}})))
    cases.append(pair(blob, json.dumps({**side, "sha256": "0" * 64})))
    for t in ({**state_dict, name: state_dict[name] * float("nan")}, {**state_dict, name: state_dict[name].to(torch.int32)},
              {k: v for k, v in state_dict.items() if k != name}, {**state_dict, "extra": state_dict[name].clone()}):
        cases.append(pair(save_st(t, metadata={"format": "airdet-checkpoint/1", "config": json.dumps(side["config"])}),
                          raw, fix_hash=True))
    for path in cases:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                load_checkpoint(path)
        except CLEAR:
            tally.add("checkpoints", "refused", True)
            continue
        except Exception:
            tally.add("checkpoints", "other exception")
            continue
        tally.add("checkpoints", "accepted wrongly")


def onnx_folder_probes(det: Detector, tmp: Path, tally: Tally, rng: random.Random) -> None:
    """Tampered exported engine folders, opened by the torch-free runtime (``OnnxDetector``) and by the PyTorch-backed
    engine (``Detector.set_engine``): every one must be refused before a graph runs."""
    from airdet.runtime import OnnxDetector
    from airdet.runtime.onnx_engine import export_onnx

    good = tmp / "onnx"
    export_onnx(det.model, good)
    manifest = json.loads((good / "manifest.json").read_text())

    def variant(edit) -> Path:
        d = tmp / f"o{rng.randrange(10**9)}"
        shutil.copytree(good, d)
        edit(d)
        return d

    def set_manifest(**changes):
        return lambda d: (d / "manifest.json").write_text(json.dumps({**manifest, **changes}))

    def flip(name):
        def edit(d):
            b = bytearray((d / name).read_bytes())
            b[rng.randrange(len(b))] ^= rng.randrange(1, 256)
            (d / name).write_bytes(bytes(b))
        return edit

    def external(d):  # a graph that points ONNX Runtime at a file outside the folder, its record fixed to match
        path = d / "classes.onnx"
        path.write_bytes(path.read_bytes() + b"\x0a\x08location\x12\x0b/etc/passwd")
        files = dict(manifest["files"])
        files["classes.onnx"] = {"bytes": path.stat().st_size, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
        (d / "manifest.json").write_text(json.dumps({**manifest, "files": files}))

    def swap(d):  # the query graph where the class graph should be
        shutil.copy(d / "query.onnx", d / "classes.onnx")

    cases = [set_manifest(files={}), set_manifest(files={"query.onnx": manifest["files"]["query.onnx"]}),
             set_manifest(format="airdet-onnx/9"), set_manifest(num_anchors=10**9), set_manifest(rpn_stride=0),
             set_manifest(pre_nms_top_n="many"), set_manifest(detections_per_image=True),
             lambda d: (d / "manifest.json").write_text("not json"), lambda d: (d / "manifest.json").unlink(),
             lambda d: (d / "classes.onnx").unlink(), flip("classes.onnx"), flip("query.onnx"), flip("supports.onnx"),
             swap, external, lambda d: (d / "query.onnx").write_bytes(b""),
             set_manifest(files={**manifest["files"], "../escape.onnx": manifest["files"]["query.onnx"]})]
    for edit in cases:
        folder = variant(edit)
        for opener in (lambda f: OnnxDetector.from_onnx(f), lambda f: det.set_engine("onnxruntime", onnx_dir=f)):
            try:
                opener(folder)
            except CLEAR:
                tally.add("ONNX folders", "refused", True)
                continue
            except Exception as e:
                print(f"ONNX folder probe: {type(e).__name__}: {e}")
                tally.add("ONNX folders", "other exception")
                continue
            tally.add("ONNX folders", "accepted wrongly")
        det.set_engine("torch")


def api_probes(det: Detector, supports, tally: Tally) -> None:
    img = np.zeros((100, 120, 3), np.uint8)
    good = str(supports.image_path(sorted(supports.images)[0]))
    calls = [
        lambda: det.add_class("x", None, [[0, 0, 10, 10]]), lambda: det.add_class("x", [], []),
        lambda: det.add_class("x", [img], [[0, 0, 200, 10]]), lambda: det.add_class("x", [img], [[5, 5, 5, 9]]),
        lambda: det.add_class("x", [img], [[0, 0, float("nan"), 9]]), lambda: det.add_class("x", [img], [[1, 2, 3]]),
        lambda: det.add_class("x", [img, img], [[0, 0, 9, 9]]), lambda: det.add_class("", [img], [[0, 0, 9, 9]]),
        lambda: det.add_class(None, [img], [[0, 0, 9, 9]]), lambda: det.add_class("x", ["/no/such.jpg"], [[0, 0, 9, 9]]),
        lambda: det.add_class("x", [np.zeros((0, 5, 3), np.uint8)], [[0, 0, 1, 1]]),
        lambda: det.add_class("x", [np.full((20, 20), 2.0)], [[0, 0, 9, 9]]),
        lambda: det.add_class("x", [np.zeros((20, 20, 5), np.uint8)], [[0, 0, 9, 9]]),
        lambda: det.add_class("x", [np.zeros((20, 20), np.complex64)], [[0, 0, 9, 9]]),
        lambda: det.add_class(det.classes[0], [img], [[0, 0, 9, 9]]),
        lambda: det.detect(img, score_threshold=-1), lambda: det.detect(img, score_threshold=2),
        lambda: det.detect(img, score_threshold="a"), lambda: det.detect(img, score_threshold=float("nan")),
        lambda: det.detect(None), lambda: det.detect("/no/such.jpg"), lambda: det.detect(np.zeros((5, 5, 7))),
        lambda: det.detect_batch(None), lambda: det.detect_batch("abc"),
        lambda: det.detect_torch(torch.zeros(3, 10, 10)), lambda: det.detect_torch([torch.zeros(1, 10, 10)]),
        lambda: det.detect_torch([torch.zeros(3, 10, 10, dtype=torch.uint8)]),
        lambda: det.remove_class("no such class"), lambda: det.load_classes("/no/such.classes"),
        lambda: Detector.from_checkpoint("/no/such.safetensors"), lambda: det.add_class("x", [good], [[0, 0, 1e9, 5]]),
    ]
    reference = state(det)
    for call in calls:
        try:
            call()
        except CLEAR:
            tally.add("API arguments", "refused", state(det) == reference)
            continue
        except Exception:
            tally.add("API arguments", "other exception")
            continue
        tally.add("API arguments", "accepted wrongly")
    empty = det.detect_batch([])
    tally.add("API arguments", "accepted, unchanged" if empty == [] else "accepted wrongly")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="docs/benchmarks")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rng = random.Random(args.seed)
    tally = Tally()
    det = Detector.from_pretrained()
    supports = load_coco(DEMO / "supports" / "instances.json")
    for cid in sorted(supports.categories):
        anns = sorted(supports.annotations_of_category(cid), key=lambda a: a.id)[:3]
        det.add_class(supports.categories[cid], [supports.image_path(a.image_id) for a in anns],
                      [a.bbox_xyxy for a in anns])
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bank = tmp / "site.classes"
        det.save_classes(bank)
        bank_probes(det, bank, tmp, tally, rng)
        ckpt = tmp / "ckpt" / "airdet_lite0.safetensors"
        ckpt.parent.mkdir()
        shutil.copy(pretrained_path("airdet_lite0"), ckpt)
        shutil.copy(config_path(pretrained_path("airdet_lite0")), config_path(ckpt))
        checkpoint_probes(ckpt, tmp, tally, rng)
        onnx_folder_probes(det, tmp, tally, rng)
    api_probes(det, supports, tally)
    cols = ["tried", "refused", "state kept", "accepted wrongly", "accepted, unchanged", "other exception"]
    command = f"python benchmarks/integrity_probes.py --seed {args.seed}"
    lines = ["# Integrity probes", "", f"`{command}` (shipped airdet_lite0, a 5-class bank of the demo set). "
             "*accepted, unchanged*: a mutation that left a valid file with the same content (e.g. a flipped byte "
             "in unused header padding), or a valid edge input. A bank without its content hash is refused (only "
             "`load_classes(verify=False)` loads one); a bank crafted with both hashes recomputed is internally "
             "consistent and only a signature could tell it from a legitimate one: banks are not signed "
             "(docs/security.md). *ONNX folders*: each tampered folder opened by the torch-free runtime and by the "
             "PyTorch-backed engine.", "",
             "| probes | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for kind, r in tally.rows.items():
        lines.append(f"| {kind} | " + " | ".join(str(r[c]) for c in cols) + " |")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "integrity_probes.json").write_text(json.dumps({"command": command, "rows": tally.rows}, indent=2))
    (out / "integrity_probes.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
