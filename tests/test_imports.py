"""The modules of diagrams/ import each other without a circle: each
import, at module level or inside a function, is an edge of a graph that
must have no cycle."""

import ast
import pathlib

import networkx as nx

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = "diagrams"


def _modules() -> dict[str, pathlib.Path]:
    modules = {}
    for path in (ROOT / PACKAGE).rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def _imported(module: str, path: pathlib.Path, modules) -> set[str]:
    """The diagrams modules that `module` imports (a `from P import name`
    imports P.name when that is a module, else P)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                for a in node.names
            ]
        else:
            continue
        found |= {n for n in names if n in modules and n != module}
    return found


def import_graph() -> nx.DiGraph:
    modules = _modules()
    graph = nx.DiGraph()
    graph.add_nodes_from(modules)
    for module, path in modules.items():
        for target in _imported(module, path, modules):
            graph.add_edge(module, target)
    return graph


def test_the_checker_sees_imports_inside_functions():
    graph = import_graph()
    # diagrams.cli imports the commands' modules inside its functions.
    assert graph.has_edge("diagrams.cli", "diagrams.report")
    assert graph.has_edge("diagrams.study.command", "diagrams.study.runner")


def test_no_import_cycle_in_diagrams():
    cycles = list(nx.simple_cycles(import_graph()))
    assert not cycles, "import cycles: " + "; ".join(
        " -> ".join(c + [c[0]]) for c in sorted(cycles, key=len)[:10]
    )
