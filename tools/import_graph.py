"""The import graph of simlidar and bmlicap, read from the source, and its cycles.

    python tools/import_graph.py                    # cycles of simlidar + bmlicap, one per line
    python tools/import_graph.py --edges            # every edge too ("local" marks a function-local import)
    python tools/import_graph.py --check            # exit status 1 when there is a cycle
    python tools/import_graph.py --root DIR --packages pkg1 pkg2

Every ``import`` and ``from ... import`` counts, at module level and inside functions (a
function-local import is the usual way a cycle is hidden; it still is one), relative imports
resolved. ``from a.b import c`` is an edge to ``a.b.c`` when that is a module of the tree, else to
``a.b``; ``import a.b.c`` is an edge to ``a.b.c``. Importing a submodule also runs its packages'
``__init__`` files, but that is not counted as an edge to them: otherwise every package whose
``__init__`` re-exports its submodules would be a cycle, and the rule that keeps a package acyclic
is that its submodules import each other by their own paths, never through the ``__init__``.

A cycle is a strongly connected component of more than one module (or a module importing itself);
each is printed as its members and one shortest loop through them.
"""
from __future__ import annotations

import argparse
import ast
import sys
from collections import deque
from pathlib import Path

DEFAULT_PACKAGES = ("simlidar", "bmlicap")


def module_files(root: Path, packages) -> dict[str, Path]:
    """{dotted module name: file} for every .py file of the packages under root."""
    out = {}
    for pkg in packages:
        base = root / pkg
        if not base.is_dir():
            raise ValueError(f"packages: {pkg!r} is not a folder of {root}")
        for path in sorted(base.rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _imported(tree: ast.Module, module: str, is_package: bool):
    """(target name, line, local) for every import in the tree; local: inside a function."""
    found = []

    def visit(node, local):
        for child in ast.iter_child_nodes(node):
            inner = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                found.extend((a.name, child.lineno, local, ()) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    # a package's own name is its first level; a module's is its parent's
                    anchor = module.split(".")
                    drop = child.level - 1 if is_package else child.level
                    anchor = anchor[:len(anchor) - drop] if drop else anchor
                    base = ".".join(anchor + ([base] if base else []))
                found.append((base, child.lineno, local, tuple(a.name for a in child.names)))
            visit(child, inner)

    visit(tree, False)
    return found


def import_graph(root: str | Path = ".", packages=DEFAULT_PACKAGES) -> dict[str, dict[str, dict]]:
    """{module: {imported module: {"line": first line, "local": only function-local}}} over the
    modules of ``packages`` under ``root`` (imports of other packages are left out)."""
    root = Path(root)
    files = module_files(root, packages)
    graph: dict[str, dict[str, dict]] = {}
    for module, path in files.items():
        tree = ast.parse(path.read_text(), str(path))
        edges: dict[str, dict] = {}
        for base, line, local, names in _imported(tree, module, path.name == "__init__.py"):
            targets = [f"{base}.{n}" if f"{base}.{n}" in files else base for n in names] or [base]
            for target in targets:
                if target not in files:
                    continue
                seen = edges.setdefault(target, {"line": line, "local": local})
                seen["local"] = seen["local"] and local
        graph[module] = edges
    return graph


def strongly_connected(graph) -> list[list[str]]:
    """Tarjan's components of more than one module, or of one importing itself; sorted."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]

    def visit(v):
        # iterative, so a deep chain of imports cannot hit the recursion limit
        work = [(v, iter(sorted(graph[v])))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        while work:
            node, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1 or node in graph[node]:
                        out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def shortest_loop(graph, component) -> list[str]:
    """A shortest import loop inside a component, first module repeated at the end."""
    members = set(component)
    best = None
    for start in component:
        prev, queue = {start: None}, deque([start])
        while queue:
            v = queue.popleft()
            for w in sorted(graph[v]):
                if w == start and (v != start or len(component) == 1):
                    loop = [v]
                    while prev[loop[-1]] is not None:
                        loop.append(prev[loop[-1]])
                    loop = loop[::-1] + [start]
                    if best is None or len(loop) < len(best):
                        best = loop
                    queue.clear()
                    break
                if w in members and w not in prev and w != start:
                    prev[w] = v
                    queue.append(w)
    return best


def describe_loop(graph, loop) -> str:
    """``a -> b (local, line 12) -> a (line 3)``."""
    text = loop[0]
    for a, b in zip(loop, loop[1:]):
        e = graph[a][b]
        text += f" -> {b} ({'local, ' if e['local'] else ''}line {e['line']} of {a})"
    return text


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python tools/import_graph.py",
                                description="Print the import cycles of the packages (function-local imports included).")
    p.add_argument("--root", default=str(Path(__file__).resolve().parent.parent), help="the repository root")
    p.add_argument("--packages", nargs="+", default=list(DEFAULT_PACKAGES))
    p.add_argument("--edges", action="store_true", help="print every edge as well")
    p.add_argument("--check", action="store_true", help="exit status 1 when there is a cycle")
    args = p.parse_args(argv)
    try:
        graph = import_graph(args.root, args.packages)
    except (ValueError, SyntaxError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.edges:
        for a in sorted(graph):
            for b, e in sorted(graph[a].items()):
                print(f"{a} -> {b}{'  (local)' if e['local'] else ''}")
    comps = strongly_connected(graph)
    edges = sum(len(v) for v in graph.values())
    local = sum(e["local"] for v in graph.values() for e in v.values())
    print(f"{len(graph)} modules, {edges} import edges ({local} only function-local), "
          f"{len(comps)} cycles (strongly connected groups)")
    for comp in comps:
        print(f"cycle of {len(comp)}: {', '.join(comp)}")
        print(f"  e.g. {describe_loop(graph, shortest_loop(graph, comp))}")
    return 1 if args.check and comps else 0


if __name__ == "__main__":
    raise SystemExit(main())
