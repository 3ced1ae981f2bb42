"""studies/benchmark.py end to end in its tiny mode on premade files: runs, skipping what is done,
the tables, and bad input in one line."""
import csv
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
from tiny_data import write_tiny_dataset

from studies import benchmark


def test_plan_covers_the_tables_and_select_picks_subsets():
    runs = benchmark.plan(benchmark.PROFILES["quick"])
    names = [r.name for r in runs]
    assert len(names) == len(set(names))
    for m in ("lidarcap", "base", "bmlicap"):
        assert {f"main/{m}/s0", f"main/{m}/s1"} <= set(names)
    assert "main/bmlicap-pretrained/s0" in names
    assert {"t2/linear", "t2/dct", "t2/bspline"} <= set(names)
    assert {r.name for r in runs if r.table == "t3"} == {"t3/16-tad", "t3/8-16-tad", "t3/8-16-notad", "t3/4-8-16-notad",
                                                         "t3/2-4-8-16-tad", "t3/2-4-8-16-notad"}
    assert len([r for r in runs if r.table == "t4"]) == 4
    assert [r.name for r in benchmark.select(runs, "t2,main/base/s1")] == ["main/base/s1", "t2/linear", "t2/dct",
                                                                           "t2/bspline"]
    with pytest.raises(ValueError, match="no run 't9'"):
        benchmark.select(runs, "t9")


def _cli(*args):
    return subprocess.run([sys.executable, str(ROOT / "studies" / "benchmark.py"), *args], capture_output=True,
                          text=True, timeout=600, cwd=str(ROOT))


@pytest.mark.slow  # two tiny training runs through subprocesses (about a minute on 2 free cores)
def test_tiny_mode_end_to_end(tmp_path):
    work, out = tmp_path / "work", tmp_path / "out"
    for i, split in enumerate(benchmark.SPLITS):
        for j, scene in enumerate(benchmark.SCENES):
            path = benchmark.data_path(work, split, scene)
            path.parent.mkdir(parents=True)
            write_tiny_dataset(path, sequences=2, frames=12, seed=10 * i + j)
    runs = "main/bmlicap/s0,t4/ms"
    args = ("--mode", "tiny", "--work", str(work), "--out", str(out), "--runs", runs)
    r = _cli(*args, "--jobs", "2")  # the two runs at once, each its own child process
    assert r.returncode == 0, r.stderr + r.stdout
    assert "2 runs, 2 at a time" in r.stdout
    md = (out / "results.md").read_text()
    assert "## Main comparison" in md and "| bmlicap | 1 |" in md and "| trivial | 1 |" in md
    assert "| ms + ml + bm + mma (main) |" in md and "| Base (none) |" not in md  # base was not run
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert {x["run"] for x in rows} == {"main/bmlicap/s0", "t4/ms"}
    assert {x["method"] for x in rows} == {"bmlicap", "bmlicap (regressed joints)", "trivial (mean pose at centroid)"}
    assert (out / "errors.png").read_bytes()[:4] == b"\x89PNG" and (out / "config.json").is_file()
    assert (out / "curves.png").read_bytes()[:4] == b"\x89PNG"
    steps, val = benchmark.read_curve(work / "runs" / "main" / "bmlicap" / "s0" / "log.csv")
    assert len(steps) == len(val) == 1 and steps[0] > 0 and val[0] > 0
    assert (work / "runs" / "main" / "bmlicap" / "s0" / "config.json").is_file()
    again = _cli(*args)
    assert again.returncode == 0 and again.stdout.count("skipped (done)") == 2
    # a larger budget is a separate set of runs beside the same data: nothing of it is done yet
    listed = _cli("--mode", "tiny", "--work", str(work), "--runs", runs, "--list")
    longer = _cli("--mode", "tiny", "--work", str(work), "--runs", runs, "--list", "--epochs", "3")
    assert listed.stdout.count("done ") == 2 and longer.stdout.count("todo ") == 2, listed.stdout + longer.stdout
    for flag in ("--jobs", "--epochs"):
        bad = _cli("--mode", "tiny", "--work", str(work), flag, "0")
        assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and flag in bad.stderr
    bad = _cli("--mode", "tiny", "--work", str(work), "--runs", "nope")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "nope" in bad.stderr
