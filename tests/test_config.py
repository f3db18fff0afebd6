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
