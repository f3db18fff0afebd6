"""The README's "Use it on your robot" shell block runs as written (from the repository root, on the shipped model
and demo set): the class-bank lines (the calibration too), the folder detects, the demo bag and the detect on it; the camera line needs a
camera, and its code path is tested in tests/cli/test_detect.py and tests/sources."""
import re
import shlex
from pathlib import Path

import pytest

from airdet.cli import main

ROOT = Path(__file__).parents[2]


@pytest.mark.slow
def test_readme_robot_commands_run(tmp_path, monkeypatch, capsys):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Use it on your robot.*?```bash\n(.*?)```", text, flags=re.S).group(1)
    block = re.sub(r"\\\n\s*", " ", block)
    lines = [line.split("#")[0].strip() for line in block.splitlines()]
    demo = str(ROOT / "airdet" / "assets" / "demo")
    runnable = [line.replace("$D", demo) for line in lines
                if line.startswith(("airdet classes", "airdet bench demo-bag"))
                or (line.startswith("airdet detect") and ("$D" in line or "outputs/demo.bag" in line))]
    assert len(runnable) == 9
    monkeypatch.chdir(tmp_path)
    for line in runnable:
        argv = shlex.split(line)[1:]
        if argv[0] == "detect":
            argv += ["--max-frames", "2", "--no-progress"]
        assert main(argv) == 0, line
    assert (tmp_path / "outputs" / "demo.png").is_file()
    assert len(list((tmp_path / "outputs" / "detect" / "frames").iterdir())) == 2
    assert (tmp_path / "outputs" / "dets.bag").is_file()  # the bag copy with the detections
    out = capsys.readouterr().out
    assert "satellite antenna" in out
    assert "calibrating 5 classes against 25 frames (their objects left out)" in out
    assert "kept 2 shot frames" in out and "calibrating 1 class against 2 frames (their objects left out)" in out
