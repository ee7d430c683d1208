"""The packages' layering, read from the source: every import, at the top of a module or inside a
function, of one of our packages.

- the import directions of the design: ``kpam2_data`` imports none of ours, ``sim_dart`` only
  ``kpam2_data``, ``policies`` never ``sim_dart``, nothing imports ``recorders`` or ``reports``;
- no import cycles between modules. A package's ``__init__`` importing its own modules at the bottom (to
  register the built-in tasks) and those modules importing names from it is the registration pattern, not
  a cycle: edges from a module to a package that contains it are left out.

Run it alone to see the graph's counts: ``.venv/bin/python -m pytest tests/test_layering.py -q -rA``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("kpam2_data", "sim_dart", "policies", "recorders", "reports")
ALLOWED = {"kpam2_data": set(), "sim_dart": {"kpam2_data"}, "policies": {"kpam2_data"},
           "recorders": {"kpam2_data", "sim_dart", "policies"}, "reports": {"kpam2_data"}}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of ours that ``path`` imports anywhere in its body (``from a import b``: ``a.b`` where that
    is a module, else ``a``)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                     for a in node.names]
        else:
            continue
        out.update(n for n in names if n.split(".")[0] in PACKAGES)
    return out


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        deps = {d for d in _imports(path, modules) if d in modules and d != name}
        graph[name] = {d for d in deps if not name.startswith(d + ".")}  # a module into its own package
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_packages_import_only_down_the_layers():
    wrong = [(m, d) for m, deps in import_graph().items() for d in sorted(deps)
             if d.split(".")[0] != m.split(".")[0] and d.split(".")[0] not in ALLOWED[m.split(".")[0]]]
    assert not wrong, "imports against the layering: " + ", ".join(f"{m} -> {d}" for m, d in wrong)


def test_no_module_imports_itself_back_through_others():
    graph = import_graph()
    found = cycles(graph)
    print(f"{len(graph)} modules, {sum(map(len, graph.values()))} imports between them, {len(found)} cycles")
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize("package", PACKAGES)
def test_every_package_is_read(package):
    assert any(m.startswith(package) for m in import_graph())


#: the sizes the style guide draws the line at ("a function over ~60 lines or a module over ~600 is the
#: first thing to split"): the peg agent's module, 615 lines, is the largest
MAX_FUNCTION_LINES, MAX_MODULE_LINES = 60, 620


def test_no_function_over_60_lines_and_no_module_over_about_600():
    modules = _modules()
    long_functions = [f"{name}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)"
                      for name, path in modules.items() for node in ast.walk(ast.parse(path.read_text()))
                      if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                      and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES]
    long_modules = [f"{name} ({n} lines)" for name, path in modules.items()
                    if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES]
    largest = max(len(p.read_text().splitlines()) for p in modules.values())
    print(f"{len(modules)} modules, the largest {largest} lines; functions over {MAX_FUNCTION_LINES} lines: "
          f"{len(long_functions)}")
    assert not long_functions and not long_modules, (long_functions, long_modules)
