"""The import graph of a package tree, read from the source with `ast` (nothing is imported).

Every `import` and `from ... import` statement counts, at module level or inside a function
(a function-level import hides a loop from the interpreter, not from the design); relative
imports are resolved against the importing module's package. Dynamic imports
(`importlib.import_module`) are not seen.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Edge:
    """`source` imports `target` (both dotted module names) at `path`:`line`."""

    source: str
    target: str
    path: str
    line: int
    module_level: bool


def module_names(root: Path, package: str) -> dict[str, Path]:
    """Dotted name -> file of every module under root/package (a package is its __init__)."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _imports(tree: ast.AST):
    """(node, module_level) of every import statement; module level = not inside a def."""
    stack = [(child, True) for child in ast.iter_child_nodes(tree)]
    while stack:
        node, top = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node, top
        inner = top and not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        stack.extend((child, inner) for child in ast.iter_child_nodes(node))


def import_edges(root: Path, package: str) -> list[Edge]:
    """Every import between modules of `package` (external imports are left out)."""
    modules = module_names(root, package)

    def resolve(dotted: str) -> str | None:
        """The most specific module that `dotted` names or lies in."""
        while dotted and dotted not in modules:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    edges = []
    for name, path in modules.items():
        own_package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        rel = str(path.relative_to(root))
        for node, top in _imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    parts = own_package.split(".")
                    parts = parts[:len(parts) - node.level + 1]
                    base = ".".join(parts + ([node.module] if node.module else []))
                # `from pkg import name`: the submodule pkg.name when there is one, else pkg.
                targets = [f"{base}.{a.name}" for a in node.names]
            for target in targets:
                if target.split(".")[0] != package:
                    continue
                resolved = resolve(target)
                if resolved is not None and resolved != name:
                    edges.append(Edge(name, resolved, rel, node.lineno, top))
    return edges


def package_of(module: str, modules: dict[str, Path], shell: str) -> str:
    """The node of `module` in the package graph: its package, except that the modules
    directly in the `shell` package (the add-on's register/CLI/preferences files, which
    are not a layer) are each a node of their own."""
    if modules[module].name == "__init__.py":
        return module
    parent = module.rpartition(".")[0]
    return module if parent == shell else parent


def strongly_connected(nodes: set[str], edges: set[tuple[str, str]]) -> list[list[str]]:
    """The cycles of a directed graph as its strongly connected components with more than
    one node, each sorted, in sorted order (Tarjan's algorithm)."""
    succ: dict[str, list[str]] = {n: [] for n in nodes}
    for a, b in sorted(edges):
        succ[a].append(b)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in succ[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return sorted(found)


def describe(cycles: list[list[str]], edges: list[Edge], node_of) -> str:
    """Each cycle with the import statements that close it, for the failure message."""
    lines = []
    for comp in cycles:
        members = set(comp)
        lines.append("cycle: " + " <-> ".join(comp))
        for e in sorted(set(edges), key=lambda e: (e.path, e.line, e.target)):
            a, b = node_of(e.source), node_of(e.target)
            if a in members and b in members and a != b:
                where = "module level" if e.module_level else "in a function"
                lines.append(f"    {e.path}:{e.line}  {e.source} -> {e.target}  ({where})")
    return "\n".join(lines)
