import json

import numpy as np
import pytest
from PIL import Image

from airdet.data.dataset import DatasetError, load_coco
from airdet.data.lvis import load_lvis, normalise_name
from airdet.data.splits import COCO_NOVEL_IDS, LVIS_SPLITS, coco_split, lvis_split
from airdet.data.voc import load_voc
from tests.fixtures import make_coco, make_voc


def test_coco_loads_and_indexes(tmp_path):
    ds = load_coco(make_coco(tmp_path, 6), tmp_path / "images")
    assert len(ds.images) == 6 and set(ds.categories.values()) == {"star", "ring", "cross"}
    a = ds.annotations[0]
    assert ds.annotations_of_image(a.image_id)[0] is a
    x1, y1, x2, y2 = a.bbox_xyxy
    assert 0 <= x1 < x2 <= 160 and 0 <= y1 < y2 <= 120
    assert ds.image_path(a.image_id).is_file()
    assert ds.skipped == {}


def _edit(path, fn):
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def test_coco_bad_boxes_are_skipped_and_counted(tmp_path):
    path = make_coco(tmp_path, 4)
    def corrupt(d):
        d["annotations"][0]["bbox"] = [10, 10, 0, 20]          # zero area
        d["annotations"][1]["bbox"] = [150, 100, 50, 50]       # far outside a 160x120 image
        d["annotations"][2]["bbox"][2] += 0.5                  # sticks out by < 1 px: clipped, kept if at edge
    _edit(path, corrupt)
    ds = load_coco(path, tmp_path / "images")
    assert ds.skipped["zero-area box"] == 1 and ds.skipped["box outside its image"] == 1
    n = len(json.loads(path.read_text())["annotations"])
    assert len(ds.annotations) == n - 2


def test_coco_unknown_category_and_missing_files(tmp_path):
    path = make_coco(tmp_path, 4)
    (tmp_path / "images" / "0002.jpg").unlink()
    with pytest.raises(DatasetError, match="1 image files missing"):
        load_coco(path, tmp_path / "images")
    ds = load_coco(path, tmp_path / "images", missing="skip")
    assert ds.skipped["missing image file"] == 1 and 2 not in ds.images
    assert all(a.image_id != 2 for a in ds.annotations)
    _edit(path, lambda d: d["annotations"][0].update(category_id=99))
    with pytest.raises(DatasetError, match="unknown category id 99"):
        load_coco(path, tmp_path / "images", missing="skip")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        load_coco(tmp_path / "bad.json")


def test_voc_conversion(tmp_path):
    ds = load_voc(make_voc(tmp_path))
    assert len(ds.images) == 2 and len(ds.categories) == 20
    dog = [a for a in ds.annotations if ds.categories[a.category_id] == "dog"][0]
    assert dog.bbox_xywh == [10.0, 20.0, 50.0, 60.0]  # 1-based inclusive -> 0-based xywh
    assert ds.skipped["difficult object"] == 1
    assert len(load_voc(tmp_path, keep_difficult=True).annotations) == 3


def test_lvis_names_synonyms_and_paper_splits(tmp_path):
    (tmp_path / "val2017").mkdir()
    Image.fromarray(np.zeros((50, 60, 3), np.uint8)).save(tmp_path / "val2017" / "000000000001.jpg")
    cats = [{"id": i + 1, "name": n.replace(" ", "_") + ("_(for_cooking)" if n == "pan" else ""), "synonyms": []}
            for i, n in enumerate(LVIS_SPLITS[1])]
    data = {"images": [{"id": 1, "width": 60, "height": 50, "coco_url": "http://x/val2017/000000000001.jpg"}],
            "annotations": [{"id": 1, "image_id": 1, "category_id": 10, "bbox": [1, 1, 20, 20]}], "categories": cats}
    path = tmp_path / "lvis.json"
    path.write_text(json.dumps(data))
    ds, syn = load_lvis(path)  # LVIS v1 names images by the tail of coco_url
    assert ds.images[1].file_name == "val2017/000000000001.jpg"
    assert normalise_name("pan_(for_cooking)") == "pan" and normalise_name("Christmas_tree") == "christmas tree"
    ids = lvis_split(syn, 1)
    assert len(ids) == 16 and ds.categories[ids[9]] == "pan_(for_cooking)"
    with pytest.raises(DatasetError, match="cannot resolve"):
        lvis_split(syn, 2)


def test_coco_protocol_split(tmp_path):
    ds = load_coco(make_coco(tmp_path, 2), tmp_path / "images")
    ds.categories = {i: f"c{i}" for i in range(1, 91) if i not in (12, 26, 29, 30, 45, 66, 68, 69, 71, 83)}
    novel, base = coco_split(ds, "novel"), coco_split(ds, "base")
    assert novel == list(COCO_NOVEL_IDS) and len(novel) == 20 and len(base) == 60
    assert not set(novel) & set(base)


def test_voc_lvis_and_coco_copies_of_one_set_evaluate_identically(tmp_path):
    """End to end through `airdet eval`: the same scenes and integer boxes written as COCO, PASCAL VOC (1-based XML)
    and LVIS (images named by coco_url) give the same support groups, detections and metrics."""
    from airdet.cli import main

    names = {"star": "bird", "ring": "bottle", "cross": "cat"}  # VOC class names, VOC's alphabetical ids
    path = make_coco(tmp_path, 10, seed=4, category_ids={"star": 3, "ring": 5, "cross": 8})
    coco = json.loads(path.read_text())
    for c in coco["categories"]:
        c["name"] = names[c["name"]]
    for a in coco["annotations"]:
        x1, y1, w, h = a["bbox"]
        x1, y1, x2, y2 = round(x1), round(y1), round(x1 + w), round(y1 + h)
        a["bbox"] = [x1, y1, x2 - x1, y2 - y1]
    path.write_text(json.dumps(coco))
    voc = tmp_path / "voc"
    for d in ("Annotations", "JPEGImages", "ImageSets/Main"):
        (voc / d).mkdir(parents=True)
    cat_name = {c["id"]: c["name"] for c in coco["categories"]}
    for im in coco["images"]:
        (voc / "JPEGImages" / im["file_name"]).write_bytes((tmp_path / "images" / im["file_name"]).read_bytes())
        objs = "".join(
            f"<object><name>{cat_name[a['category_id']]}</name><difficult>0</difficult><bndbox>"
            f"<xmin>{a['bbox'][0] + 1}</xmin><ymin>{a['bbox'][1] + 1}</ymin><xmax>{a['bbox'][0] + a['bbox'][2]}</xmax>"
            f"<ymax>{a['bbox'][1] + a['bbox'][3]}</ymax></bndbox></object>"
            for a in coco["annotations"] if a["image_id"] == im["id"])
        (voc / "Annotations" / f"{im['file_name'][:-4]}.xml").write_text(
            f"<annotation><filename>{im['file_name']}</filename><size><width>{im['width']}</width><height>"
            f"{im['height']}</height><depth>3</depth></size>{objs}</annotation>")
    (voc / "ImageSets/Main/val.txt").write_text("".join(im["file_name"][:-4] + "\n" for im in coco["images"]))
    lvis = dict(coco, images=[{k: v for k, v in im.items() if k != "file_name"} | {"coco_url": f"http://x/images/"
                                                                                   f"{im['file_name']}"}
                              for im in coco["images"]],
                categories=[dict(c, synonyms=[]) for c in coco["categories"]])
    (tmp_path / "lvis.json").write_text(json.dumps(lvis))
    common = ["--method", "template", "--support-fraction", "0.4", "--shots", "1", "--groups", "2",
              "--classes", "bird", "bottle", "cat"]
    reports = []
    for source in (["--coco", str(path), "--images", str(tmp_path / "images")], ["--voc", str(voc)],
                   ["--lvis", str(tmp_path / "lvis.json")]):
        out = tmp_path / f"out{len(reports)}"
        assert main(["eval", *source, *common, "--out", str(out)]) == 0
        reports.append(json.loads((out / "report.json").read_text()))
    first = reports[0]["shots"]["1"]
    assert first["groups"][0]["num_detections"] > 0
    for other in reports[1:]:
        assert [g["supports"] for g in other["shots"]["1"]["groups"]] == [g["supports"] for g in first["groups"]]
        assert other["shots"]["1"]["mean"] == pytest.approx(first["mean"])


@pytest.mark.parametrize("file_name", ["../outside.jpg", "/etc/passwd", "sub/../../outside.jpg"])
def test_coco_file_names_that_leave_the_image_folder_are_refused(tmp_path, file_name):
    import json

    from airdet.data.dataset import DatasetError, load_coco

    (tmp_path / "imgs").mkdir()
    (tmp_path / "outside.jpg").write_bytes(b"")
    path = tmp_path / "imgs" / "a.json"
    path.write_text(json.dumps({"images": [{"id": 1, "file_name": file_name, "width": 10, "height": 10}],
                                "annotations": [], "categories": [{"id": 1, "name": "a"}]}))
    with pytest.raises(DatasetError, match="leaves the image folder"):
        load_coco(path, missing="skip")
    assert len(load_coco(path, missing="skip", allow_outside=True).images) == (0 if file_name.startswith("sub") else 1)
