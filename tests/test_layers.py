"""Layers that point one way: every import of every module (top-level and inside functions) follows the
table below, no two packages import each other, and task plugins use only the public packages.

A *unit* is a package of ``equiperceiver`` (``scenes``), one of its top-level modules (``files``), the
package itself (``equiperceiver``: the public ``load``), or one task plugin (``plugin:NAME``: a folder under
``tasks/``, or the example package under ``examples/custom_task``). Imports are read with ``ast``; nothing
is imported or run.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "equiperceiver"
ANY = "*"  # the top of the stack (the CLI): may import every unit, and no unit may import it

# What each unit may import besides itself, from the bottom up: helpers; maths and layers; data and tasks;
# training; then posed scenes, depth prediction and reconstruction: reconstruct -> predict -> scenes.
LAYERS = {
    "errors": "",
    "resources": "",
    "progress": "",
    "files": "errors",
    "devices": "errors",
    "config": "errors",
    "geometry": "",
    "metrics": "",
    "encodings": "geometry",
    "nn": "geometry",
    "stereo": "nn geometry",
    "containers": "geometry",
    "testing": "containers geometry",
    "model": "nn geometry encodings containers config errors resources",
    "data": "geometry containers files errors progress",
    "tasks": "model data metrics geometry containers files errors devices resources",
    "pretrained": "",
    "train": "tasks model nn metrics geometry config files errors devices pretrained progress",
    "visualize": "tasks nn geometry containers config files errors",
    "scenes": "data geometry containers metrics files errors devices",
    "predict": "scenes stereo train data containers files errors devices",
    "reconstruct": "predict scenes data geometry files errors devices pretrained",
    PACKAGE: "predict",  # the public API: equiperceiver.load
    "commands": ANY,
    "cli": ANY,
}
# Task plugins import the toolkit and API (equiperceiver, equiperceiver.tasks and .toolkit) and the public
# packages a task builds on; never train, predict, reconstruct, nn, the CLI or another plugin.
PLUGIN_PUBLIC = {PACKAGE, *"tasks containers geometry metrics model data scenes files errors devices".split()}


def rules(table: dict[str, str] = LAYERS) -> dict[str, set[str] | str]:
    return {unit: deps if deps == ANY else set(deps.split()) for unit, deps in table.items()}


# --- the checker ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Import:
    module: str  # the importing module
    target: str  # the imported module: ``a.b`` of ``import a.b`` and of ``from a.b import c``
    line: int
    name: str = ""  # ``c`` of ``from a.b import c`` (maybe the submodule a.b.c)


def imports_of(module: str, source: str, *, is_package: bool = False) -> list[Import]:
    """Every import in ``source`` (of module ``module``) at any depth, relative ones resolved, and
    ``importlib.import_module("...")`` of a literal name."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [Import(module, a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # from . / .. import
                base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
            found += [Import(module, base, node.lineno, a.name) for a in node.names]
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None)) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            found.append(Import(module, node.args[0].value, node.lineno))
    return found


def package_units() -> set[str]:
    """The package, its top-level modules and its sub-packages."""
    top = ROOT / PACKAGE
    units = {p.stem for p in top.glob("*.py") if p.stem != "__init__"}
    return units | {p.name for p in top.iterdir() if (p / "__init__.py").is_file()} | {PACKAGE}


def unit_of(module: str, units: set[str], plugins: set[str]) -> str | None:
    """``equiperceiver.scenes.fusion`` -> ``scenes``; ``equiperceiver.load`` -> ``equiperceiver``;
    ``tasks.pose.task`` -> ``plugin:pose``; None for a module not of this project."""
    parts = module.split(".")
    if parts[0] == PACKAGE:
        return parts[1] if len(parts) > 1 and parts[1] in units else PACKAGE
    if parts[0] in plugins:  # an installed plugin's own package (examples/custom_task)
        return f"plugin:{parts[0]}"
    if parts[0] == "tasks" and len(parts) > 1:
        return f"plugin:{parts[1]}"
    return None


def violations(modules: dict[str, tuple[str, bool]], units: set[str], plugins: set[str]) -> list[str]:
    """``modules``: name -> (source, is_package). One line per import statement the table does not allow."""
    table, out = rules(), []
    for name, (source, is_package) in sorted(modules.items()):
        for imp in imports_of(name, source, is_package=is_package):
            src = unit_of(imp.module, units, plugins)
            dst = unit_of(f"{imp.target}.{imp.name}" if imp.name else imp.target, units, plugins)
            if dst is None or dst == src:
                continue
            where = f"{imp.module}:{imp.line} imports {imp.target}"
            if src.startswith("plugin:"):
                if dst not in PLUGIN_PUBLIC:
                    out.append(f"{where} ({src} -> {dst}: not a public package)")
            elif src not in table or (dst not in table and not dst.startswith("plugin:")):
                out.append(f"{where}: {src if src not in table else dst} is not in the LAYERS table")
            elif table[src] != ANY and dst not in table[src]:
                out.append(f"{where} ({src} -> {dst} is not allowed)")
    return list(dict.fromkeys(out))


def unit_graph(modules: dict[str, tuple[str, bool]], units: set[str], plugins: set[str]) -> dict[str, set]:
    """Which unit imports which, from the code."""
    graph: dict[str, set[str]] = {}
    for name, (source, is_package) in modules.items():
        for imp in imports_of(name, source, is_package=is_package):
            src = unit_of(imp.module, units, plugins)
            dst = unit_of(f"{imp.target}.{imp.name}" if imp.name else imp.target, units, plugins)
            if dst is not None and dst != src:
                graph.setdefault(src, set()).add(dst)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one unit (Tarjan's algorithm), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = stack[stack.index(v) :]
            del stack[stack.index(v) :]
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def project_modules() -> tuple[dict[str, tuple[str, bool]], set[str]]:
    """Every module of the package and of the plugins: name -> (source, is_package); and the package names
    of the installed example plugin."""
    example = ROOT / "examples" / "custom_task"
    found = [(p, ROOT) for p in [*(ROOT / PACKAGE).rglob("*.py"), *(ROOT / "tasks").rglob("*.py")]]
    found += [(p, example) for p in example.glob("*/**/*.py") if "build" not in p.relative_to(example).parts]
    modules, plugins = {}, set()
    for path, base in found:
        parts = list(path.relative_to(base).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        modules[".".join(parts[:-1] if is_package else parts)] = (path.read_text(), is_package)
        if base == example:
            plugins.add(parts[0])
    return modules, plugins


def reachable(start: str, table: dict[str, set[str]]) -> set[str]:
    """Every unit ``start`` may reach through ``table``."""
    seen, todo = set(), [start]
    while todo:
        for w in table[todo.pop()] - seen:
            seen.add(w)
            todo.append(w)
    return seen


# --- the rules --------------------------------------------------------------------------------------------
def test_every_unit_has_a_layer():
    """A new package or top-level module says what it may import."""
    assert sorted(package_units() - set(LAYERS)) == []


def test_the_table_keeps_the_rules():
    """The table itself is acyclic and keeps the rules (no failure is fixed by widening it against them)."""
    table = {u: deps for u, deps in rules().items() if deps != ANY}
    assert cycles(table) == []
    assert not any({"commands", "cli"} & deps for deps in table.values())
    assert "nn" not in reachable("geometry", table)
    assert {"predict", "reconstruct"}.isdisjoint(reachable("scenes", table))
    assert "reconstruct" not in reachable("predict", table)
    assert {"predict", "scenes"} <= table["reconstruct"] and "scenes" in table["predict"]
    assert PLUGIN_PUBLIC.isdisjoint({"train", "predict", "reconstruct", "nn", "commands", "cli"})


def test_imports_follow_the_layers():
    modules, plugins = project_modules()
    found = violations(modules, package_units(), plugins)
    assert found == [], "imports against the LAYERS table:\n" + "\n".join(found)


def test_no_two_packages_import_each_other():
    modules, plugins = project_modules()
    found = cycles(unit_graph(modules, package_units(), plugins))
    assert found == [], f"packages that import each other (directly or through others): {found}"


# --- the checker catches what it should -------------------------------------------------------------------
@pytest.mark.parametrize(
    "module, source, expected",
    [
        (
            "equiperceiver.scenes.x",
            "from equiperceiver.reconstruct import pipeline\n",
            "scenes -> reconstruct",
        ),
        (
            "equiperceiver.geometry.x",
            "def f():\n    from equiperceiver.nn import kernels\n",
            "geometry -> nn",
        ),
        (
            "equiperceiver.predict.x",
            "from ..reconstruct.options import ReconstructOptions\n",
            "predict -> recon",
        ),
        (
            "equiperceiver.data.x",
            "import importlib\nimportlib.import_module('equiperceiver.scenes')\n",
            "data ->",
        ),
        ("equiperceiver.nn.x", "import equiperceiver.newthing\n", "newthing is not in the LAYERS table"),
        ("tasks.x.task", "from equiperceiver.train.loop import move_to\n", "plugin:x -> train"),
        ("tasks.x.task", "from ..pose import TASK\n", "plugin:x -> plugin:pose"),
    ],
)
def test_a_violation_is_reported(module, source, expected):
    """Negative controls: synthetic modules that break a rule (from inside a function, through a relative
    import or importlib too) are reported."""
    found = violations({module: (source, False)}, package_units() | {"newthing"}, set())
    assert len(found) == 1 and expected in found[0], found


def test_allowed_imports_pass():
    """Positive controls: what the table allows, a unit's own modules, and a plugin's own modules."""
    source = "from equiperceiver.predict import load\nfrom . import pipeline\nfrom ..scenes import ply\n"
    plugin = "from .config import C\nimport equiperceiver\nfrom equiperceiver.scenes import selection\n"
    units = package_units()
    assert violations({"equiperceiver.reconstruct.x": (source, False)}, units, set()) == []
    assert violations({"tasks.x.task": (plugin, False)}, units, set()) == []


def test_a_cycle_is_found():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
