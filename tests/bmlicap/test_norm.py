"""Norm layers by name, and BatchNorm recalibration: eval mode then computes what train mode did."""
import pytest
import torch
import torch.nn as nn

from bmlicap.norm import norm2d, recalibrate_batchnorm
from bmlicap.pointnet2 import PointNet2Config, PointNet2Encoder


def test_norm2d_kinds():
    assert isinstance(norm2d("batch", 12), nn.BatchNorm2d)
    g = norm2d("group", 12)
    assert isinstance(g, nn.GroupNorm) and g.num_groups == 4  # the most groups <= 8 dividing 12
    assert norm2d("layer", 12).num_groups == 1
    with pytest.raises(ValueError, match="norm"):
        norm2d("instance", 12)
    with pytest.raises(ValueError, match="encoder.norm"):
        PointNet2Config(norm="weight")


def test_recalibration_makes_eval_match_train_mode_and_restores_the_net():
    g = torch.Generator().manual_seed(0)
    net = PointNet2Encoder(PointNet2Config().scaled(0.125))
    net.add_module("drop", nn.Dropout(0.5))  # registered, so recalibration must keep it in its mode
    x = 3.0 + 0.5 * torch.randn(64, 48, 3, generator=g)  # far from the zero-mean unit-variance start
    with torch.no_grad():
        net.train()
        train_out = net(x)
        net(x)  # one more step of the exponential average: still far from the batch's statistics
        net.eval()
        stale = net(x)
    assert (stale - train_out).abs().max() > 0.1
    rng = torch.get_rng_state()
    bn = [m for m in net.modules() if isinstance(m, nn.BatchNorm2d)]
    assert recalibrate_batchnorm(net, [x]) == len(bn) > 0
    assert torch.equal(torch.get_rng_state(), rng)  # nothing random ran
    assert not net.training and all(m.momentum == 0.1 for m in bn)
    with torch.no_grad():
        torch.testing.assert_close(net(x), train_out, atol=2e-3, rtol=1e-2)  # unbiased vs biased variance


def test_recalibration_without_batchnorm_does_nothing():
    net = PointNet2Encoder(PointNet2Config(norm="group").scaled(0.125)).train()
    assert recalibrate_batchnorm(net, iter(())) == 0 and net.training
