"""The package's import graph is a DAG in the layers README.md's Layout section draws.

Every import counts, function-local ones too; only ``if TYPE_CHECKING:`` blocks, which
never run, are left out. A module may import its own package's modules and those of
the layers below its own.
"""

from __future__ import annotations

import ast
import graphlib
import re

import pytest

from tests.conftest import REPO

PACKAGE = REPO / "torchcalli"


def _modules() -> dict[str, ast.Module]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = ast.parse(path.read_text(encoding="utf-8"), str(path))
    return out


def _imports(tree: ast.Module, name: str, is_package: bool, known: set[str]) -> set[str]:
    """The package's modules that ``name`` imports (a name imported from a module counts
    as that module; a submodule imported from a package counts as the submodule)."""
    skip = {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
        for n in ast.walk(node)
    }
    found = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = name.split(".") if is_package else name.split(".")[:-1]
                here = here[: len(here) - node.level + 1]
                base = ".".join(here + ([base] if base else []))
            subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known]
            targets = subs if len(subs) == len(node.names) else [base, *subs]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def _graph() -> dict[str, set[str]]:
    trees = _modules()
    known = set(trees)
    init = {p for p in known if (PACKAGE.parent / p.replace(".", "/") / "__init__.py").is_file()}
    return {m: _imports(t, m, m in init, known) for m, t in trees.items()}


def _layers() -> list[set[str]]:
    """The layers of the README's Layout section, top (entry points) first."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    block = re.search(r"## Layout.*?```\n(.*?)```", text, re.S).group(1)
    layers = []
    for line in block.splitlines():
        m = re.match(r"^\s*\d+\s+([\w, /]+?)(?:\s{2,}|$)", line)
        if m:
            layers.append({n.strip().rstrip("/") for n in m.group(1).split(",")})
    return layers


def _part(module: str) -> str:
    """``torchcalli.sim2real.gap`` -> ``sim2real``; the package itself -> ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_the_import_graph_has_no_cycle():
    graph = _graph()
    try:
        list(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as exc:
        pytest.fail(f"import cycle: {' -> '.join(exc.args[1])}")


def test_every_module_sits_in_a_layer_and_imports_only_below_it():
    layers = _layers()
    assert len(layers) >= 5, "README.md's Layout section lists no layers"
    rank = {name: i for i, layer in enumerate(layers) for name in layer}
    graph = _graph()
    parts = {_part(m) for m in graph} - {""}
    assert parts <= set(rank), f"not in a layer of README.md: {sorted(parts - set(rank))}"
    wrong = [
        f"{m} -> {d}"
        for m, deps in graph.items()
        for d in deps
        if _part(m) and _part(d) != _part(m) and rank[_part(d)] <= rank[_part(m)]
    ]
    assert not wrong, "imports of a layer at or above the importer's: " + ", ".join(wrong)


def test_the_test_finds_an_upward_import(tmp_path):
    """The walk sees a function-local import and resolves relative ones."""
    tree = ast.parse("def f():\n    from torchcalli.jobs import JOBS\nfrom . import canvas\n")
    known = {"torchcalli.jobs", "torchcalli.canvas", "torchcalli.errors"}
    assert _imports(tree, "torchcalli.errors", False, known) == {
        "torchcalli.jobs",
        "torchcalli.canvas",
    }
