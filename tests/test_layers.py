"""The packages' imports go one way: no import circle, and no module imports from a layer above its own.

Every import statement counts, wherever it stands: at module level, inside a function (a lazy import is a
dependency all the same, only a later one) and under `if TYPE_CHECKING:` (a type names the module it comes
from as surely as a call does). The source is read with `ast`; nothing is imported. The envs' entry-point
strings (`gym.register` in dualarm_sim/__init__.py) are not imports.
"""

from __future__ import annotations

import ast
import itertools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dualarm_sim", "hardware", "training")

# docs/architecture.md's layers, lowest first: a module may import its own layer and those below it.
# An entry names one module; `pkg.*` names a package and everything in it, unless a module of it is
# named in another layer.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "base",  # the cell file read and checked, and what every layer shares
        (
            "dualarm_sim",
            "dualarm_sim.config",
            "dualarm_sim.errors",
            "dualarm_sim.arguments",
            "dualarm_sim.progress",
            "dualarm_sim.threads",
        ),
    ),
    ("task", ("dualarm_sim.task.*",)),  # kinematics, moves, workspace, dynamics, planner: pure numpy
    ("perception", ("dualarm_sim.perception.*",)),  # numpy, scipy and OpenCV: below everything that sees
    (
        "models",  # the cell's MJCF model, its servos and variations; the sensing model
        (
            "dualarm_sim.physics.cell_scene",
            "dualarm_sim.physics.servo",
            "dualarm_sim.physics.scene_file",
            "dualarm_sim.physics.randomization",
            "dualarm_sim.sensing.sensing_model",
        ),
    ),
    ("cell, kinematic envs", ("dualarm_sim.cell.*", "dualarm_sim.envs.*")),
    ("backends", ("dualarm_sim.physics.*", "dualarm_sim.envs.cell_env", "dualarm_sim.envs.physics")),
    ("experiments", ("dualarm_sim.experiments.*", "dualarm_sim.sensing.*")),  # each a Python API
    ("training, hardware", ("training.*", "hardware.*")),
    ("commands", ("dualarm_sim.commands.*", "dualarm_sim.cli")),
)


def modules(root: Path = ROOT, packages: tuple[str, ...] = PACKAGES) -> dict[str, Path]:
    """Dotted module name -> source file, for every module of `packages` under `root`."""
    found = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imports(name: str, path: Path, known: dict[str, Path]) -> dict[str, int]:
    """The modules of `known` that `name` imports anywhere in its source -> the line of the first such import.

    `from a import b` imports the module a.b where there is one, else a (b is a name in it)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: dict[str, int] = {}
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            source = node.module or ""
            if node.level:  # relative: from the package, or that many levels up
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join([*base, *([source] if source else [])])
            targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in known else source for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # import a.b.c of an outside a, or a name's module
                target = target.rpartition(".")[0]
            if target and target != name:
                found.setdefault(target, node.lineno)
    return found


def import_graph(root: Path = ROOT, packages: tuple[str, ...] = PACKAGES) -> dict[str, dict[str, int]]:
    known = modules(root, packages)
    return {name: imports(name, path, known) for name, path in known.items()}


def circles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One circle per group of modules that reach each other: [a, b, ..., a], the shortest through the first."""
    reach = {name: _reachable(graph, name) for name in graph}
    found, seen = [], set()
    for name in sorted(graph):
        if name in seen or name not in reach[name]:
            continue
        group = {other for other in reach[name] if name in reach[other]}
        seen |= group
        found.append(_path(graph, name, name, group))
    return found


def _reachable(graph: dict[str, dict[str, int]], start: str) -> set[str]:
    found, todo = set(), list(graph[start])
    while todo:
        name = todo.pop()
        if name not in found:
            found.add(name)
            todo.extend(graph[name])
    return found


def _path(graph: dict[str, dict[str, int]], start: str, end: str, within: set[str]) -> list[str]:
    """The shortest import path start -> ... -> end through `within` (breadth first)."""
    previous: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for name in frontier:
            for target in sorted(graph[name]):
                if target == end:
                    path = [end, name]
                    while path[-1] != start:
                        path.append(previous[path[-1]])
                    return path[::-1]
                if target in within and target not in previous:
                    previous[target] = name
                    following.append(target)
        frontier = following
    raise AssertionError(f"no path {start} -> {end}")


def layer_of(name: str) -> int | None:
    """The index in LAYERS of the layer `name` belongs to: its own entry, else the longest `pkg.*` around it."""
    best, depth = None, -1
    for index, (_, entries) in enumerate(LAYERS):
        for entry in entries:
            if entry == name:
                return index
            package = entry.removesuffix(".*")
            if entry.endswith(".*") and (name == package or name.startswith(package + ".")) and len(package) > depth:
                best, depth = index, len(package)
    return best


def _shown(graph: dict[str, dict[str, int]], circle: list[str]) -> str:
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in itertools.pairwise(circle)) + f" -> {circle[-1]}"


def test_the_packages_have_no_import_circle():
    graph = import_graph()
    found = [_shown(graph, circle) for circle in circles(graph)]
    assert not found, "import circles:\n" + "\n".join(found)


def test_no_module_imports_from_a_layer_above_its_own():
    graph = import_graph()
    upward = [
        f"{name} ({LAYERS[layer_of(name)][0]}) imports {target} ({LAYERS[layer_of(target)][0]}), line {line}"
        for name, targets in sorted(graph.items())
        for target, line in sorted(targets.items())
        if layer_of(name) is not None and layer_of(target) is not None and layer_of(target) > layer_of(name)
    ]
    assert not upward, "imports against the layer order:\n" + "\n".join(upward)


def test_every_module_has_a_layer_and_every_entry_a_module():
    known = modules()
    assert [name for name in sorted(known) if layer_of(name) is None] == []
    entries = [entry.removesuffix(".*") for _, layer in LAYERS for entry in layer]
    assert [entry for entry in entries if entry not in known] == []
    assert len(entries) == len(set(entries))


def test_a_circle_is_found_through_lazy_relative_and_type_only_imports(tmp_path):
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "low.py").write_text("def f():\n    from pkg.high import g\n")  # lazy, absolute
    (package / "high.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import mid\n")
    (package / "mid.py").write_text("from .low import f\n")  # relative, a name of the module
    graph = import_graph(tmp_path, ("pkg",))
    assert circles(graph) == [["pkg.high", "pkg.mid", "pkg.low", "pkg.high"]]
    assert _shown(graph, circles(graph)[0]).startswith("pkg.high (line 3) -> pkg.mid (line 1)")
