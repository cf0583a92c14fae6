"""The package's import structure (DESIGN 2), read from the source with ``ast`` (nothing is imported).

Every ``import`` and ``from ... import`` of an ``mjxfall`` module counts, at
module level or inside a function. ``from pkg import name`` is an import of
the module ``pkg.name`` where that module exists, else of ``pkg``; importing
a submodule does not count as importing its parent package.

- No import cycle between mjxfall modules.
- No upward import. The layers, lowest first: kernels < robot < sim < sweep <
  store < report < cli; a module imports only from its own layer or those
  before it. ``mjxfall/__init__`` (the public kernel API), ``mjxfall._struct``
  and ``mjxfall._io`` are shared helpers: any module may import them, and
  they import only each other and the kernels.
- No private name (``_x``) imported from a module of another package
  (``mjxfall.report.filmstrip`` may not reach into ``mjxfall.sweep.config``'s
  helpers); a package may re-export its own submodules' private names.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "mjxfall"
LAYERS = ("kernels", "robot", "sim", "sweep", "store", "report", "cli")
SHARED = ("mjxfall", "mjxfall._struct", "mjxfall._io")


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, pathlib.Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _imports(name: str) -> list[tuple[str, str, int]]:
    """(imported module, name taken from it or "", line) for every mjxfall import of module ``name``."""
    tree = ast.parse(MODULES[name].read_text(), filename=str(MODULES[name]))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, "", node.lineno) for a in node.names if a.name.split(".")[0] == "mjxfall"]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = name.split(".") if _is_package(name) else name.split(".")[:-1]
                here = here[: len(here) - (node.level - 1)]
                base = ".".join(here + ([node.module] if node.module else []))
            if base.split(".")[0] != "mjxfall":
                continue
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.append((sub, "", node.lineno) if sub in MODULES else (base, a.name, node.lineno))
    return out


GRAPH = {name: sorted({m for m, _, _ in _imports(name) if m != name}) for name in MODULES}


def layer(name: str) -> str:
    """The layer of a module: ``shared``, or one of LAYERS (its first name below ``mjxfall``)."""
    if name in SHARED:
        return "shared"
    top = name.split(".")[1]
    assert top in LAYERS, f"{name}: give mjxfall.{top} a layer in tests/test_layers.py (and DESIGN 2)"
    return top


def _cycles(graph: dict[str, list[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_every_module_has_a_layer():
    assert "mjxfall.sweep.config" in MODULES and "mjxfall.cli" in MODULES
    for name in MODULES:
        layer(name)


def test_no_import_cycles():
    cycles = _cycles(GRAPH)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def _allowed(importer: str, imported: str) -> bool:
    a, b = layer(importer), layer(imported)
    if b == "shared":
        return True
    if a == "shared":
        return b == LAYERS[0]
    return LAYERS.index(b) <= LAYERS.index(a)


def test_no_upward_imports():
    bad = [f"{MODULES[name].relative_to(PACKAGE.parent)}:{line}: {name} ({layer(name)}) imports {mod} ({layer(mod)})"
           for name in MODULES for mod, _, line in _imports(name) if mod != name and not _allowed(name, mod)]
    assert not bad, "upward imports (layers: " + " < ".join(LAYERS) + "):\n" + "\n".join(bad)


def _package_of(name: str) -> str:
    return name if _is_package(name) else name.rsplit(".", 1)[0]


def test_no_private_names_from_other_packages():
    bad = []
    for name in MODULES:
        for mod, taken, line in _imports(name):
            if taken.startswith("_") and mod in MODULES and _package_of(mod) != _package_of(name) \
                    and not (_is_package(mod) and mod == _package_of(name)):
                bad.append(f"{MODULES[name].relative_to(PACKAGE.parent)}:{line}: {name} imports {mod}.{taken}")
    assert not bad, "private names imported across packages:\n" + "\n".join(bad)


@pytest.mark.parametrize("importer, imported, allowed", [
    ("mjxfall.sweep.runner", "mjxfall.sim.validate", True),
    ("mjxfall.sweep.single", "mjxfall.report.plots", False),
    ("mjxfall.sweep.runner", "mjxfall.store", False),
    ("mjxfall.store", "mjxfall.sim.outcomes", True),
    ("mjxfall.store", "mjxfall.sweep.config", True),
    ("mjxfall.kernels.geometry", "mjxfall._struct", True),
    ("mjxfall", "mjxfall.kernels.geometry", True),
    ("mjxfall", "mjxfall.sim.validate", False),
])
def test_the_rule_itself(importer, imported, allowed):
    assert _allowed(importer, imported) == allowed


def test_the_cycle_finder_itself():
    assert _cycles({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == [["a", "b", "c"]]
    assert _cycles({"a": ["b"], "b": []}) == []
