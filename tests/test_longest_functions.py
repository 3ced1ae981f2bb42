"""tools/longest_functions.py: function lengths read from the source, a worked example."""
import importlib.util
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("longest_functions", REPO / "tools" / "longest_functions.py")
LF = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(LF)


def _tree(root: Path) -> Path:
    pkg = root / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    # f: lines 1-5 (5); C.m: lines 8-10 (3); f.inner: lines 2-3 (2)
    (pkg / "a.py").write_text("def f():\n    def inner():\n        pass\n    x = 1\n    return x\n\n"
                              "class C:\n    def m(self):\n        y = 2\n        return y\n")
    return root


def test_worked_example(tmp_path):
    rows = LF.longest(_tree(tmp_path), ["pkg"], 10)
    assert rows == [(5, "pkg.a:f", 1), (3, "pkg.a:C.m", 8), (2, "pkg.a:f.inner", 2)]
    assert LF.longest(tmp_path, ["pkg"], 1) == [(5, "pkg.a:f", 1)]


def test_command_line(tmp_path):
    r = subprocess.run([sys.executable, str(REPO / "tools" / "longest_functions.py"), "--root", str(_tree(tmp_path)),
                        "--packages", "pkg", "-n", "2"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.split("\n")[:2] == ["    5  pkg.a:f  (line 1)", "    3  pkg.a:C.m  (line 8)"]
    r = subprocess.run([sys.executable, str(REPO / "tools" / "longest_functions.py"), "--root", str(tmp_path),
                        "--packages", "nope"], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "nope" in r.stderr
