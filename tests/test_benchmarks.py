"""Every benchmark script imports (the commands in docs/benchmarks/ must not fail at import)."""
import importlib.util
import sys
from pathlib import Path

import pytest

BENCHMARKS = sorted((Path(__file__).parents[1] / "benchmarks").glob("*.py"))


def test_there_are_benchmark_scripts():
    assert len(BENCHMARKS) >= 5


def load_script(script: Path, monkeypatch):
    monkeypatch.syspath_prepend(str(script.parent))  # scripts import their siblings, as when run from the shell
    spec = importlib.util.spec_from_file_location(f"bench_{script.stem}", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("script", BENCHMARKS, ids=lambda p: p.name)
def test_benchmark_script_imports(script, monkeypatch):
    module = load_script(script, monkeypatch)
    assert callable(getattr(module, "main", None)), f"{script.name} has no main()"
    monkeypatch.delitem(sys.modules, "eval_overhead", raising=False)


def test_demo_picture_tiles_scenes_two_per_row(tmp_path, monkeypatch):
    from PIL import Image

    module = load_script(BENCHMARKS[0].parent / "demo_picture.py", monkeypatch)
    paths = []
    for i, (w, h, color) in enumerate([(640, 480, "red"), (320, 240, "green"), (400, 400, "blue")]):
        paths.append(tmp_path / f"{i}.png")
        Image.new("RGB", (w, h), color).save(paths[-1])
    sheet = module.tile(paths, width=100)
    # row 1: two 4:3 scenes scaled to 100x75; row 2: the square one, 100x100, white beside it
    assert sheet.size == (200, 175)
    assert sheet.getpixel((50, 30)) == (255, 0, 0) and sheet.getpixel((150, 30)) == (0, 128, 0)
    assert sheet.getpixel((50, 120)) == (0, 0, 255) and sheet.getpixel((150, 120)) == (255, 255, 255)


def test_roi_size_probe_buckets_top1_and_auc(monkeypatch):
    import torch

    module = load_script(BENCHMARKS[0].parent / "roi_size_probe.py", monkeypatch)
    assert module.auc(torch.tensor([0.9, 0.8]), torch.tensor([0.1, 0.2])) == 1.0
    assert module.auc(torch.tensor([0.5]), torch.tensor([0.5])) == 0.5  # a tie counts half
    rows = [("small", 0, torch.tensor([0.2, 0.6, 0.1])),    # own class 0 loses to class 1
            ("medium", 2, torch.tensor([0.1, 0.2, 0.9])),   # own class 2 wins
            ("medium", 1, torch.tensor([0.3, 0.8, 0.4]))]   # own class 1 wins
    out = module.summarise(rows)
    assert set(out) == {"small", "medium"}
    assert out["small"]["boxes"] == 1 and out["small"]["top1"] == 0.0
    assert out["small"]["auc"] == 0.5  # own 0.2 beats 0.1, loses to 0.6
    assert out["medium"]["top1"] == 100.0 and out["medium"]["auc"] == 1.0
    assert abs(out["medium"]["other"] - (0.1 + 0.2 + 0.3 + 0.4) / 4) < 1e-6


def test_size_buckets_follow_coco_areas(monkeypatch):
    from airdet.data.dataset import Annotation

    module = load_script(BENCHMARKS[0].parent / "proposal_recall.py", monkeypatch)
    box = [0.0, 0.0, 40.0, 40.0]  # a 40 px box: medium by its own area
    assert module.size_bucket(Annotation(1, 1, 1, box)) == "medium"
    assert module.size_bucket(Annotation(1, 1, 1, box, area=31.0 ** 2)) == "small"  # the given area decides
    assert module.size_bucket(Annotation(1, 1, 1, box, area=96.0 ** 2)) == "large"
