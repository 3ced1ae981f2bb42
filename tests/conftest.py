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


@pytest.fixture(autouse=True)
def _global_state_unchanged():
    """Fail any test after which torch's grad mode, thread count or default dtype, or numpy's print
    options, differ: a leak of these once broke every later backward pass on a fresh machine."""
    import torch
    before = (torch.is_grad_enabled(), torch.get_num_threads(), torch.get_default_dtype(), np.get_printoptions())
    yield
    after = (torch.is_grad_enabled(), torch.get_num_threads(), torch.get_default_dtype(), np.get_printoptions())
    names = ("grad mode", "torch threads", "default dtype", "numpy print options")
    changed = [f"{n}: {a!r} -> {b!r}" for n, a, b in zip(names, before, after) if a != b]
    assert not changed, "the test left global state changed: " + "; ".join(changed)
