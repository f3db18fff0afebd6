"""`airdet classes`: banks built from boxes or a COCO file, listed, pruned and drawn; other models' banks refused."""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from airdet.api import Detector
from airdet.classes import ClassBankError, read_header
from airdet.cli import main
from tests.conftest import build_tiny, tiny_config
from tests.fixtures import make_coco


def coco_args(coco, path=None):
    return ["--from-coco", str(path or coco), "--images", str(coco.parent / "images")]


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("classes")
    a = Detector(build_tiny(seed=0), tiny_config()).save(tmp / "a.safetensors")
    b = Detector(build_tiny(seed=1), tiny_config()).save(tmp / "b.safetensors")
    coco = make_coco(tmp / "coco", n_images=6)
    return a, b, coco


def test_add_list_remove_show(ckpts, tmp_path, capsys):
    a, _, coco = ckpts
    data = json.loads(coco.read_text())
    imgs = {i["id"]: coco.parent / "images" / i["file_name"] for i in data["images"]}
    anns = [x for x in data["annotations"] if x["category_id"] == 1][:2]
    args = []
    for x in anns:
        bx, by, bw, bh = x["bbox"]
        args += ["--image", str(imgs[x["image_id"]]), "--box", f"{bx},{by},{bx + bw},{by + bh}"]
    bank = tmp_path / "site.classes"
    assert main(["classes", "add", "helmet", *args, "--bank", str(bank), "--checkpoint", str(a)]) == 0
    assert main(["classes", "add", "vest", *args[:4], "--bank", str(bank), "--checkpoint", str(a)]) == 0
    capsys.readouterr()
    assert main(["classes", "list", "--bank", str(bank)]) == 0
    out = capsys.readouterr().out
    assert "2 classes, model airdet_lite0 (a.safetensors)" in out and "helmet  (2 shots)" in out
    assert "vest  (1 shot)" in out
    # the stored crops are what the model was given: the detector's own crops
    det = Detector.from_checkpoint(a)
    det.load_classes(bank)
    crops = det.class_supports("helmet")
    assert crops.crops.shape == (2, 64, 64, 3) and crops.boxes.shape == (2, 4)
    assert main(["classes", "show", "--bank", str(bank), "--out", str(tmp_path / "sheet.png")]) == 0
    with Image.open(tmp_path / "sheet.png") as sheet:
        assert sheet.size[1] > 2 * 128 and sheet.size[0] > 180 + 2 * 128
    assert main(["classes", "remove", "helmet", "--bank", str(bank)]) == 0
    assert read_header(bank)["names"] == ["vest"]
    assert main(["classes", "remove", "helmet", "--bank", str(bank)]) == 2
    assert "no class named 'helmet'" in capsys.readouterr().err
    # a duplicate is refused and the file is unchanged
    before = bank.read_bytes()
    assert main(["classes", "add", "vest", *args[:4], "--bank", str(bank), "--checkpoint", str(a)]) == 2
    assert "already registered" in capsys.readouterr().err and bank.read_bytes() == before


def test_undo_puts_the_bank_back_as_before_its_last_change_and_again_redoes_it(ckpts, tmp_path, capsys):
    a, _, coco = ckpts
    data = json.loads(coco.read_text())
    x = data["annotations"][0]
    image = coco.parent / "images" / next(i["file_name"] for i in data["images"] if i["id"] == x["image_id"])
    bx, by, bw, bh = x["bbox"]
    shot = ["--image", str(image), "--box", f"{bx},{by},{bx + bw},{by + bh}", "--checkpoint", str(a)]
    elsewhere = ["--image", str(image), "--box", f"0,0,{bw},{bh}", "--checkpoint", str(a)]
    bank = tmp_path / "site.classes"
    assert main(["classes", "undo", "--bank", str(bank)]) == 2
    assert "nothing to undo" in capsys.readouterr().err and not bank.exists()
    assert main(["classes", "add", "helmet", *shot, "--bank", str(bank)]) == 0
    one = bank.read_bytes()
    assert main(["classes", "add", "vest", *shot, "--bank", str(bank)]) == 0
    two = bank.read_bytes()
    capsys.readouterr()
    assert main(["classes", "undo", "--bank", str(bank)]) == 0
    assert "'vest' removed" in capsys.readouterr().out and bank.read_bytes() == one
    assert main(["classes", "undo", "--bank", str(bank)]) == 0  # redo
    assert "'vest' back" in capsys.readouterr().out and bank.read_bytes() == two
    assert main(["classes", "remove", "helmet", "--bank", str(bank)]) == 0
    assert main(["classes", "undo", "--bank", str(bank)]) == 0 and bank.read_bytes() == two
    assert main(["classes", "add-negatives", "vest", *elsewhere, "--bank", str(bank)]) == 0
    assert main(["classes", "undo", "--bank", str(bank)]) == 0
    assert "the same classes" in capsys.readouterr().out and bank.read_bytes() == two
    # a refused change records nothing: undo still undoes the last change made
    assert main(["classes", "add", "vest", *shot, "--bank", str(bank)]) == 2
    assert main(["classes", "undo", "--bank", str(bank)]) == 0 and read_header(bank)["names"] == ["helmet", "vest"]
    assert main(["classes", "undo", "--bank", str(bank)]) == 0 and bank.read_bytes() == two
    # the first change made the bank: undone, there is none; a damaged record is refused and nothing changes
    fresh = tmp_path / "fresh.classes"
    assert main(["classes", "add", "helmet", *shot, "--bank", str(fresh)]) == 0
    assert main(["classes", "undo", "--bank", str(fresh)]) == 0 and not fresh.exists()
    assert "is gone" in capsys.readouterr().out
    (tmp_path / "site.classes.undo").write_bytes(b"not a bank")
    assert main(["classes", "undo", "--bank", str(bank)]) == 2 and bank.read_bytes() == two


def test_a_bank_from_another_model_is_refused_naming_both(ckpts, tmp_path, capsys):
    a, b, coco = ckpts
    bank = tmp_path / "site.classes"
    assert main(["classes", "add", *coco_args(coco), "--shots", "2", "--bank", str(bank), "--checkpoint", str(a),
                 "--no-progress"]) == 0
    assert read_header(bank)["names"] == ["star", "ring", "cross"]
    capsys.readouterr()
    assert main(["classes", "add", *coco_args(coco), "--bank", str(bank), "--checkpoint", str(b),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "different model" in err and "a.safetensors" in err and "b.safetensors" in err


def test_from_coco_is_all_or_nothing(ckpts, tmp_path, capsys):
    a, _, coco = ckpts
    data = json.loads(coco.read_text())
    data["categories"].append({"id": 9, "name": "ghost"})  # no box
    bad = coco.parent / "bad.json"
    bad.write_text(json.dumps(data))
    bank = tmp_path / "site.classes"
    assert main(["classes", "add", *coco_args(coco, bad), "--bank", str(bank), "--checkpoint", str(a),
                 "--no-progress"]) == 2
    assert "'ghost' has no (non-crowd) box" in capsys.readouterr().err
    assert not bank.exists()


def test_tampered_bank_files_are_refused_with_the_reason(ckpts, tmp_path):
    from safetensors.torch import load_file, save_file

    a, _, coco = ckpts
    bank = tmp_path / "site.classes"
    assert main(["classes", "add", *coco_args(coco), "--shots", "1", "--bank", str(bank), "--checkpoint",
                 str(a), "--no-progress"]) == 0
    meta = read_header(bank)
    det = Detector.from_checkpoint(a)
    tensors = load_file(bank)
    header = {"format": "airdet-classes/1", "model_fingerprint": meta["model_fingerprint"], "model_name": "x",
              "names": json.dumps(meta["names"]), "shots": json.dumps(meta["shots"])}

    def write(tensors, **changes):
        path = tmp_path / f"t{len(list(tmp_path.glob('t*.classes')))}.classes"
        save_file(tensors, path, metadata={**header, **changes})
        return path

    cases = [
        (write(tensors, names=json.dumps(["a", "b"]), shots="[1, 1]"), "should be floats with one row per class"),
        (write(tensors, names=json.dumps(["a", "a", "b"])), "distinct non-empty strings"),
        (write(tensors, shots="[1, 0, 1]"), "one positive shot count"),
        (write(tensors, names="not json"), "not JSON"),
        (write({**tensors, "roi": tensors["roi"].to(dtype=__import__("torch").int32)}), "should be floats"),
        (write({**tensors, "roi": tensors["roi"] * float("nan")}), "non-finite"),
        (write({k: v for k, v in tensors.items() if k != "roi"}), "'roi' should be floats"),
        (write({**tensors, "extra": tensors["roi"].clone()}), r"unexpected tensors \['extra'\]"),
        (write({**tensors, "roi": tensors["roi"][:, :, :2].clone()}), "has rows of shape"),
        (write({**tensors, "support_boxes.0": tensors["support_boxes.0"][:, :2].clone()}), "support crops of class 'star'"),
        (write({**tensors, "support.1.0": tensors["support.1.0"][:40].clone()}), "support crops of class 'ring'"),
        (write(tensors, model_fingerprint="0" * 16), "different model"),
        (write(tensors, format="airdet-classes/9"), "not an airdet class bank"),
    ]
    det.add_class("keep", [np.zeros((40, 40, 3), np.uint8)], [[2, 2, 30, 30]])
    for path, message in cases:  # files without their contents' SHA-256: read as trusted, each fault still named
        with pytest.raises(ClassBankError, match=message):
            det.load_classes(path, verify=False)
        assert det.classes == ["keep"]
    with pytest.raises(ClassBankError, match="records no SHA-256 of its contents"):
        det.load_classes(write(tensors))  # by default a file that cannot be verified is refused
    assert det.classes == ["keep"]


def test_coco_categories_with_one_name_or_only_dropped_boxes_are_refused_with_the_reason(tmp_path):
    from airdet.classes.coco import coco_shots

    Image.new("RGB", (20, 20)).save(tmp_path / "a.jpg")
    base = {"images": [{"id": 1, "file_name": "a.jpg", "width": 20, "height": 20}]}
    dup = tmp_path / "dup.json"
    dup.write_text(json.dumps({**base, "annotations": [],
                               "categories": [{"id": 1, "name": "cup"}, {"id": 2, "name": "cup"}]}))
    with pytest.raises(ValueError, match="categories 1 and 2 are both named 'cup'"):
        coco_shots(dup, tmp_path)
    outside = tmp_path / "outside.json"
    outside.write_text(json.dumps({**base, "categories": [{"id": 1, "name": "cup"}],
                                   "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [50, 50, 5, 5]}]}))
    with pytest.raises(ValueError, match="no \\(non-crowd\\) box .*1 box outside its image"):
        coco_shots(outside, tmp_path)


def test_add_shots_appends_to_a_banked_class(ckpts, tmp_path, capsys):
    a, _, coco = ckpts
    data = json.loads(coco.read_text())
    imgs = {i["id"]: coco.parent / "images" / i["file_name"] for i in data["images"]}
    args = []
    for x in [x for x in data["annotations"] if x["category_id"] == 1][:3]:
        bx, by, bw, bh = x["bbox"]
        args += ["--image", str(imgs[x["image_id"]]), "--box", f"{bx},{by},{bx + bw},{by + bh}"]
    bank, whole = tmp_path / "site.classes", tmp_path / "whole.classes"
    ck = ["--checkpoint", str(a)]
    assert main(["classes", "add", "helmet", *args[:8], "--bank", str(bank), *ck]) == 0
    assert main(["classes", "add-shots", "helmet", *args[8:], "--bank", str(bank), *ck]) == 0
    assert "'helmet': 3 shots (added 1)" in capsys.readouterr().out
    assert main(["classes", "add", "helmet", *args, "--bank", str(whole), *ck]) == 0
    one, two = Detector.from_checkpoint(a), Detector.from_checkpoint(a)
    one.load_classes(bank)
    two.load_classes(whole)
    # the bank keeps its crops as JPEG, so the banked shots are re-encoded from their decoded crops: the same
    # prototype within that rounding
    p1, p2 = one.class_entries()[0].prototype.roi, two.class_entries()[0].prototype.roi
    assert float((p1 - p2).norm() / p2.norm()) < 0.1
    # an unknown class, a missing bank: a clear error, the bank unchanged
    before = bank.read_bytes()
    assert main(["classes", "add-shots", "vest", *args[:4], "--bank", str(bank), *ck]) == 2
    assert "has no class 'vest'; its classes: helmet" in capsys.readouterr().err
    assert main(["classes", "add-shots", "helmet", *args[:4], "--bank", str(tmp_path / "none.classes"), *ck]) == 2
    assert "no such bank file" in capsys.readouterr().err and bank.read_bytes() == before
    assert main(["classes", "add-shots", "helmet", *args[:4], "--max-shots", "2", "--bank", str(bank), *ck]) == 0
    assert read_header(bank)["shots"] == [2]


def test_add_negatives_to_a_class_and_to_every_class(ckpts, tmp_path, capsys):
    a, _, coco = ckpts
    data = json.loads(coco.read_text())
    imgs = {i["id"]: coco.parent / "images" / i["file_name"] for i in data["images"]}
    shots = []
    for x in [x for x in data["annotations"] if x["category_id"] == 1][:2]:
        bx, by, bw, bh = x["bbox"]
        shots += ["--image", str(imgs[x["image_id"]]), "--box", f"{bx},{by},{bx + bw},{by + bh}"]
    bank, ck = tmp_path / "site.classes", ["--checkpoint", str(a)]
    assert main(["classes", "add", "helmet", *shots, "--bank", str(bank), *ck]) == 0
    other = ["--image", str(next(iter(imgs.values()))), "--box", "0,0,30,30"]
    assert main(["classes", "add-negatives", "helmet", *other, "--bank", str(bank), *ck]) == 0
    assert "'helmet': 1 negative (added 1)" in capsys.readouterr().out
    assert main(["classes", "add-negatives", "--all", *other, *other, "--bank", str(bank), *ck]) == 0
    assert "every class: 2 negatives (added 2)" in capsys.readouterr().out
    assert main(["classes", "list", "--bank", str(bank)]) == 0
    out = capsys.readouterr().out
    assert "helmet  (2 shots, 1 negative)" in out and "negatives guarding every class: 2" in out
    det = Detector.from_checkpoint(a)
    det.load_classes(bank)
    assert det.negative_counts() == {"helmet": 1, None: 2}
    # refused, the bank unchanged: the class's own shot, no name and no --all, both
    before = bank.read_bytes()
    assert main(["classes", "add-negatives", "helmet", *shots[:4], "--bank", str(bank), *ck]) == 2
    assert "own shot 0" in capsys.readouterr().err
    assert main(["classes", "add-negatives", *other, "--bank", str(bank), *ck]) == 2
    assert main(["classes", "add-negatives", "helmet", "--all", *other, "--bank", str(bank), *ck]) == 2
    assert "or --all" in capsys.readouterr().err and bank.read_bytes() == before


def test_calibrate_a_bank_against_frames_of_the_place_and_detect_with_calibrated_scores(ckpts, tmp_path, capsys):
    a, _, coco = ckpts
    bank = tmp_path / "site.classes"
    assert main(["classes", "add", *coco_args(coco), "--shots", "2", "--bank", str(bank), "--checkpoint", str(a),
                 "--no-progress"]) == 0
    before = bank.read_bytes()
    # one source of frames, not both or neither; a bad rate: refused, the bank untouched
    for bad, why in ((["--background", str(coco.parent / "images"), *coco_args(coco)], "one of them"),
                     ([], "one of them"),
                     (["--background", str(coco.parent / "images"), "--rate", "0"], "--rate: false alarms per frame"),
                     (["--background", str(coco.parent / "images"), "--rate", "inf"], "a number in (0, 100]")):
        assert main(["classes", "calibrate", "--bank", str(bank), "--checkpoint", str(a), *bad]) == 2
        assert why in capsys.readouterr().err
    assert bank.read_bytes() == before
    assert main(["classes", "calibrate", "--bank", str(bank), "--checkpoint", str(a), *coco_args(coco),
                 "--frames", "4", "--rate", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "against 4 frames (their objects left out)" in out and "shift" in out
    meta = read_header(bank)
    assert len(meta["calibration"]) == len(meta["names"]) and all(v >= 0 for v in meta["calibration"])
    det = Detector.from_checkpoint(a)
    det.load_classes(bank)
    assert all(e.calibration is not None for e in det.class_entries())
    assert main(["classes", "calibrate", "--bank", str(bank), "--checkpoint", str(a),
                 "--background", str(coco.parent / "images"), "--frames", "3"]) == 0
    assert "against 3 frames (holding none of the classes)" in capsys.readouterr().out
    out_dir = tmp_path / "det"
    assert main(["detect", "--bank", str(bank), "--source", str(coco.parent / "images"), "--checkpoint", str(a),
                 "--out", str(out_dir), "--calibrated-scores", "--draw", "none", "--no-progress"]) == 0
    assert (out_dir / "detections.jsonl").is_file()


def test_shots_frames_kept_beside_the_bank_calibrate_it_and_follow_its_classes(ckpts, tmp_path, capsys, monkeypatch):
    from airdet.classes import shot_frames

    a, _, coco = ckpts
    images = sorted((coco.parent / "images").glob("*"))
    bank = tmp_path / "site.classes"
    base = ["--bank", str(bank), "--checkpoint", str(a)]
    assert main(["classes", "calibrate", *base[:2], "--shots-frames"] + base[2:]) == 2  # no bank yet
    capsys.readouterr()
    assert main(["classes", "add", "star", "--image", str(images[0]), "--box", "10,10,60,60", "--image",
                 str(images[1]), "--box", "5,5,50,50", *base, "--keep-frames", "--no-progress"]) == 0
    assert "kept 2 shot frames" in capsys.readouterr().out
    folder = shot_frames.frames_dir(bank)
    record = json.loads((folder / "frames.json").read_text())
    assert len(record["images"]) == 2 and [c["name"] for c in record["categories"]] == ["star"]
    assert all((folder / im["file_name"]).read_bytes() == images[k].read_bytes()
               for k, im in enumerate(record["images"]))
    # a second class on a frame already kept: stored once, both boxes on it
    assert main(["classes", "add", "ring", "--image", str(images[0]), "--box", "70,70,110,110", *base,
                 "--keep-frames", "--no-progress"]) == 0
    record = json.loads((folder / "frames.json").read_text())
    assert len(record["images"]) == 2 and len(record["annotations"]) == 3
    assert main(["classes", "calibrate", *base, "--shots-frames", "--rate", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "against 2 frames (their objects left out)" in out and "shift" in out
    assert all(v >= 0 for v in read_header(bank)["calibration"])
    # removing a class takes its boxes, and the frames only it was boxed on
    assert main(["classes", "remove", "star", "--bank", str(bank)]) == 0
    record = json.loads((folder / "frames.json").read_text())
    assert [c["name"] for c in record["categories"]] == ["ring"] and len(record["images"]) == 1
    assert sorted(p.name for p in folder.iterdir()) == sorted(["frames.json", record["images"][0]["file_name"]])
    # bounded: past MAX_FRAMES the oldest go first
    monkeypatch.setattr(shot_frames, "MAX_FRAMES", 2)
    r = shot_frames.keep_frames(bank, "ring", images[2:4], [[0, 0, 20, 20]] * 2)
    assert r == {"frames": 2, "dropped": 1}
    kept = [im["source"] for im in json.loads((folder / "frames.json").read_text())["images"]]
    assert kept == [str(images[2]), str(images[3])]
    with pytest.raises(ValueError, match="not an image file"):
        shot_frames.keep_frames(bank, "ring", [tmp_path / "nope.jpg"], [[0, 0, 5, 5]])
    empty = tmp_path / "other.classes"
    with pytest.raises(ValueError, match="no shots' frames are kept beside"):
        shot_frames.shots_frames_coco(empty)


def test_a_crafted_bank_header_is_refused_before_anything_is_allocated(ckpts, tmp_path):
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file

    from airdet.classes.bank_file import header_sha256

    a, _, coco = ckpts
    bank = tmp_path / "site.classes"
    assert main(["classes", "add", *coco_args(coco), "--shots", "1", "--bank", str(bank), "--checkpoint",
                 str(a), "--no-progress"]) == 0
    with safe_open(str(bank), framework="numpy") as f:
        header = f.metadata()
    tensors = load_file(bank)
    det = Detector.from_checkpoint(a)

    def crafted(**changes):
        """The bank with its header edited and, as an attacker would, its header hash recomputed."""
        meta = {**header, **changes}
        meta["header_sha256"] = header_sha256(meta)
        path = tmp_path / f"c{len(list(tmp_path.glob('c*.classes')))}.classes"
        save_file(tensors, path, metadata=meta)
        return path

    n = len(json.loads(header["names"]))
    edited = tmp_path / "edited.classes"
    save_file(tensors, edited, metadata={**header, "shots": json.dumps([1] * (n - 1) + [2])})  # hash left as it was
    cases = [
        (edited, "its header does not match the SHA-256"),
        (crafted(shots=json.dumps([10**12] * n)), "at most 1000"),  # was read as 10^12 JPEGs to decode
        (crafted(negatives=json.dumps([10**9] * n)), "at most 1000"),
        (crafted(shared_negatives="9" * 50), "at most 1000"),
        (crafted(calibration=json.dumps([10**400 if i == 0 else None for i in range(n)])), "calibration within"),
        (crafted(calibration=json.dumps([1e300] + [None] * (n - 1))), "calibration within"),
        (crafted(names=json.dumps(["bad\x1b[2Jname"] + json.loads(header["names"])[1:])), "control"),
        (crafted(model_name="\x1b[2J" * 1000), "model name is not a printable name"),  # printed in messages
        (crafted(negative_offsets="another rule"), "unknown rule 'another rule'"),
    ]
    for path, message in cases:
        with pytest.raises(ClassBankError, match=message):
            det.load_classes(path)
        assert det.classes == []
    # a support crop that is a decompression bomb, or not a JPEG / PNG, is a damaged crop, not a traceback
    big = np.frombuffer(__import__("tests.sources.test_pixel_caps", fromlist=["png_header"]).png_header(40_000, 40_000),
                        np.uint8)
    key = next(k for k in tensors if k.startswith("support.0."))
    bomb = tmp_path / "bomb.classes"
    bombed = {**tensors, key: big}
    from airdet.classes.bank_file import content_sha256
    meta = {**header, "content_sha256": content_sha256(bombed)}
    meta["header_sha256"] = header_sha256(meta)
    save_file(bombed, bomb, metadata=meta)
    with pytest.raises(ClassBankError, match="support crops of class"):
        det.load_classes(bomb)

