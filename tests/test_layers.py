"""The house's layering: every import inside tractionlab points down, and no module imports itself back.

The layers, lowest first, are the package's folders. A module may import from its own layer or
from a lower one, at module level or inside a function alike, and the imports between modules
of one layer form no cycle. The package root (``tractionlab/__init__.py``) re-exports the public
API and is above everything: no module imports from it.
"""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "tractionlab"

#: The folders of src/tractionlab, lowest layer first; folders of one layer are peers that
#: import nothing from each other.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("core",),
    ("model",),
    ("control",),
    ("sim",),
    ("clinic",),
    ("device",),
    ("viz",),
    ("paper", "sweep", "ui"),
    ("app",),
)
FOLDERS = {folder: rank for rank, peers in enumerate(LAYERS) for folder in peers}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, name: str | None = None) -> list[tuple[int, str]]:
    """Every tractionlab module that ``path`` imports (line, dotted name), wherever the import stands.

    ``name`` is the module's dotted name (default: from its place in the package).
    """
    name = name or _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "tractionlab"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "tractionlab":
                continue
            # ``from tractionlab.sim import fast`` imports the module tractionlab.sim.fast
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                found.append((node.lineno, sub if _is_module(sub) else mod))
    return found


def _is_module(dotted: str) -> bool:
    rel = Path(*dotted.split(".")[1:])
    return (PACKAGE / rel).with_suffix(".py").is_file() or (PACKAGE / rel / "__init__.py").is_file()


def _folder(module: str) -> str:
    """The layer folder of a module ('' for the package root)."""
    parts = module.split(".")
    if len(parts) > 1 and parts[1] not in FOLDERS:
        raise AssertionError(f"{module} lies in no layer: every module belongs to one of {sorted(FOLDERS)}")
    return parts[1] if len(parts) > 1 else ""


def _layer(module: str) -> int:
    folder = _folder(module)
    return FOLDERS[folder] if folder else len(LAYERS)


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_lies_in_a_layer() -> None:
    loose = [p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py"]
    assert loose == [], f"modules outside the layer folders: {loose}"
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders <= set(FOLDERS), f"folders in no layer: {sorted(folders - set(FOLDERS))}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: _module_name(p))
def test_imports_point_down(path: Path) -> None:
    me = _module_name(path)
    if me == "tractionlab":
        return
    upward = [
        f"line {line}: {target} ({_folder(target) or 'the package root'})"
        for line, target in _imports(path)
        if _layer(target) > _layer(me) or (_layer(target) == _layer(me) and _folder(target) != _folder(me))
    ]
    assert upward == [], f"{me} ({_folder(me)}) imports upward or from a peer: {upward}"


def test_no_import_cycle() -> None:
    graph: dict[str, set[str]] = {}
    for path in MODULES:
        me = _module_name(path)
        if me == "tractionlab":
            continue
        # a package's __init__ is imported on the way to its modules: a module importing its own
        # package's __init__ is not a cycle through the code of that __init__, which imports nothing
        graph[me] = {t for _, t in _imports(path) if t != me and not me.startswith(t + ".")}
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as err:
        pytest.fail(f"import cycle: {' -> '.join(err.args[1])}")


def test_the_checker_sees_function_level_and_relative_imports(tmp_path: Path) -> None:
    """The checks above can fail: upward imports inside a function, absolute or relative, are found."""
    probe = tmp_path / "probe.py"
    probe.write_text("import numpy\n\ndef f():\n    from tractionlab.paper import studies\n    from ..app import cli\n")
    targets = [t for _, t in _imports(probe, "tractionlab.model.probe")]
    assert targets == ["tractionlab.paper.studies", "tractionlab.app.cli"]
    assert all(_layer(t) > _layer("tractionlab.model.probe") for t in targets)
