"""Print pip constraints that pin every dependency of pyproject.toml (the package's, its extras') to its floor:
``name>=X`` -> ``name==X.*``, for the package's dependencies and its extras but the test tools. ``make test-floors`` installs the test extras under them and runs the quick tier, so a
floor that no longer works fails there rather than on a user's machine."""
import re
import sys
import tomllib
from pathlib import Path

project = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())["project"]
# the package's own dependencies and its product extras; the test tools (pytest, hypothesis, ...) resolve freely:
# what a user installs is what the floors promise
extras = project["optional-dependencies"]
reqs = list(project["dependencies"]) + [r for name, extra in extras.items() if name != "test" for r in extra]
floors: dict[str, str] = {}
for req in reqs:
    m = re.match(r"^([A-Za-z0-9_.-]+)(\[[^\]]*\])?\s*(.*)$", req.split(";")[0].strip())
    name, spec = m.group(1).lower(), m.group(3)
    if name == "airdet":
        continue
    low = re.search(r">=\s*([0-9][^,\s]*)", spec)
    if low:
        floors[name] = max(floors.get(name, low.group(1)), low.group(1), key=lambda v: [int(x) for x in re.findall(r"\d+", v)])
for name, version in sorted(floors.items()):
    print(f"{name}=={version}.*")  # the floor's release series: 4.7 is 4.7.0.68 for OpenCV
sys.exit(0)
