"""The README's Python example runs as written and shows a real detection."""
import re
from pathlib import Path

import numpy as np
import torch
from torchvision.ops import box_iou

# The antenna in the demo query 00000.jpg (XYXY), from airdet/assets/demo/queries/instances.json.
ANTENNA = [189.0, 205.0, 409.0, 445.0]


def test_readme_python_example_runs_and_finds_the_object(tmp_path, monkeypatch):
    text = (Path(__file__).parents[2] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README has no python example"
    monkeypatch.chdir(tmp_path)  # it writes site.classes
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    dets = namespace["dets"]
    assert len(dets) >= 1 and set(dets.names) == {"satellite antenna"}
    assert np.all(dets.scores >= 0.3)
    iou = box_iou(torch.as_tensor(dets.boxes_xyxy[:1]), torch.tensor([ANTENNA]))
    assert iou.item() >= 0.5, "the top detection of the README example should be the antenna"
    assert namespace["det"].classes == []  # the example ends by removing its class
    assert "add_shots" in blocks[0] and "add_negatives" in blocks[0]
    assert (tmp_path / "site.classes").is_file()
