import json

import pytest
import torch

from airdet.synth.build import SPLITS, build
from airdet.synth.synthetic import SyntheticEpisodes
from airdet.data.dataset import load_coco
from airdet.data.episodes import EpisodeSampler, collate_episodes, episode_inputs


@pytest.fixture
def tiny(tiny_bench):
    return tiny_bench


def test_tiny_build_layout_and_stats(tiny):
    out, manifest = tiny
    for split in SPLITS:
        test = load_coco(out / split / "test" / "instances.json")
        sup = load_coco(out / split / "supports" / "instances.json")
        assert len(test.images) == 16 and len(test.categories) >= 2
        assert set(test.categories) == set(sup.categories)
        assert all(len(sup.annotations_of_image(i)) == 1 for i in sup.images)  # one box per support image
    stats = json.loads((out / "stats.json").read_text())
    assert set(stats["size_histogram"]) >= {"small (<32^2)", "medium"}
    assert (out / "contact_sheet.jpg").is_file()
    assert manifest["generator_version"] and manifest["seed"] == 0 and manifest["sources"]


def test_splits_are_disjoint(tiny):
    out, _ = tiny
    meta = json.loads((out / "splits.json").read_text())
    seen = {n: "base" for n in meta["base"]}
    for split, classes in meta["novel"].items():
        for c in classes:
            for asset in set(c["query_assets"]) | set(c["support_assets"]):
                assert seen.setdefault(asset, split) == split, f"{asset} in {seen[asset]} and {split}"
        if split.endswith("category"):
            for c in classes:  # category level: supports are other members than the queries
                assert not set(c["query_assets"]) & set(c["support_assets"])
    photo = [a for a in meta["base_assets"].values() if a["domain"] == "photo"]
    assert photo == [], "training must never see the photo domain"


@pytest.mark.slow
def test_same_seed_same_bytes(tiny, tmp_path):
    _, first = tiny
    again = build("tiny", tmp_path / "again", progress=False)
    assert again["files"] == first["files"] and again["sources"] == first["sources"]
    other = build("tiny", tmp_path / "other", seed=1, progress=False)
    assert other["files"] != first["files"]


def test_on_the_fly_episodes_feed_training(tiny):
    out, _ = tiny
    ds = SyntheticEpisodes(out, shots=2, ways=2, support_size=64, seed=3, repeats=2)
    a, b = ds[(0, 4)], ds[(0, 4)]
    assert torch.equal(a["image"], b["image"]) and torch.equal(a["support_crops"], b["support_crops"])
    c = ds[(0, 5)]
    assert not torch.equal(a["image"], c["image"])  # new scene at every draw
    assert a["support_crops"].shape == (2, 2, 3, 64, 64) and a["category_ids"][0] != a["category_ids"][1]
    batch = collate_episodes([ds[x] for x in list(EpisodeSampler(len(ds), num_draws=2))])
    inp = episode_inputs(batch)
    assert len(inp["images"]) == 2 and inp["crops"].shape[0] == 4


def test_evaluator_reads_a_stored_split(tiny):
    from airdet.baselines import TemplateMatcher
    from airdet.evaluation.evaluate import EvalConfig, evaluate

    out, _ = tiny
    test = load_coco(out / "indomain_instance" / "test" / "instances.json")
    sup = load_coco(out / "indomain_instance" / "supports" / "instances.json")
    subset = test.subset(set(sorted(test.images)[:4]))
    report = evaluate(TemplateMatcher(), subset, sorted(test.categories),
                      support_source=sup, cfg=EvalConfig(shots=[1], seeds=[0]), progress=False)
    group = report["shots"][1]["groups"][0]
    assert report["num_test_images"] == 4 and set(report["classes"]) == set(test.categories)
    # Supports come from the split's own support pool, never from its test images.
    used = {s["image_id"] for shots in group["supports"].values() for s in shots}
    assert used <= set(sup.images) and all(len(v) == 1 for v in group["supports"].values())
    assert group["num_detections"] > 0


def test_training_on_the_fly_from_the_benchmark(tiny, tmp_path):
    from airdet.config import load_config
    from airdet.training.train import train
    from tests.conftest import TINY

    out, _ = tiny
    cfg = load_config("airdet_lite0", TINY + [f"data.synthetic={out}", "data.shots=2", "data.num_workers=0",
                                              "train.batch_size=2", "train.max_iter=2", "train.device=cpu",
                                              f"train.output_dir={tmp_path / 'run'}", "train.log_period=1"])
    summary = train(cfg, progress=False)
    assert summary["iterations"] == 2 and (tmp_path / "run" / "model_final.safetensors").is_file()


def test_source_loading_keeps_pils_decompression_bomb_limit(tmp_path):
    """Loading the benchmark's sources lifts PIL's pixel limit only while it opens them (it used to switch the guard
    off for the whole process)."""
    import numpy as np
    from PIL import Image

    from airdet.synth.sources import load_background, load_file_cutout

    rgba = np.zeros((300, 300, 4), np.uint8)
    rgba[50:250, 60:240] = (200, 30, 30, 255)
    Image.fromarray(rgba).save(tmp_path / "cut.png")
    Image.fromarray(np.full((300, 400, 3), 90, np.uint8)).save(tmp_path / "bg.png")
    limit = Image.MAX_IMAGE_PIXELS
    assert isinstance(limit, int) and limit > 0  # the guard is on to begin with
    assert load_file_cutout(tmp_path / "cut.png") is not None
    assert load_background("file", str(tmp_path / "bg.png")).shape[2] == 3
    assert Image.MAX_IMAGE_PIXELS == limit


def test_validation_split_is_disjoint_leaves_the_test_sets_identical_and_is_not_trained_on(tiny, tmp_path):
    import hashlib
    import shutil

    from airdet.synth.validation import VAL_SPLITS, build_validation
    from airdet.cli import main

    src, manifest = tiny
    out = tmp_path / "bench"
    shutil.copytree(src, out)
    before = SyntheticEpisodes(out, shots=1, ways=2)
    assert main(["bench", "validation", "--bench", str(out), "--group-fraction", "0.5", "--no-progress"]) == 0
    for rel, sha in manifest["files"].items():  # every stored test file is byte-identical
        assert hashlib.sha256((out / rel).read_bytes()).hexdigest() == sha, rel
    val = json.loads((out / "val_splits.json").read_text())
    held = set(val["held_out_base"])
    meta = json.loads((out / "splits.json").read_text())
    novel = {a for cs in meta["novel"].values() for c in cs for a in c["query_assets"] + c["support_assets"]}
    for split in VAL_SPLITS:
        test = load_coco(out / split / "test" / "instances.json")
        sup = load_coco(out / split / "supports" / "instances.json")
        assert len(test.images) == 16 and len(test.categories) >= 2 and set(test.categories) == set(sup.categories)
        for c in val["splits"][split]:
            assets = set(c["query_assets"] + c["support_assets"])
            assert assets <= held and not assets & novel
    after = SyntheticEpisodes(out, shots=1, ways=2)
    assert len(after.assets) == len(before.assets) - len(held)
    assert not held & {a.name for a in after.assets}
    with pytest.raises(FileExistsError):
        build_validation(out, group_fraction=0.5, progress=False)
    again = tmp_path / "again"
    shutil.copytree(src, again)
    build_validation(again, group_fraction=0.5, progress=False)
    assert (again / "val_splits.json").read_bytes().split(b'"build_seconds"')[0] == \
        (out / "val_splits.json").read_bytes().split(b'"build_seconds"')[0]  # same seed, same split and files


def test_photo_base_adds_unused_photographs_outside_the_test_folders_and_the_cache_holds_them(tiny, tmp_path):
    import hashlib
    import shutil

    from airdet.cli import main
    from airdet.training.feature_cache import CacheError, CacheSpec, bench_sha256, cached_classes
    from airdet.synth.photo_base import build_photo_base

    src, manifest = tiny
    out = tmp_path / "bench"
    shutil.copytree(src, out)
    before, key = SyntheticEpisodes(out, shots=1, ways=2), bench_sha256(out)
    assert before.photo_classes == []
    assert main(["bench", "photo-base", "--bench", str(out), "--no-progress"]) == 0
    for rel, sha in manifest["files"].items():  # every stored test file is byte-identical
        assert hashlib.sha256((out / rel).read_bytes()).hexdigest() == sha, rel
    added = json.loads((out / "photo_base.json").read_text())
    meta = json.loads((out / "splits.json").read_text())
    novel = {a for cs in meta["novel"].values() for c in cs for a in c["query_assets"] + c["support_assets"]}
    assert added["base"] and not set(added["base"]) & (novel | set(meta["base"]))
    groups = {a["group"] for a in added["base_assets"].values()}
    assert all(a["domain"] == "photo" for a in added["base_assets"].values())
    assert not groups & set(added["test_folders"]) and added["excluded"]["in a cross-domain test class's folder"] > 0
    after = SyntheticEpisodes(out, shots=1, ways=2)
    assert [a.name for a in after.assets] == [a.name for a in before.assets] + added["base"]  # drawings keep indices
    assert after.photo_classes == list(range(len(before.assets), len(after.assets)))
    assert bench_sha256(out) != key  # a cache of the drawings alone is not reused
    spec = CacheSpec("x", "lite0", "y", (0.0,), (1.0,), 4, 2, len(after.photo_classes) + 3, 4, 2, (240,), 320, 128,
                     16, 7, seed=0)
    held = cached_classes(spec, len(after.assets), after.photo_classes)
    assert len(held) == spec.classes and set(after.photo_classes) <= set(held.tolist())
    assert cached_classes(spec, len(after.assets)).tolist() == \
        cached_classes(spec, len(after.assets), []).tolist()  # without photographs the draw is the old one
    with pytest.raises(CacheError, match="photographic"):
        cached_classes(CacheSpec(**{**spec.__dict__, "classes": 2}), len(after.assets), after.photo_classes)
    with pytest.raises(FileExistsError):
        build_photo_base(out, progress=False)


def added_beside(tiny, tmp_path, command: str):
    """A copy of the tiny benchmark after `airdet bench COMMAND --bench COPY`: every stored file byte-identical and
    the benchmark's hash (what training and its caches key on) unchanged."""
    import hashlib
    import shutil

    from airdet.cli import main
    from airdet.training.feature_cache import bench_sha256

    src, manifest = tiny
    out = tmp_path / "bench"
    shutil.copytree(src, out)
    key = bench_sha256(out)
    assert main(["bench", command, "--bench", str(out), "--no-progress"]) == 0
    for rel, sha in manifest["files"].items():
        assert hashlib.sha256((out / rel).read_bytes()).hexdigest() == sha, rel
    assert bench_sha256(out) == key
    return out


def test_near_splits_hold_frame_filling_and_cut_objects_leave_everything_else_and_are_deterministic(tiny, tmp_path):
    import shutil

    from airdet.synth.near import NEAR_OF, build_near

    src, _ = tiny
    out = added_beside(tiny, tmp_path, "near")
    for split in NEAR_OF:
        test = load_coco(out / f"near_{split}" / "test" / "instances.json")
        ours = json.loads((out / f"near_{split}" / "supports" / "instances.json").read_text())
        assert ours == json.loads((out / split / "supports" / "instances.json").read_text())  # the split's pool
        w, h = 320, 240  # the tiny preset's scenes
        boxes = [a.bbox_xywh for a in test.annotations if not a.iscrowd]
        near = [b for b in boxes if b[2] * b[3] >= 0.25 * w * h]
        cut = [b for b in near if b[0] <= 0 or b[1] <= 0 or b[0] + b[2] >= w or b[1] + b[3] >= h]
        assert len(test.images) == 16 and len(near) >= 4 and cut, (len(boxes), len(near), len(cut))
    with pytest.raises(FileExistsError):
        build_near(out, progress=False)
    again = tmp_path / "again"
    shutil.copytree(src, again)
    build_near(again, progress=False)
    for split in NEAR_OF:
        rel = f"near_{split}/test/instances.json"
        assert (again / rel).read_bytes() == (out / rel).read_bytes()


def test_same_kind_splits_give_every_class_rivals_of_its_kind_and_leave_everything_else(tiny, tmp_path):
    from collections import Counter

    from airdet.synth.same_kind import OF, SAME_KIND_FILE, build_same_kind

    out = added_beside(tiny, tmp_path, "same-kind")
    record = json.loads((out / SAME_KIND_FILE).read_text())
    splits = json.loads((out / "splits.json").read_text())
    for split, of in OF.items():
        kinds = record["kinds"][split]
        members = {n: c["name"] for c in splits["novel"][of] for n in c["query_assets"]}
        assert all(members[name].endswith(kind) for name, kind in kinds.items())  # a class's kind: its category
        assert min(Counter(kinds.values()).values()) >= 2  # every class has a rival of its kind
        test = load_coco(out / split / "test" / "instances.json")
        supports = load_coco(out / split / "supports" / "instances.json")
        assert sorted(test.categories.values()) == sorted(kinds) == sorted(supports.categories.values())
        assert len(test.images) == 16 and {a.category_id for a in test.annotations} <= set(test.categories)
    with pytest.raises(FileExistsError):
        build_same_kind(out, progress=False)
