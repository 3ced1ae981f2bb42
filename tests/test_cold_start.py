"""A fresh machine: the default body built into an empty cache, then a training step in the same process.

A developer's cached body hid a build that switched torch's grad mode off for the whole process, so every
later backward pass failed on a fresh machine. This runs the cold path in a subprocess (a clean interpreter,
like a user's first ``bmlicap.train``) with ``SIMLIDAR_CACHE_DIR`` pointing at an empty folder. Anny's own
cache (``ANNY_CACHE_DIR``, about 0.8 GB, 20-60 s to make) is kept: it is Anny's, not ours, and the grad-mode
leak lay in our build.
"""
import os
import subprocess
import sys
import textwrap

import pytest

COLD_SCRIPT = textwrap.dedent("""
    import torch
    from simlidar import default_body
    from simlidar.body import load_body

    assert not default_body.cache_path().exists(), "the cache folder was meant to be empty"
    before = torch.is_grad_enabled()
    load_body()  # builds from Anny and caches
    assert default_body.cache_path().exists(), "the build did not cache the body"
    assert torch.is_grad_enabled() == before, "building the body changed torch's grad mode"

    from bmlicap.baselines import build_model, make_config
    from bmlicap.losses import lidarcap_loss

    gen = torch.Generator().manual_seed(0)
    net = build_model(make_config("lidarcap", "small"))
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)
    B, T, N = 2, 4, 64
    batch = {"pose": 0.2 * torch.randn(B, T, 24, 3, generator=gen), "betas": torch.zeros(B, T, 10),
             "joints": torch.randn(B, T, 24, 3, generator=gen)}
    before_w = [p.detach().clone() for p in net.parameters()]
    loss, _ = lidarcap_loss(net(torch.randn(B, T, N, 3, generator=gen)), batch)
    loss.backward()
    opt.step()
    moved = sum(not torch.equal(a, p.detach()) for a, p in zip(before_w, net.parameters()))
    assert torch.isfinite(loss) and moved > 0, (float(loss), moved)
    print("cold start ok", float(loss), moved)
""")


@pytest.mark.slow
def test_cold_build_keeps_grad_mode_and_training_works(tmp_path):
    env = {**os.environ, "SIMLIDAR_CACHE_DIR": str(tmp_path / "empty-cache"), "OMP_NUM_THREADS": "1"}
    run = subprocess.run([sys.executable, "-c", COLD_SCRIPT], env=env, capture_output=True, text=True,
                         timeout=900)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-4000:]
    assert "cold start ok" in run.stdout
