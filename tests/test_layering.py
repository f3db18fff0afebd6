"""The import layering of the package (docs/design.md, "Layers"), read from the source with ``ast``: every import,
lazy ones inside functions included, so an arrow that runs up fails here before it lands."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "airdet"

# The robot-facing front-ends and the shell: they build on the Detector API, and nothing below them imports them.
FRONT_ENDS = ("airdet.cli", "airdet.service", "airdet.ros", "airdet.sources", "airdet.sinks", "airdet.stream",
              "airdet.track", "airdet.live", "airdet.demo", "airdet.ros2")
# What the network may import: itself, the plain types, and the leaves with no imports of their own.
MODEL_MAY_IMPORT = ("airdet.model", "airdet.structures", "airdet.config", "airdet.defaults", "airdet.version")
# The leaves: imported by everything, they import nothing of the package (the CLI's --help reads them).
LEAVES = ("airdet.defaults", "airdet.version")


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """The airdet modules ``path`` imports (absolute names; ``from . import x`` counted as the package)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "airdet"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] == "airdet":
                found.add(target)
    return found


MODULES = {module_name(p): imports_of(p) for p in sorted(PACKAGE.rglob("*.py"))}


def within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_the_scan_sees_the_package():
    assert "airdet.model.airdet" in MODULES and "airdet.structures" in MODULES["airdet.model.airdet"]
    assert "airdet.cli.options" in MODULES["airdet.cli.detect"]


@pytest.mark.parametrize("name", sorted(n for n in MODULES if within(n, ("airdet.model",))))
def test_model_imports_nothing_above_structures_and_config(name):
    above = sorted(t for t in MODULES[name] if not within(t, MODEL_MAY_IMPORT))
    assert not above, f"{name} imports {above}"


@pytest.mark.parametrize("name", sorted(n for n in MODULES if not within(n, FRONT_ENDS)))
def test_nothing_below_the_front_ends_imports_them(name):
    up = sorted(t for t in MODULES[name] if within(t, FRONT_ENDS))
    assert not up, f"{name} imports the front-end(s) {up}"


def test_front_ends_do_not_import_each_others_insides():
    # the console and the ROS node share the robot I/O (sources, sinks, stream, bank tools), never each other
    for name, targets in MODULES.items():
        for a, b in (("airdet.service", "airdet.ros"), ("airdet.ros", "airdet.service"),
                     ("airdet.service", "airdet.cli"), ("airdet.ros", "airdet.cli")):
            if within(name, (a,)):
                assert not any(within(t, (b,)) for t in targets), f"{name} imports {b}"


def test_leaves_import_nothing_of_the_package_and_nothing_imports_the_root():
    for leaf in LEAVES:
        assert MODULES[leaf] == set(), f"{leaf} imports {MODULES[leaf]}"
    rooted = sorted(n for n, t in MODULES.items() if "airdet" in t and n != "airdet")
    assert not rooted, f"{rooted} import the package root (an arrow that runs up): import the defining module"


def top_level_imports(path: Path) -> tuple[set[str], set[str]]:
    """(third-party top-level modules, airdet modules) that ``path`` imports at module level: not inside functions
    or ``if TYPE_CHECKING``, where the runtime install never runs them."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    outside, ours = set(), set()
    for node in ast.parse(path.read_text(), str(path)).body:
        if isinstance(node, ast.Import):
            outside |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level:
            base = package.split(".")[: len(package.split(".")) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
            ours |= {target} | {f"{target}.{a.name}" for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            outside.add(node.module.split(".")[0])
    return outside - {"airdet"}, {t for t in ours if t in MODULES}


def test_the_torch_free_runtime_imports_no_torch_at_module_level():
    # everything OnnxDetector and `airdet detect --onnx-dir` load, followed through the package's own imports;
    # tests/runtime/test_torch_free.py runs them in a venv without torch
    roots = ["airdet.runtime.onnx_detector", "airdet.cli", "airdet.cli.detect", "airdet.cli.classes", "airdet.stream",
             "airdet.sources", "airdet.sinks", "airdet.live"]
    seen, todo = set(), list(roots)
    while todo:
        name = todo.pop()
        if name in seen or name not in MODULES:
            continue
        seen.add(name)
        path = PACKAGE.parent / (name.replace(".", "/") + ".py")
        if not path.is_file():
            path = PACKAGE.parent / name.replace(".", "/") / "__init__.py"
        outside, ours = top_level_imports(path)
        heavy = outside & {"torch", "torchvision", "pycocotools", "matplotlib", "tensorboard"}
        assert not heavy, f"{name} imports {sorted(heavy)} at module level: the runtime install has none"
        # a package's __init__ runs before any of its modules
        todo += [t for t in ours if t != name] + [name.rsplit(".", 1)[0]]
    assert "airdet.classes.registry" in seen and "airdet.classes.bank_file" in seen
