"""Shared fixtures. The default body is built once per machine and cached, so tests stay fast."""
import numpy as np
import pytest


@pytest.fixture(scope="session")
def body():
    from simlidar.body import load_body
    return load_body()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
