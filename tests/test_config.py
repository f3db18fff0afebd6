import pytest

from airdet.config import ConfigError, load_config, preset_names


def test_presets_exist_and_differ_as_documented():
    assert {"airdet_r101", "airdet_r50", "arpn_r101", "airdet_lite0", "arpn_lite0"} <= set(preset_names())
    r101, arpn = load_config("airdet_r101"), load_config("arpn_r101")
    assert (r101.model.scs, r101.model.glr, r101.model.pre) == (True, True, True)
    assert (arpn.model.scs, arpn.model.glr, arpn.model.pre) == (False, False, False)
    assert arpn.model.backbone.name == "resnet101_c4"  # inherited from its base
    r50 = load_config("airdet_r50")
    assert r50.model.backbone.frozen_stages == 3 and r50.name == "airdet_r50"
    lite = load_config("airdet_lite0")
    assert lite.model.head.roi_pooling == "shared" and lite.model.head.box_hidden == 256


def test_dotted_overrides_and_types():
    cfg = load_config("airdet_lite0", ["model.rpn.nms_thresh=0.6", "model.input.min_size_train=[320, 352]",
                                       "model.backbone.weights=null", "model.glr=false"])
    assert cfg.model.rpn.nms_thresh == 0.6
    assert cfg.model.input.min_size_train == (320, 352)
    assert cfg.model.backbone.weights is None and cfg.model.glr is False
    assert load_config("airdet_lite0", ["train.lr=1e-3"]).train.lr == 0.001  # YAML 1.1 reads 1e-3 as a string
    with pytest.raises(ConfigError, match="expected an integer"):
        load_config("airdet_lite0", ["model.rpn.batch_size_per_image=lots"])
    with pytest.raises(ConfigError, match="key=value"):
        load_config("airdet_lite0", ["model.rpn.nms_thresh"])


def test_unknown_key_suggests_nearest():
    with pytest.raises(ConfigError, match=r"unknown config key 'model.rpn.nms_tresh'; did you mean 'model.rpn.nms_thresh'"):
        load_config("airdet_lite0", ["model.rpn.nms_tresh=0.5"])
    with pytest.raises(ConfigError, match="did you mean 'model.backbone'"):
        load_config({"model": {"bakbone": {"name": "x"}}})


def test_yaml_file_with_base(tmp_path):
    (tmp_path / "mine.yaml").write_text("base: arpn_lite0\nname: mine\nmodel:\n  head: {box_hidden: 64}\n")
    cfg = load_config(tmp_path / "mine.yaml")
    assert cfg.name == "mine" and cfg.model.head.box_hidden == 64 and cfg.model.scs is False
    with pytest.raises(FileNotFoundError, match="presets"):
        load_config("no_such_preset")


def test_presets_sharing_a_module_start_it_identically_and_leave_the_global_stream_alone():
    """The fair A/B: with one seed, AirDet and A-RPN draw bit-identical shared parameters, and building a model
    consumes nothing from the global random stream (the data and samplers see the same draws either way)."""
    import torch

    from airdet.build import build_model

    models = {}
    for preset in ("airdet_lite0", "arpn_lite0"):
        torch.manual_seed(7)
        models[preset] = build_model(load_config(preset, ["model.backbone.weights=null"]))
        after = torch.rand(3)
        torch.manual_seed(7)
        assert torch.equal(after, torch.rand(3)), "building the model consumed the global random stream"
    a, b = (dict(m.named_parameters()) for m in models.values())
    shared = sorted(set(a) & set(b))
    assert len(shared) > 50 and any(k.startswith("rpn.") for k in shared)
    assert any(k.startswith("roi_heads.box_branch.mlp") for k in shared)
    assert [k for k in shared if not torch.equal(a[k], b[k])] == []
    assert set(a) - set(b) and all(k.split(".")[0] in ("fusion", "aggregator") or ".pre." in k for k in set(a) - set(b))
    # Another seed gives other weights.
    other = build_model(load_config("arpn_lite0", ["model.backbone.weights=null"]), seed=8)
    assert not torch.equal(dict(other.named_parameters())["rpn.conv.weight"], b["rpn.conv.weight"])
