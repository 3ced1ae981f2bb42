"""The longest functions of the source tree, by lines from ``def`` to the body's last line.

    python tools/longest_functions.py                      # the 5 longest in simlidar, bmlicap, studies
    python tools/longest_functions.py -n 20 --packages simlidar

Methods count as ``Class.method``; a nested function counts on its own and inside its parent
(its lines are part of the parent's body).
"""
from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

DEFAULT_PACKAGES = ("simlidar", "bmlicap", "studies")


def functions(path: Path, root: Path) -> list[tuple[int, str, int]]:
    """(lines, "module:qualified.name", first line) of every function in one file."""
    tree = ast.parse(path.read_text(), str(path))
    module = ".".join(path.relative_to(root).with_suffix("").parts)
    out = []

    def visit(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = prefix + child.name
                out.append((child.end_lineno - child.lineno + 1, f"{module}:{name}", child.lineno))
                visit(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
    visit(tree, "")
    return out


def longest(root: Path, packages, n: int) -> list[tuple[int, str, int]]:
    found = []
    for pkg in packages:
        base = root / pkg
        if not base.is_dir():
            raise ValueError(f"--packages: {base} is not a folder")
        for f in sorted(base.rglob("*.py")):
            found += functions(f, root)
    return sorted(found, key=lambda t: (-t[0], t[1]))[:n]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-n", type=int, default=5, help="how many (default 5)")
    p.add_argument("--root", default=str(Path(__file__).resolve().parents[1]), help="the repository")
    p.add_argument("--packages", nargs="+", default=list(DEFAULT_PACKAGES))
    args = p.parse_args(argv)
    try:
        rows = longest(Path(args.root), args.packages, args.n)
    except (ValueError, SyntaxError) as e:
        print(f"longest_functions: {e}", file=sys.stderr)
        return 2
    for lines, name, first in rows:
        print(f"{lines:5d}  {name}  (line {first})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
