"""The shipped model and demo set: size limits, offline loading, integrity. (The demo's AP50 regression check runs
the real `airdet demo` in tests/test_cli.py.)"""
import hashlib
import json

from airdet import Detector
from airdet.build import MODEL_REGISTRY, SHIPPED_WEIGHTS
from airdet.config import preset_names
from airdet.pretrained import DEMO_SET


def test_shipped_files_fit_the_size_limits():
    model = SHIPPED_WEIGHTS["airdet_lite0"]
    assert model.stat().st_size <= 40 * 2 ** 20
    assert sum(f.stat().st_size for f in DEMO_SET.rglob("*") if f.is_file()) <= 5 * 2 ** 20
    meta = json.loads(model.with_suffix(".json").read_text())
    assert meta["training"]["iterations"] > 0 and "final_losses_last5_logs" in meta["training"]


def test_shipped_model_loads_offline_and_matches_its_recorded_hash():
    model = SHIPPED_WEIGHTS["airdet_lite0"]
    meta = json.loads(model.with_suffix(".json").read_text())
    assert hashlib.sha256(model.read_bytes()).hexdigest() == meta["sha256"]
    det = Detector.from_pretrained()
    assert det.config.name == "airdet_lite0" and det.config.model.scs and det.config.model.glr
    assert det.config.model.head.score_threshold == 0.05  # its JSON says score_thresh: the old key still loads


def test_every_preset_has_a_named_builder():
    assert sorted(MODEL_REGISTRY) == preset_names()
    model = MODEL_REGISTRY["arpn_lite0"](["model.backbone.weights=null"])
    assert type(model.aggregator).__name__ == "MeanAggregator"
