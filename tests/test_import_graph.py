"""tools/import_graph.py: the import graph read from the source, and the cycles it finds."""
import importlib.util
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("import_graph", REPO / "tools" / "import_graph.py")
G = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(G)


def _tiny_tree(root: Path) -> Path:
    """pkg.a -> pkg.b only inside a function, pkg.b -> pkg.a through a relative import: one cycle;
    the package __init__ re-exporting a and c importing a are not cycles."""
    pkg = root / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from pkg.a import f\n")
    (pkg / "a.py").write_text("import os\n\n\ndef f():\n    from pkg import b\n    return b\n")
    (pkg / "b.py").write_text("from . import a\n")
    (pkg / "c.py").write_text("from pkg.a import f\n")
    return root


def test_worked_example_finds_the_hidden_cycle_and_only_it(tmp_path):
    graph = G.import_graph(_tiny_tree(tmp_path), ["pkg"])
    assert graph == {
        "pkg": {"pkg.a": {"line": 1, "local": False}},
        "pkg.a": {"pkg.b": {"line": 5, "local": True}},  # `from pkg import b` names the submodule
        "pkg.b": {"pkg.a": {"line": 1, "local": False}},  # `from . import a` resolved
        "pkg.c": {"pkg.a": {"line": 1, "local": False}},
    }
    comps = G.strongly_connected(graph)
    assert comps == [["pkg.a", "pkg.b"]]
    assert G.shortest_loop(graph, comps[0]) == ["pkg.a", "pkg.b", "pkg.a"]


def test_the_tree_has_no_import_cycle():
    graph = G.import_graph(REPO, ["simlidar", "bmlicap"])
    assert all(m in graph for m in ("simlidar.dataset.writer", "simlidar.motions.record", "simlidar.export",
                                    "simlidar.effects.points", "simlidar.raycast.casting",
                                    "simlidar.generate.__main__", "bmlicap.runconfig"))
    loops = [G.describe_loop(graph, G.shortest_loop(graph, comp)) for comp in G.strongly_connected(graph)]
    assert loops == []


def test_command_line_reports_cycles_and_refuses_a_missing_package(tmp_path):
    root = _tiny_tree(tmp_path)
    r = subprocess.run([sys.executable, str(REPO / "tools" / "import_graph.py"), "--root", str(root),
                        "--packages", "pkg", "--check"], capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    assert "4 modules, 4 import edges (1 only function-local), 1 cycles" in r.stdout
    assert "cycle of 2: pkg.a, pkg.b" in r.stdout
    bad = subprocess.run([sys.executable, str(REPO / "tools" / "import_graph.py"), "--root", str(root),
                          "--packages", "nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "nope" in bad.stderr
