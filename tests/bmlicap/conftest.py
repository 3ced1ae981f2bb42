"""Fixtures shared by the training-ground tests: a tiny simlidar file and the uninterrupted
two-epoch LiDARCap run that resume and fault tests compare against (a module may define its own)."""
import pytest

from bmlicap import train
from tiny_data import TINY, write_tiny_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("data") / "tiny.h5")


@pytest.fixture(scope="module")
def straight(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "straight"
    assert train.main(["--data", str(tiny), "--out", str(out), "--epochs", "2", "--quiet", "--seed", "3"] + TINY) == 0
    return out
