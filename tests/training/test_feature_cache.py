"""The feature cache for heads-only training, and the sparse ROIAlign backward it relies on."""
import json
import threading
import warnings

import numpy as np
import pytest
import torch

from airdet.synth.synthetic import SyntheticEpisodes
from airdet.build import build_model
from airdet.config import load_config
from airdet.training.cached_episodes import CachedEpisodes, cached_inputs, collate_cached
from airdet.training.feature_cache import (
    LEVELS,
    CacheError,
    build_lock,
    cache_spec,
    cached_classes,
    ensure_cache,
    render_cache_empty_scene,
    render_cache_scene,
    render_cache_shot,
    scene_transform,
)
from airdet.training.train import EpisodeModel
from airdet.model.scs import shot_kernels
from airdet.model.transform import to_unit_float
from tests.conftest import TINY

CACHE = ["model.backbone.frozen_stages=4", "data.cache_scenes=5", "data.cache_scene_shard=2", "data.cache_classes=3",
         "data.cache_class_shard=2", "data.cache_shots=3", "data.shots=2", "data.num_workers=0",
         "model.input.min_size_train=[96,128]"]


def _model(cfg):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return build_model(cfg.model, seed=0)


@pytest.fixture(scope="module")
def cache(tiny_bench, tmp_path_factory):
    bench, _ = tiny_bench
    root = tmp_path_factory.mktemp("features")
    cfg = load_config("airdet_lite0", TINY + CACHE + [f"data.synthetic={bench}", f"data.feature_cache={root}"])
    model = _model(cfg)
    spec = cache_spec(cfg, model.backbone)
    folder = ensure_cache(root, bench, model.backbone, cfg.model.backbone.name, spec, workers=1, progress=False)
    return cfg, model, spec, folder


@pytest.mark.slow
def test_cached_features_are_the_backbones_on_the_same_renderings(cache, tiny_bench):
    cfg, model, spec, folder = cache
    episodes = SyntheticEpisodes(tiny_bench[0], 1, 2, spec.support_size, spec.support_context, spec.seed)
    classes = cached_classes(spec, len(episodes.assets))
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["complete"] and len(manifest["shards"]) == 3 + 2
    for i, shard in ((0, "scenes_0000"), (3, "scenes_0001")):
        scene, rec = render_cache_scene(episodes, classes, spec, i)
        batch, sizes, _ = scene_transform(spec, int(shard[-1]))([to_unit_float(torch.from_numpy(scene).permute(2, 0, 1))])
        with torch.no_grad():
            live = model.backbone(batch)
        meta = json.loads((folder / shard / "meta.json").read_text())
        row = [r["scene"] for r in meta["records"]].index(i)
        assert meta["records"][row]["boxes"] == rec["boxes"] and meta["records"][row]["image_size"] == sizes[0].tolist()
        for lv in LEVELS:
            stored = torch.from_numpy(np.load(folder / shard / f"{lv}.npy")[row]).float()
            torch.testing.assert_close(stored, live[lv][0], rtol=2e-3, atol=2e-3)  # fp16 rounding
    c = int(classes[2])
    crop, box = render_cache_shot(episodes, spec, c, 1)
    with torch.no_grad():
        feats = model.backbone(model.transform.normalize(to_unit_float(crop[None])))
        kernels = shot_kernels(feats, box[None, None], LEVELS, spec.support_pooler_size)
    meta = json.loads((folder / "shots_0001" / "meta.json").read_text())
    row = meta["classes"].index(c)
    for lv in LEVELS:
        stored = torch.from_numpy(np.load(folder / "shots_0001" / f"kernel_{lv}.npy")[row, 1])
        torch.testing.assert_close(stored, kernels[lv][0, 0], rtol=1e-5, atol=1e-5)


def _live_step(model, seed: int) -> tuple[dict, dict, dict, dict]:
    """One live 2-way episode of random images: (its losses, the inputs a cached step shares with it (sizes,
    scales, boxes, targets), the query's backbone maps, the crops' backbone maps)."""
    g = torch.Generator().manual_seed(seed)
    images = [torch.rand(3, 96, 128, generator=g)]
    crops = torch.rand(2, 2, 3, 64, 64, generator=g)
    targets = {"crop_boxes": torch.tensor([[8.0, 8.0, 50.0, 40.0]]).expand(2, 2, 4).contiguous(),
               "query_index": torch.tensor([0, 0]), "labels": torch.tensor([0, 1]),
               "gt_boxes": [torch.tensor([[10.0, 20.0, 60.0, 70.0]]), torch.zeros(0, 4)]}
    model.transform.eval()  # one deterministic scale for both paths
    torch.manual_seed(5)
    live = EpisodeModel(model)({"images": images, "crops": crops, **targets})
    with torch.no_grad():
        batch, sizes, scales = model.transform(images)
        feats = model.backbone(batch)
        sfeats = model.backbone(model.transform.normalize(crops.flatten(0, 1)))
    return live, {"image_sizes": sizes, "box_scales": scales, **targets}, feats, sfeats


def test_cached_step_computes_what_the_live_step_does():
    """Given the same float32 backbone outputs, the cache's entry points (forward_features,
    encode_support_features) give the live forward's losses exactly."""
    model = _model(load_config("airdet_lite0", TINY + CACHE)).train()
    live, episode, feats, sfeats = _live_step(model, seed=1)
    kernels = shot_kernels(sfeats, episode["crop_boxes"], LEVELS, model.support_pooler_size)
    torch.manual_seed(5)
    cached = EpisodeModel(model)({**episode, "feats": feats, "kernels": kernels, "support_res4": sfeats["res4"]})
    assert live.keys() == cached.keys()
    for k in live:
        torch.testing.assert_close(cached[k], live[k], rtol=1e-6, atol=1e-6)


@pytest.mark.slow
def test_cached_episodes_are_deterministic_and_contrastive(cache):
    _, _, spec, folder = cache
    ds = CachedEpisodes(folder, shots=2, ways=2, seed=3)
    assert len(ds) == spec.scenes and len(ds.classes) == spec.classes
    a, b = ds[(4, 17)], ds[(4, 17)]
    for lv in LEVELS:
        assert torch.equal(a["feats"][lv], b["feats"][lv]) and torch.equal(a["kernels"][lv], b["kernels"][lv])
    assert a["category_ids"] == b["category_ids"]
    for draw in range(20):
        e = ds[(draw % len(ds), draw)]
        _, _, rec = ds.scenes[draw % len(ds)]
        assert e["category_ids"][0] == rec["positive"] and e["category_ids"][1] not in rec["present"]
        assert e["support_res4"].shape[0] == 2 * 2 and e["kernels"]["res2"].shape[:2] == (2, 2)
    inputs = cached_inputs(collate_cached([a, ds[(1, 2)]]))
    assert inputs["query_index"].tolist() == [0, 0, 1, 1] and inputs["crop_boxes"].shape == (4, 2, 4)
    assert [len(g) for g in inputs["gt_boxes"][1::2]] == [0, 0]
    with pytest.raises(CacheError, match="shots"):
        CachedEpisodes(folder, shots=spec.shots_per_class + 1)


@pytest.mark.slow
def test_object_free_scenes_grow_in_place_and_give_all_negative_episodes(cache, tiny_bench):
    import dataclasses

    cfg, model, spec, folder = cache
    bench = tiny_bench[0]
    base = {p: p.stat().st_mtime_ns for p in folder.glob("[ss]*/*.npy")}
    more = dataclasses.replace(spec, empty_scenes=3)
    assert more.key() == spec.key() and more.empty_shards() == ["empty_0000", "empty_0001"]
    assert ensure_cache(folder.parent, bench, model.backbone, "efficientnet_lite0", more, 1, False) == folder
    assert {p: p.stat().st_mtime_ns for p in folder.glob("[ss]*/*.npy")} == base  # the scenes and shots stay
    ds = CachedEpisodes(folder, shots=2, ways=2, seed=3, empty_scenes=3)
    assert len(ds) == spec.scenes + 3
    for index in range(spec.scenes, spec.scenes + 3):
        _, _, rec = ds.scenes[index]
        assert rec["positive"] is None and rec["boxes"] == []
        e = ds[(index, 5)]
        assert len(set(e["category_ids"])) == 2 and not set(e["category_ids"]) & set(rec["present"])
        assert e["boxes"].shape == (0, 4) and e["feats"]["res4"].shape[0] == model.backbone.channels["res4"]
        inputs = cached_inputs(collate_cached([e]))
        assert [len(g) for g in inputs["gt_boxes"]] == [0, 0]  # every branch negative
    # a step on one: finite losses, no box regression to learn, and gradients reach the classifier
    trained = _model(load_config("airdet_lite0", TINY + CACHE + ["model.head.empty_query_rois=16"])).train()
    trained.load_state_dict(model.state_dict())
    losses = EpisodeModel(trained)(inputs)
    assert all(torch.isfinite(v) for v in losses.values()) and losses["loss_box_reg"].item() == 0.0
    sum(losses.values()).backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in trained.roi_heads.classifier.parameters())
    # the rendering is the scene's own stream: no box, at most 3 unannotated objects
    episodes = SyntheticEpisodes(bench, 1, 2, spec.support_size, spec.support_context, spec.seed)
    a, rec = render_cache_empty_scene(episodes, more, 1)
    b, _ = render_cache_empty_scene(episodes, more, 1)
    assert np.array_equal(a, b) and len(rec["present"]) <= 3 and a.shape[:2] == tuple(episodes.scene_size)
    assert len(CachedEpisodes(folder, shots=2, ways=2, seed=3)) == spec.scenes  # still usable without them
    with pytest.raises(CacheError, match="incomplete.*empty_0002"):
        CachedEpisodes(folder, shots=2, empty_scenes=5)


@pytest.mark.slow
def test_cache_is_reused_resumed_and_checked_against_its_manifest(cache, tiny_bench):
    cfg, model, spec, folder = cache
    bench = tiny_bench[0]
    mtimes = {p: p.stat().st_mtime_ns for p in folder.rglob("*.npy")}
    assert ensure_cache(folder.parent, bench, model.backbone, "efficientnet_lite0", spec, 1, False) == folder
    assert {p: p.stat().st_mtime_ns for p in folder.rglob("*.npy")} == mtimes  # nothing rebuilt
    # a lost shard and a corrupted file are rebuilt, the same bytes again; the rest is untouched
    import shutil

    shutil.rmtree(folder / "scenes_0002")
    victim = folder / "shots_0000" / "res4.npy"
    original = victim.read_bytes()
    victim.write_bytes(original[:-4] + b"\0\0\0\0")
    ensure_cache(folder.parent, bench, model.backbone, "efficientnet_lite0", spec, 1, False)
    assert victim.read_bytes() == original and (folder / "scenes_0002" / "res2.npy").is_file()
    assert (folder / "scenes_0000" / "res2.npy").stat().st_mtime_ns == mtimes[folder / "scenes_0000" / "res2.npy"]
    # other backbone weights: another cache folder, never the stale one
    other = _model(cfg)
    with torch.no_grad():
        other.backbone.res4[0].parameters().__next__().add_(1.0)
    assert cache_spec(cfg, other.backbone).key() != spec.key()


def test_cache_needs_a_frozen_backbone_and_a_synthetic_benchmark(tiny_bench):
    cfg = load_config("airdet_lite0", TINY + [f"data.synthetic={tiny_bench[0]}"])
    with pytest.raises(CacheError, match="frozen_stages: 3 or 4"):
        cache_spec(cfg, _model(cfg).backbone)
    cfg = load_config("airdet_lite0", TINY + ["model.backbone.frozen_stages=4"])
    with pytest.raises(CacheError, match="synthetic"):
        cache_spec(cfg, _model(cfg).backbone)
    cfg = load_config("airdet_lite0", TINY + ["model.backbone.frozen_stages=4", f"data.synthetic={tiny_bench[0]}",
                                              "model.backbone.pixel_order=bgr"])
    with pytest.raises(CacheError, match="pixel statistics"):
        cache_spec(cfg, _model(cfg).backbone)


@pytest.mark.slow
def test_training_over_the_cache_runs_and_resumes(cache, tmp_path):
    from airdet.training.train import train

    cfg, _, _, folder = cache
    run = tmp_path / "run"
    over = TINY + CACHE + [f"data.synthetic={cfg.data.synthetic}", f"data.feature_cache={folder.parent}",
                           "train.batch_size=1", "train.max_iter=4", "train.checkpoint_period=2", "train.device=cpu",
                           f"train.output_dir={run}", "train.log_period=1", "train.support_res5_grad=false"]
    summary = train(load_config("airdet_lite0", over[:-1] + ["train.log_period=1"]), progress=False)
    assert summary["iterations"] == 4 and (run / "model_final.safetensors").is_file()
    assert "feature cache" in (run / "data_preparation.txt").read_text()
    log = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert all(np.isfinite(r["total_loss"]) for r in log) and "scs_share" in log[-1]
    # resume from the iteration-2 checkpoint continues the same episode stream
    again = tmp_path / "again"
    train(load_config("airdet_lite0", over + [f"train.output_dir={again}", "train.max_iter=2"]), progress=False)
    cfg4 = load_config("airdet_lite0", over + [f"train.output_dir={again}"])
    assert train(cfg4, resume=True, progress=False)["start_iteration"] == 2


def test_prepare_only_builds_the_cache_and_leaves_the_run_folder_alone(tiny_bench, tmp_path, capsys):
    from airdet.cli import main

    bench, _ = tiny_bench
    root, run = tmp_path / "features", tmp_path / "run"
    args = ["train", "airdet_lite0", *TINY, *CACHE, f"data.synthetic={bench}", f"data.feature_cache={root}",
            "data.cache_workers=1", f"train.output_dir={run}", "--prepare-only", "--no-progress"]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)["prepared"]
    (folder,) = [p for p in root.iterdir() if p.is_dir()]
    assert folder.name in report and (folder / "manifest.json").is_file()
    assert not run.exists()  # no config, no checkpoint: a later `airdet train` starts the run afresh
    built = json.loads((folder / "manifest.json").read_text())["build_s"]
    assert main(args) == 0  # the second time it checks the cache and builds nothing
    assert json.loads((folder / "manifest.json").read_text())["build_s"] == built
    assert folder.name in json.loads(capsys.readouterr().out)["prepared"]


@pytest.fixture(scope="module")
def res3_cache(tiny_bench, tmp_path_factory):
    bench, _ = tiny_bench
    root = tmp_path_factory.mktemp("features3")
    cfg = load_config("airdet_lite0", TINY + CACHE + ["model.backbone.frozen_stages=3", f"data.synthetic={bench}",
                                                      f"data.feature_cache={root}"])
    model = _model(cfg)
    spec = cache_spec(cfg, model.backbone)
    folder = ensure_cache(root, bench, model.backbone, cfg.model.backbone.name, spec, workers=1, progress=False)
    return cfg, model, spec, folder


def test_a_cache_up_to_res3_is_named_apart_and_old_names_stay(tiny_bench):
    cfg4 = load_config("airdet_lite0", TINY + CACHE + [f"data.synthetic={tiny_bench[0]}"])
    cfg3 = load_config("airdet_lite0", TINY + CACHE + ["model.backbone.frozen_stages=3",
                                                       f"data.synthetic={tiny_bench[0]}"])
    spec4, spec3 = cache_spec(cfg4, _model(cfg4).backbone), cache_spec(cfg3, _model(cfg3).backbone)
    assert (spec4.top, spec3.top) == ("res4", "res3") and spec3.levels() == ("res2", "res3")
    # a res4 cache's name is what it was before ``top`` existed (the field is left out of its key)
    assert "top" not in spec4.base() and spec3.base()["top"] == "res3"
    assert spec3.key() != spec4.key() and spec3.backbone_sha256 != spec4.backbone_sha256  # res4's weights not in it
    cfg2 = load_config("airdet_lite0", TINY + CACHE[1:] + ["model.backbone.frozen_stages=2",
                                                           f"data.synthetic={tiny_bench[0]}"])
    with pytest.raises(CacheError, match="frozen_stages: 3 or 4"):
        cache_spec(cfg2, _model(cfg2).backbone)


@pytest.mark.slow
def test_a_res3_cache_holds_res3_and_its_steps_train_res4(res3_cache):
    cfg, model, spec, folder = res3_cache
    for shard, entry in json.loads((folder / "manifest.json").read_text())["shards"].items():
        files = entry["files"]
        want = ({"res2.npy", "res3.npy"} if shard.startswith("scenes") else
                {"kernel_res2.npy", "kernel_res3.npy", "res3.npy", "boxes.npy"})
        assert want <= set(files) and not {"res4.npy", "kernel_res4.npy"} & set(files)
    ds = CachedEpisodes(folder, shots=2, ways=2, seed=3)
    e = ds[(1, 5)]
    assert set(e["feats"]) == {"res2", "res3"} and "support_res4" not in e and e["support_res3"].shape[0] == 4
    inputs = cached_inputs(collate_cached([e]))
    model.train()
    losses = EpisodeModel(model, support_res5_grad=False)(inputs)
    sum(losses.values()).backward()
    assert all(torch.isfinite(v) for v in losses.values())
    res4 = [p.grad for p in model.backbone.res4.parameters()]
    assert all(g is not None for g in res4) and sum(float(g.abs().sum()) for g in res4) > 0
    assert all(p.grad is None for p in model.backbone.res3.parameters())  # frozen below the cache's top


def test_cached_res3_step_equals_the_live_step_with_res4_training():
    """Given the backbone's res2/res3 of queries and crops, a res3-cache step computes res4 itself and gives the
    live forward's losses exactly."""
    model = _model(load_config("airdet_lite0", TINY + CACHE + ["model.backbone.frozen_stages=3"])).train()
    live, episode, feats, sfeats = _live_step(model, seed=2)
    kernels = shot_kernels(sfeats, episode["crop_boxes"], ("res2", "res3"), model.support_pooler_size)
    torch.manual_seed(5)
    cached = EpisodeModel(model)({**episode, "feats": {lv: feats[lv] for lv in ("res2", "res3")},
                                  "kernels": kernels, "support_res3": sfeats["res3"]})
    assert live.keys() == cached.keys()
    for k in live:
        torch.testing.assert_close(cached[k], live[k], rtol=1e-5, atol=1e-6)


def test_l2sp_pulls_the_trained_backbone_towards_its_imagenet_weights():
    from airdet.build import build_backbone
    from airdet.training.optim import build_optimizer
    from airdet.training.train import _anchor_backbone, _pull_towards_anchors

    cfg = load_config("airdet_lite0", TINY + ["model.backbone.frozen_stages=3", "model.backbone.weights=imagenet"])
    model = _model(cfg)
    opt = build_optimizer(model, 0.01, 0.9, 1e-4, 2.0, 1.0, "sgd", ("fusion", "rpn", "aggregator", "roi_heads"))
    assert _anchor_backbone(model, opt, "efficientnet_lite0", "imagenet", "cpu", 0.0) == []
    anchored = _anchor_backbone(model, opt, "efficientnet_lite0", "imagenet", "cpu", 0.5)
    backbone = {id(p) for p in model.backbone.parameters()}
    # the backbone-only group (res4, res5) is anchored and loses its decay towards zero; the heads keep theirs
    assert len(anchored) == 1 and anchored[0][0]["weight_decay"] == 0.0
    assert all(g["weight_decay"] == 1e-4 for g in opt.param_groups if not all(id(p) in backbone for p in g["params"]))
    imagenet = dict(build_backbone("efficientnet_lite0", "imagenet", 0).named_parameters())
    name = "res4.0.conv_pw.weight" if "res4.0.conv_pw.weight" in imagenet else next(
        n for n, _ in model.backbone.named_parameters() if n.startswith("res4"))
    p = dict(model.backbone.named_parameters())[name]
    with torch.no_grad():
        p.add_(1.0)  # as if training had moved it
    before = (p - imagenet[name]).detach().clone()
    _pull_towards_anchors(anchored, 0.5)
    torch.testing.assert_close(p - imagenet[name], before * (1 - 0.01 * 0.5))
    with pytest.raises(ValueError, match="weights"):
        _anchor_backbone(model, opt, "efficientnet_lite0", None, "cpu", 0.5)


def test_cache_key_ignores_build_times_but_not_the_splits(tmp_path):
    from airdet.training.feature_cache import bench_sha256

    def write(build_seconds: float, held_out: list[str]) -> str:
        (tmp_path / "splits.json").write_text(json.dumps({"seed": 0, "base": ["a", "b", "c"]}))
        (tmp_path / "val_splits.json").write_text(
            json.dumps({"held_out_base": held_out, "build_seconds": build_seconds}))
        return bench_sha256(tmp_path)

    first = write(96.1, ["a"])
    assert write(283.0, ["a"]) == first  # a rebuild of the same split on another machine: the same cache
    assert write(96.1, ["b"]) != first   # another split: another cache


@pytest.mark.slow
def test_a_second_builder_waits_for_the_first_and_builds_nothing(cache, tiny_bench):
    # two trainings started side by side on one new cache: the second must not build the shards a second time
    cfg, model, spec, folder = cache
    mtimes = {p: p.stat().st_mtime_ns for p in folder.rglob("*.npy")}
    result = []
    twin = threading.Thread(target=lambda: result.append(
        ensure_cache(folder.parent, tiny_bench[0], model.backbone, "efficientnet_lite0", spec, 1, False)))
    with build_lock(folder, progress=False):  # the first builder, still at work
        twin.start()
        twin.join(timeout=1.0)
        assert twin.is_alive() and not result  # waiting on the lock, not building
    twin.join(timeout=60)
    assert result == [folder]
    assert {p: p.stat().st_mtime_ns for p in folder.rglob("*.npy")} == mtimes


def test_near_objects_name_a_cache_of_their_own_and_render_frame_filling_scenes(cache, tiny_bench):
    import dataclasses

    from airdet.synth.synthetic import SyntheticEpisodes

    cfg, model, spec, _ = cache
    assert "near_fraction" not in spec.base()  # without near objects the caches built before keep their names
    near = dataclasses.replace(spec, near_fraction=1.0)
    assert near.key() != spec.key() and dataclasses.replace(spec, near_support_fraction=0.5).key() != spec.key()
    episodes = SyntheticEpisodes(tiny_bench[0], shots=1, ways=2, seed=0)
    h, w = episodes.scene_size
    areas = []
    for i in range(6):
        _, rec = render_cache_scene(episodes, cached_classes(spec, len(episodes.assets)), near, i)
        areas += [(x2 - x1) * (y2 - y1) / (h * w) for x1, y1, x2, y2 in rec["boxes"]]
    assert areas and max(areas) >= 0.25


@pytest.mark.slow
def test_the_agnostic_network_trains_over_a_cache_on_every_objects_box(res3_cache, tmp_path):
    """Cached scenes record every object (the unannotated distractors too); a stage that adds the class-agnostic
    proposal network to trained weights starts it from their fusion and RPN and the cached shots' mean kernel, and
    trains it on those boxes."""
    from airdet.checkpoint import load_checkpoint, save_checkpoint
    from airdet.training.train import train

    cfg, model, spec, folder = res3_cache
    records = [r for name in spec.scene_shards() for r in json.loads((folder / name / "meta.json").read_text())["records"]]
    assert all(len(r["objects"]) >= len(r["boxes"]) for r in records)
    assert any(len(r["objects"]) > len(r["boxes"]) for r in records)  # distractors boxed too
    ds = CachedEpisodes(folder, shots=2, ways=2, seed=3)
    kernels = ds.mean_kernels(model.fusion.levels, model.backbone, model.support_pooler_size)
    assert {lv: k.shape[0] for lv, k in kernels.items()} == {lv: model.backbone.channels[lv] for lv in model.fusion.levels}
    start = tmp_path / "start.safetensors"
    save_checkpoint(start, model, cfg)
    run = tmp_path / "run"
    agn_args = TINY + CACHE + [
        "model.backbone.frozen_stages=3", f"data.synthetic={cfg.data.synthetic}",
        f"data.feature_cache={cfg.data.feature_cache}", "model.agnostic_rpn=true", "train.init_new_modules=[agnostic.]",
        "train.max_iter=2", "train.batch_size=1", f"train.output_dir={run}", "train.checkpoint_period=2"]
    agn = load_config("airdet_lite0", agn_args)
    train(agn, progress=False, init_weights=start)
    note = (run / "data_preparation.txt").read_text()
    assert "new, from this run's seed: agnostic." in note and "the mean kernel of 3 classes' shots" in note
    trained = dict(load_checkpoint(run / "model_final.safetensors")[0].named_parameters())
    assert not torch.equal(trained["agnostic.rpn.objectness.weight"], dict(model.rpn.named_parameters())["objectness.weight"])
    logged = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert all(np.isfinite(r["loss_agnostic_cls"]) for r in logged if "loss_agnostic_cls" in r)
    assert any("loss_agnostic_cls" in r for r in logged)
    # trained alone (train.trainable_modules): every other parameter stays the start's, so do the other modes
    alone = tmp_path / "alone"
    agn_overrides = [o for o in agn_args if not o.startswith("train.output_dir")] + [
        f"train.output_dir={alone}", "train.trainable_modules=[agnostic]", "train.head_modules=[agnostic]"]
    train(load_config("airdet_lite0", agn_overrides), progress=False, init_weights=start)
    after = load_checkpoint(alone / "model_final.safetensors")[0].state_dict()
    before = model.state_dict()
    assert all(torch.equal(after[k], before[k]) for k in before)  # the BatchNorm statistics too
    assert not torch.equal(after["agnostic.rpn.objectness.weight"], before["rpn.objectness.weight"])
    with pytest.raises(ValueError, match=r"train.trainable_modules: no module \['nothing'\]"):
        train(load_config("airdet_lite0", agn_overrides + ["train.trainable_modules=[nothing]"]), progress=False,
              init_weights=start)
