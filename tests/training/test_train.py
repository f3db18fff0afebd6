import json
from pathlib import Path

import pytest
import torch

from airdet.config import load_config
from airdet.training.train import train
from tests.training.train_helpers import train_overrides


def losses(out):
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_five_iterations_write_logs_checkpoints_and_a_loadable_model(tmp_path):
    out = tmp_path / "run"
    summary = train(load_config("airdet_lite0", train_overrides(tmp_path, out, 5)), progress=False)
    assert summary["iterations"] == 5
    log = losses(out)
    assert [r["iteration"] for r in log] == [1, 2, 3, 4, 5]
    assert all(set(r) >= {"loss_rpn_cls", "loss_cls", "lr", "iters_per_s"} for r in log)
    assert sorted(p.name for p in out.glob("ckpt_*.safetensors")) == [
        "ckpt_0000002.safetensors", "ckpt_0000004.safetensors", "ckpt_0000005.safetensors"]
    assert (out / "last_checkpoint").read_text() == "ckpt_0000005"
    assert list((out / "tensorboard").glob("events.out.tfevents.*"))
    from airdet import Detector

    det = Detector.from_checkpoint(out / "model_final.safetensors")
    assert det.config.data.shots == 2


def test_warmup_and_parameter_groups(tmp_path):
    out = tmp_path / "run"
    train(load_config("airdet_lite0", train_overrides(tmp_path, out, 3, ["train.warmup_iters=4"])), progress=False)
    lrs = [r["lr"] for r in losses(out)]
    # The logged lr is the first group's (head, x2): warmup goes 0.1 -> 1 linearly over 4 iterations.
    assert lrs[0] == pytest.approx(0.005 * 2 * (0.1 + 0.9 * 1 / 4))
    assert lrs[0] < lrs[1] < lrs[2]


def test_bad_inputs(tmp_path):
    with pytest.raises(Exception, match="data.train_json is not set"):
        train(load_config("airdet_lite0", train_overrides(tmp_path, tmp_path / "a", 1, ["data.train_json=''"])),
              progress=False)
    with pytest.raises(FileNotFoundError, match="no annotation file"):
        train(load_config("airdet_lite0", train_overrides(tmp_path, tmp_path / "b", 1,
                                                          ["data.train_json=/nonexistent/x.json"])), progress=False)


@pytest.mark.slow
def test_finetune_on_kshot_novel_data(tmp_path):
    from airdet.data.dataset import load_coco
    from airdet.training.finetune import finetune

    base = tmp_path / "base"
    train(load_config("airdet_lite0", train_overrides(tmp_path, base, 2)), progress=False)
    data = tmp_path / "data"
    out = tmp_path / "ft"
    summary = finetune(base / "model_final.safetensors", data / "instances.json", ["cross", "star"], shots=2,
                       output_dir=out, images=data / "images", seed=1, progress=False,
                       overrides=["train.max_iter=3", "train.lr=0.001", "train.checkpoint_period=10"])
    assert summary["iterations"] == 3 and summary["finetune_minutes"] > 0
    supports = json.loads((out / "supports.json").read_text())
    ds = load_coco(data / "instances.json", data / "images")
    for cid, shots in supports["groups"][0].items():
        assert len(shots) == 2 and len({s["image_id"] for s in shots}) == 2
        assert all(ds.categories[int(cid)] in ("cross", "star") for _ in shots)
    assert (out / "model_final.safetensors").is_file()


@pytest.mark.slow
def test_paper_recipe_runs_two_iterations_on_a_fixture(tmp_path):
    """configs/coco_r101_base.yaml (R101 C4, COCO base/novel protocol), narrowed heads, on a COCO-like fixture
    whose three classes carry base-class COCO ids (8 truck, 10 traffic light, 11 fire hydrant) plus a novel one."""
    from pathlib import Path

    from tests.conftest import TINY
    from tests.fixtures import make_coco

    data = tmp_path / "coco"
    make_coco(data, 12, seed=6, category_ids={"star": 8, "ring": 10, "cross": 1})
    recipe = Path(__file__).parents[2] / "configs" / "coco_r101_base.yaml"
    narrow = [o for o in TINY if not o.startswith("model.head.batch")] + ["model.head.batch_size_per_image=16"]
    cfg = load_config(recipe, narrow + [
        f"data.train_json={data / 'instances.json'}", f"data.train_images={data / 'images'}", "data.shots=2",
        "data.num_workers=0", "data.min_area=0", "train.batch_size=2", "train.max_iter=2", "train.device=cpu",
        f"train.output_dir={tmp_path / 'out'}", "train.checkpoint_period=2", "train.log_period=1"])
    assert cfg.model.backbone.name == "resnet101_c4" and cfg.data.coco_protocol
    summary = train(cfg, progress=False)
    assert summary["iterations"] == 2
    prep = (tmp_path / "out" / "data_preparation.txt").read_text()
    assert "keep base-class" in prep  # the novel class (COCO id 1) was removed
    assert len(losses(tmp_path / "out")) == 2


def test_a_stage_starts_from_given_weights_and_refuses_another_models(tmp_path):
    # the end-to-end stage after heads-only training: at lr 0 the stage's final parameters are its initial ones
    # (the heads' BatchNorm statistics still move, so buffers are not compared)
    from airdet.checkpoint import load_checkpoint

    first = tmp_path / "first"
    train(load_config("airdet_lite0", train_overrides(tmp_path, first, 1)), progress=False)
    ckpt = first / "model_final.safetensors"
    second = tmp_path / "second"
    train(load_config("airdet_lite0", train_overrides(tmp_path, second, 1, ["train.lr=0", "train.weight_decay=0"])),
          progress=False, init_weights=ckpt)
    a = dict(load_checkpoint(ckpt)[0].named_parameters())
    b = dict(load_checkpoint(second / "model_final.safetensors")[0].named_parameters())
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert f"initial weights: {ckpt}" in (second / "data_preparation.txt").read_text()
    with pytest.raises(ValueError, match=r"do not fit this config's model \(not in this model: aggregator"):
        train(load_config("arpn_lite0", train_overrides(tmp_path, tmp_path / "third", 1)), progress=False,
              init_weights=ckpt)
    # the small-object levels added to it: refused unless named as new modules, then started from the seed
    fine = ["model.rpn.fine_anchor_sizes=[8,16]", "model.head.fine_pooling_below=112", "train.lr=0",
            "train.weight_decay=0"]
    with pytest.raises(ValueError, match=r"missing from it: fusion.fine_"):
        train(load_config("airdet_lite0", train_overrides(tmp_path, tmp_path / "fourth", 1, fine)), progress=False,
              init_weights=ckpt)
    fifth = tmp_path / "fifth"
    new = ["train.init_new_modules=[fusion.fine_,rpn.fine_,pyramid.]"]
    train(load_config("airdet_lite0", train_overrides(tmp_path, fifth, 1, fine + new)), progress=False,
          init_weights=ckpt)
    c = dict(load_checkpoint(fifth / "model_final.safetensors")[0].named_parameters())
    assert all(torch.equal(a[k], c[k]) for k in a)
    assert {k for k in c if k not in a} >= {"rpn.fine_conv.weight", "fusion.fine_scale", "pyramid.lateral.weight"}
    assert "new, from this run's seed: fusion.fine_" in (fifth / "data_preparation.txt").read_text()
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        train(load_config("airdet_lite0", train_overrides(tmp_path, tmp_path / "fourth", 1)), progress=False,
              init_weights=tmp_path / "nope.safetensors")
    assert not (tmp_path / "third").exists() and not (tmp_path / "fourth").exists()  # refused before writing


@pytest.mark.slow
def test_data_seed_moves_the_episodes_and_not_the_initial_weights(tmp_path):
    from airdet.checkpoint import load_checkpoint

    def run(name, *seeds):
        out = tmp_path / name
        train(load_config("airdet_lite0", train_overrides(tmp_path, out, 2, ["train.lr=0", "train.weight_decay=0",
                                                                             *seeds])), progress=False)
        params = dict(load_checkpoint(out / "model_final.safetensors")[0].named_parameters())
        return [r["loss_cls"] for r in losses(out)], params

    same, p_same = run("default", "train.seed=3")
    explicit, _ = run("explicit", "train.seed=3", "train.data_seed=3")
    other_data, p_other = run("other_data", "train.seed=3", "train.data_seed=4")
    other_init, p_init = run("other_init", "train.seed=4", "train.data_seed=3")
    assert explicit == same  # None means train.seed
    assert other_data != same and all(torch.equal(p_same[k], p_other[k]) for k in p_same)
    assert any(not torch.equal(p_same[k], p_init[k]) for k in p_same)


@pytest.mark.parametrize("name", sorted(p.name for p in (Path(__file__).parents[2] / "configs").glob("*.yaml")))
def test_every_shipped_config_loads(name):
    """Every value the file sets is the loaded config's (none dropped or coerced), and it survives a JSON round
    trip, as it must to be stored beside a checkpoint."""
    import yaml

    from airdet.config import config_to_dict

    path = Path(__file__).parents[2] / "configs" / name
    cfg = load_config(path)
    loaded = config_to_dict(cfg)

    def walk(written: dict, have: dict, where: str) -> None:
        for key, value in written.items():
            if where == "" and key == "base":
                continue
            assert key in have, f"{name}: {where}{key} is not in the loaded config"
            if isinstance(value, dict):
                walk(value, have[key], f"{where}{key}.")
            else:
                want = list(value) if isinstance(value, tuple) else value
                assert have[key] == want, f"{name}: {where}{key} = {have[key]!r}, the file says {want!r}"

    walk(yaml.safe_load(path.read_text()), loaded, "")
    assert config_to_dict(load_config(loaded)) == loaded


def test_periodic_evaluation_lands_in_the_metrics_log(tmp_path):
    data = tmp_path / "data"
    out = tmp_path / "run"
    cfg = load_config("airdet_lite0", train_overrides(tmp_path, out, 2, [
        "train.eval_period=2", f"data.val_json={data / 'instances.json'}", f"data.val_images={data / 'images'}",
        "data.val_classes=[cross]", "data.val_shots=1", "data.val_max_images=3"]))
    train(cfg, progress=False)
    evals = [r for r in losses(out) if "val_AP" in r]
    assert len(evals) == 1 and evals[0]["iteration"] == 2
    # The last iteration's evaluation is of the final weights: the evaluator run on the saved model agrees.
    from airdet import Detector
    from airdet.data.dataset import load_coco
    from airdet.evaluation.evaluate import EvalConfig, evaluate

    val = load_coco(data / "instances.json", data / "images")
    report = evaluate(Detector.from_checkpoint(out / "model_final.safetensors"),
                      val.subset(set(sorted(val.images)[:3])), [val.category_id("cross")], support_source=val,
                      cfg=EvalConfig(shots=[1], seeds=[0]), progress=False)
    assert abs(report["shots"][1]["mean"]["AP50"] - evals[0]["val_AP50"]) < 1e-6
    assert abs(report["shots"][1]["mean"]["AP"] - evals[0]["val_AP"]) < 1e-6


def test_module_health_measures_without_changing_the_model():
    """The health hooks read SCS, GLR and PRE during a training step and leave weights and BatchNorm statistics
    as they were."""
    import torch

    from airdet.training.health import ModuleHealth
    from tests.conftest import build_tiny
    from tests.model.test_airdet import episode

    model = build_tiny().train()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    images, crops, boxes, qi, labels, gt = episode(b=1, k=3)
    health = ModuleHealth(model)
    health.arm()
    with torch.no_grad():
        model(images, model.encode_supports(crops, boxes), qi, labels, gt)
    values = health.collect()
    assert {"scs_share", "scs_scale", "glr_weight_spread", "glr_weight_max", "pre_kernel_rms"} <= set(values)
    assert values["scs_scale"] == 10.0 and values["pre_kernel_rms"] == 0.0  # the active init: PRE is the identity
    assert values["glr_weight_spread"] == 0.0 and abs(values["glr_weight_max"] - 1 / 3) < 1e-6  # the exact mean
    # Only the forward itself moved the BatchNorm statistics: the same forward without hooks gives the same state.
    after_hooks = {k: v.clone() for k, v in model.state_dict().items()}
    health.close()
    model.load_state_dict(before)
    with torch.no_grad():
        model(images, model.encode_supports(crops, boxes), qi, labels, gt)
    assert all(torch.equal(after_hooks[k], v) for k, v in model.state_dict().items())
