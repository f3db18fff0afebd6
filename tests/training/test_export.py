import json

import pytest
from safetensors import safe_open

from airdet import Detector
from airdet.config import load_config
from airdet.training.export import export_run, final_losses
from airdet.training.train import train
from tests.training.train_helpers import train_overrides


@pytest.mark.slow
def test_export_writes_fp16_with_the_training_summary_and_checks_the_recipe(tmp_path):
    run = tmp_path / "run"
    train(load_config("airdet_lite0", train_overrides(tmp_path, run, 3)), progress=False)
    out = tmp_path / "release" / "model.safetensors"
    summary = export_run(run, out, command="airdet train ...")
    with safe_open(str(out), framework="pt") as f:
        dtypes = {f.get_tensor(k).dtype for k in f.keys() if f.get_tensor(k).is_floating_point()}
    assert {str(d) for d in dtypes} == {"torch.float16"}
    assert out.stat().st_size < 0.6 * (run / "model_final.safetensors").stat().st_size
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["training"]["iterations"] == 3 and meta["training"]["command"] == "airdet train ..."
    assert set(summary["final_losses_last5_logs"]) >= {"loss_cls", "total_loss"}
    det = Detector.from_checkpoint(out)
    assert det.config.data.shots == 2
    # A recipe that does not describe the run is refused, naming what differs.
    with pytest.raises(ValueError, match="data.shots"):
        export_run(run, tmp_path / "other.safetensors", recipe="airdet_lite0")
    assert not (tmp_path / "other.safetensors").exists()
    # The run's own recipe with another training seed is still its recipe; the export keeps the run's seed.
    cfg = json.loads((run / "config.json").read_text())
    seed = cfg["train"]["seed"]
    cfg["train"]["seed"] = seed + 7
    (tmp_path / "recipe.yaml").write_text(json.dumps(cfg))
    export_run(run, tmp_path / "seeded.safetensors", recipe=str(tmp_path / "recipe.yaml"))
    assert json.loads((tmp_path / "seeded.json").read_text())["config"]["train"]["seed"] == seed
    # A run trained with overrides on top of its recipe: refused against the recipe alone, exported with them.
    scale = cfg["model"]["scs_init_scale"]
    cfg["model"]["scs_init_scale"] = scale + 1.0
    (tmp_path / "recipe.yaml").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="model.scs_init_scale"):
        export_run(run, tmp_path / "plain.safetensors", recipe=str(tmp_path / "recipe.yaml"))
    summary = export_run(run, tmp_path / "overridden.safetensors", recipe=str(tmp_path / "recipe.yaml"),
                         overrides=[f"model.scs_init_scale={scale}"])
    assert summary["recipe_overrides"] == [f"model.scs_init_scale={scale}"]
    assert json.loads((tmp_path / "overridden.json").read_text())["config"]["model"]["scs_init_scale"] == scale
    with pytest.raises(ValueError, match="--recipe"):
        export_run(run, tmp_path / "orphan.safetensors", overrides=[f"model.scs_init_scale={scale}"])


def test_final_losses_average_the_last_records(tmp_path):
    log = tmp_path / "metrics.jsonl"
    log.write_text("\n".join(json.dumps({"iteration": i, "total_loss": float(i), "loss_cls": 1.0}) for i in range(10)))
    assert final_losses(log, last=5)["total_loss"] == pytest.approx(7.0)
    (tmp_path / "empty.jsonl").write_text("")
    with pytest.raises(ValueError, match="no loss records"):
        final_losses(tmp_path / "empty.jsonl")
