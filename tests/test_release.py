"""The shipped model and demo set: size limits, offline loading, and an accuracy regression check.

RELEASE_AP50 is what `airdet demo` measured on the shipped demo set when the model was released (docs/results.md);
the margin absorbs BLAS / platform differences in the last digits of the scores, not a real regression.
"""
import json

from airdet import Detector
from airdet.demo import run_demo
from airdet.pretrained import DEMO_SET, MODELS

RELEASE_AP50 = 20.0  # `airdet demo`, 3 shots, 5 classes, 20 queries, CPU
MARGIN = 3.0


def test_shipped_files_fit_the_size_limits():
    model = MODELS["airdet_lite0"]
    assert model.stat().st_size <= 40 * 2 ** 20
    assert sum(f.stat().st_size for f in DEMO_SET.rglob("*") if f.is_file()) <= 5 * 2 ** 20
    meta = json.loads(model.with_suffix(".json").read_text())
    assert meta["training"]["iterations"] > 0 and "final_losses_last5_logs" in meta["training"]


def test_shipped_model_loads_offline_and_is_trained():
    det = Detector.from_pretrained()
    assert det.config.name == "airdet_lite0" and det.config.model.scs and det.config.model.glr


def test_shipped_model_keeps_its_demo_ap50(tmp_path):
    summary = run_demo(out_dir=tmp_path, verbose=False)
    assert summary["ap50"] >= RELEASE_AP50 - MARGIN, summary["ap50_per_class"]
    assert len(list(tmp_path.glob("*.jpg"))) == summary["queries"]
