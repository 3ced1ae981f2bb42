"""bmlicap.runconfig: the configuration a command line names, and who needs the trainer."""
import importlib.util
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from bmlicap import evaluate, runconfig, train
from bmlicap.runconfig import config_from_flags, preset


def test_flags_give_the_preset_with_the_overrides_laid_over():
    base = preset("bmlicap", "paper")
    want = replace(base, optim=replace(base.optim, lr=0.5, epochs=3), augment=None)
    assert config_from_flags("bmlicap", "paper", ["optim.lr=0.5", "augment=null"], 3) == want
    assert config_from_flags(None, None) == preset("lidarcap", "small")


def test_a_yaml_file_is_laid_over_its_model_and_size(tmp_path):
    f = tmp_path / "run.yaml"
    f.write_text("model: bmlicap\noptim:\n  lr: 0.1\n")
    base = preset("bmlicap", "small")
    assert config_from_flags(None, str(f)) == replace(base, optim=replace(base.optim, lr=0.1))
    assert config_from_flags("bmlicap", str(f), epochs=2).optim.epochs == 2
    with pytest.raises(ValueError, match="--model lidarcap but"):
        config_from_flags("lidarcap", str(f))


def test_old_paths_are_the_same_objects():
    assert train.TrainConfig is runconfig.TrainConfig and train.preset is runconfig.preset
    assert evaluate.load_model is runconfig.load_model


def test_evaluate_and_infer_do_not_import_the_trainer():
    code = ("import sys, bmlicap.evaluate, bmlicap.infer; "
            "sys.exit(1 if 'bmlicap.train' in sys.modules else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    # nor inside a function (infer loads its model in run()): nothing they reach imports it
    repo = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("import_graph", repo / "tools" / "import_graph.py")
    G = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(G)
    graph = G.import_graph(repo, ["bmlicap", "simlidar"])
    seen, todo = set(), ["bmlicap.evaluate", "bmlicap.infer"]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += list(graph.get(m, {}))
    assert "bmlicap.runconfig" in seen and "bmlicap.train" not in seen
