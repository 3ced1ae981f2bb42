"""LiDARCap and its transformer variant: documented shapes, configurations, gradients, overfitting."""
from dataclasses import replace

import pytest
import torch

from bmlicap.baselines import LiDARCap, LiDARCapConfig, make_config, with_encoder
from bmlicap.ik import IKConfig
from bmlicap.losses import lidarcap_loss
from bmlicap.pointnet2 import PointNet2Config

MODELS = ["lidarcap", "lidarcap-transformer"]


def _batch(B=2, T=4, N=48, seed=0):
    g = torch.Generator().manual_seed(seed)
    joints = 0.4 * torch.randn(B, T, 24, 3, generator=g)
    return {"points": joints.repeat_interleave(2, 2)[:, :, :N] + 0.02 * torch.randn(B, T, N, 3, generator=g),
            "pose": 0.3 * torch.randn(B, T, 24, 3, generator=g), "betas": 0.5 * torch.randn(B, T, 10, generator=g),
            "joints": joints}


@pytest.mark.parametrize("model", MODELS)
def test_output_shapes_as_documented(model):
    torch.manual_seed(0)
    cfg = make_config(model, "small")
    net = LiDARCap(cfg).eval()
    b = _batch(B=2, T=5)
    with torch.no_grad():
        out = net(b["points"])
    D = cfg.encoder.out_features
    assert out.features.shape == (2, 5, D) and out.joints.shape == (2, 5, 24, 3)
    assert out.rot6d.shape == (2, 5, 24, 6) and out.rotmats.shape == (2, 5, 24, 3, 3) and out.pose.shape == (2, 5, 24, 3)
    eye = torch.eye(3).expand_as(out.rotmats)
    torch.testing.assert_close(out.rotmats @ out.rotmats.transpose(-1, -2), eye, atol=1e-4, rtol=0)
    # encode / decode split gives the same result (the streaming path)
    with torch.no_grad():
        again = net.decode(net.encode(b["points"]))
    torch.testing.assert_close(again.rotmats, out.rotmats)


def test_paper_configuration_sizes():
    cfg = make_config("lidarcap", "paper")
    assert cfg.encoder == PointNet2Config() and cfg.encoder.out_features == 1024
    assert (cfg.hidden, cfg.gru_hidden, cfg.gru_layers) == (1024, 1024, 2)
    assert cfg.ik.channels == (256, 128, 64) and cfg.ik.temporal_kernel == 5 and cfg.ik.dropout == 0.5
    net = LiDARCap(cfg)
    assert net.gru.bidirectional and net.joint_head.in_features == 2048 and net.joint_head.out_features == 72
    tf = make_config("lidarcap-transformer", "paper")
    assert tf.temporal == "transformer" and tf.encoder == cfg.encoder and tf.ik == cfg.ik
    small = make_config("lidarcap", "small")
    assert small.encoder.out_features == 256 and small.encoder.levels[0].mlp == (16, 16, 32)


def test_bad_configurations_are_refused():
    with pytest.raises(ValueError, match="feature_dim"):
        LiDARCapConfig(ik=IKConfig(feature_dim=16))
    with pytest.raises(ValueError, match="temporal"):
        LiDARCapConfig(temporal="lstm")
    with pytest.raises(ValueError, match="model"):
        make_config("bmlicap", "small")
    enc = PointNet2Config().scaled(0.125)
    assert with_encoder(make_config(), enc).ik.feature_dim == 128
    net = LiDARCap(replace(make_config("lidarcap-transformer"), max_frames=4))
    with pytest.raises(ValueError, match="max_frames"):
        net(torch.zeros(1, 5, 32, 3))
    with pytest.raises(ValueError, match="points"):
        net(torch.zeros(1, 32, 3))


@pytest.mark.parametrize("model", MODELS)
def test_gradients_reach_the_encoder_and_a_tiny_batch_overfits(model, body):
    torch.manual_seed(0)
    net = LiDARCap(make_config(model, "small"))
    b = _batch(B=2, T=4, N=48)
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    losses = []
    # the batch is random (its joints do not pose its rotations), so only memorising fits it; the IK
    # reads the frame features through a narrow projection, so that takes some 20 steps
    for step in range(20):
        loss, terms = lidarcap_loss(net(b["points"]), b, body=body)
        opt.zero_grad()
        loss.backward()
        if step == 0:
            first_conv = net.encoder.levels[0].mlp[0].weight
            assert first_conv.grad is not None and first_conv.grad.abs().sum() > 0
            assert all(p.grad is not None for n, p in net.named_parameters() if p.requires_grad), "a parameter got no gradient"
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.6 * losses[0], losses


def test_joints_only_and_lidarcap_ik_configure():
    small = make_config("lidarcap", "small")
    net = LiDARCap(replace(small, ik=replace(small.ik, feature_dim=0))).eval()
    with torch.no_grad():
        assert net(_batch(B=1, T=3)["points"]).rot6d.shape == (1, 3, 24, 6)
    parity = replace(small, ik=small.ik.lidarcap())
    assert parity.ik.joint_input == "xyz" and parity.ik.channels == small.ik.channels
    assert with_encoder(replace(small, ik=replace(small.ik, feature_dim=0)), PointNet2Config().scaled(0.125)).ik.feature_dim == 0
