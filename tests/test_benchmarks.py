"""Every benchmark script imports (the commands in docs/benchmarks/ must not fail at import)."""
import importlib.util
import sys
from pathlib import Path

import pytest

# the scripts (common.py is their shared helpers, not a script)
BENCHMARKS = sorted(p for p in (Path(__file__).parents[1] / "benchmarks").glob("*.py") if p.name != "common.py")


def test_there_are_benchmark_scripts_and_no_more_than_the_maintained_set():
    assert 5 <= len(BENCHMARKS) <= 15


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


def test_size_buckets_follow_coco_areas(monkeypatch):
    from airdet.data.dataset import Annotation

    module = load_script(BENCHMARKS[0].parent / "proposal_recall.py", monkeypatch)
    box = [0.0, 0.0, 40.0, 40.0]  # a 40 px box: medium by its own area
    assert module.size_bucket(Annotation(1, 1, 1, box)) == "medium"
    assert module.size_bucket(Annotation(1, 1, 1, box, area=31.0 ** 2)) == "small"  # the given area decides
    assert module.size_bucket(Annotation(1, 1, 1, box, area=96.0 ** 2)) == "large"
