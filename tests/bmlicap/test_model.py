"""BMLiCap: the block-wise causal mask's property, documented shapes, the aggregator's resample
against bmlicap.bezier's, targets against the representations, every switch building and taking a
training step, and the losses' normalisation."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from bmlicap import bezier, representations
from bmlicap.ik import IKConfig
from bmlicap.losses import BMLiCapLossConfig, bmlicap_loss
from bmlicap.model import (TMT, BMLiCap, BMLiCapConfig, block_mask, level_ids, level_slices, make_config,
                           resample_level)
from bmlicap.pointnet2 import PointNet2Config, SAConfig

TINY_ENC = PointNet2Config(levels=(SAConfig(8, 0.4, 8, (8, 8)),), global_mlp=(16, 16))


def tiny_config(**kw) -> BMLiCapConfig:
    base = dict(encoder=TINY_ENC, frames=16, schedule=(4, 8, 16), width=16, layers=2, heads=2, ff=32, dropout=0.0,
                head_hidden=16, ik=IKConfig(feature_dim=16, channels=(8, 8), dropout=0.0))
    base.update(kw)
    return BMLiCapConfig(**base)


def _batch(B=2, T=16, N=24, seed=0):
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, T)[None, :, None, None]
    joints = 0.3 * torch.randn(B, 1, 24, 3, generator=g) + 0.2 * torch.sin(3 * t + torch.randn(B, 1, 24, 3, generator=g))
    return {"points": joints.repeat(1, 1, 1, 1)[:, :, torch.randint(0, 24, (N,), generator=g)]
            + 0.02 * torch.randn(B, T, N, 3, generator=g),
            "pose": 0.3 * torch.randn(B, T, 24, 3, generator=g), "betas": torch.zeros(B, T, 10), "joints": joints}


# ----------------------------------------------------------------------------- the mask

def test_mask_is_level_q_at_least_level_k():
    ids = level_ids(4, (2, 4))
    assert ids.tolist() == [0, 0, 0, 0, 1, 1, 2, 2, 2, 2]
    m = block_mask(ids)
    assert m[:4, :4].all() and not m[:4, 4:].any()  # point tokens see point tokens only
    assert m[4:6, :6].all() and not m[4:6, 6:].any()  # level 1 sees points and level 1
    assert m[6:].all()  # the finest level sees everything
    assert level_slices(4, (2, 4)) == [(0, 4), (4, 6), (6, 10)]


@pytest.mark.parametrize("schedule", [(4, 8, 16), (2, 4, 8, 16)])
def test_finer_levels_do_not_reach_coarser_ones_or_points(schedule):
    torch.manual_seed(0)
    T = 16
    tmt = TMT(T, schedule, D=16, layers=3, heads=2, ff=32, dropout=0.0).eval()
    sl = level_slices(T, schedule)
    x = torch.randn(2, sl[-1][1], 16)
    with torch.no_grad():
        y = tmt(x)
        for l in range(1, len(schedule)):  # perturb every level finer than l
            x2 = x.clone()
            x2[:, sl[l + 1][0]:] += torch.randn_like(x2[:, sl[l + 1][0]:])
            y2 = tmt(x2)
            torch.testing.assert_close(y2[:, :sl[l + 1][0]], y[:, :sl[l + 1][0]], atol=1e-6, rtol=0)
            assert (y2[:, sl[l + 1][0]:] - y[:, sl[l + 1][0]:]).abs().max() > 1e-2  # finer ones do change
        # and without the mask the coarse ones do change: the test can see a leak
        full = TMT(T, schedule, D=16, layers=3, heads=2, ff=32, dropout=0.0, masked=False).eval()
        full.load_state_dict(tmt.state_dict())
        x2 = x.clone()
        x2[:, sl[-1][0]:] += torch.randn_like(x2[:, sl[-1][0]:])  # (a constant would vanish in LayerNorm)
        assert (full(x2)[:, :T] - full(x)[:, :T]).abs().max() > 1e-3


def test_whole_model_point_and_coarse_outputs_ignore_finer_tokens():
    """Through the real model: zeroing the finest level's initial embeddings leaves the coarser levels'
    predictions unchanged."""
    torch.manual_seed(0)
    net = BMLiCap(tiny_config()).eval()
    b = _batch()
    with torch.no_grad():
        feats = net.encode(b["points"])
        x = net.tokens(feats)
        a = net.tmt(x)
        x[:, level_slices(16, (4, 8, 16))[3][0]:] = 0.0
        c = net.tmt(x)
    torch.testing.assert_close(a[:, :16 + 4 + 8], c[:, :16 + 4 + 8], atol=1e-6, rtol=0)


def test_sdpa_equals_the_written_out_attention():
    torch.manual_seed(0)
    tmt = TMT(8, (4, 8), D=16, layers=1, heads=2, ff=32, dropout=0.0).eval()
    blk = tmt.blocks[0]
    x = torch.randn(3, 20, 16)
    with torch.no_grad():
        A = blk.attention(x, tmt.mask_NN)  # (B, H, N, N)
        _, _, v = blk._qkv(x)
        y = (A @ v).transpose(1, 2).reshape(3, 20, 16)
        ref = x + blk.proj(y)
        ref = ref + blk.mlp(blk.ln2(ref))
        torch.testing.assert_close(blk(x, tmt.mask_NN), ref, atol=1e-5, rtol=0)
    assert (A[:, :, :8, 8:] == 0).all()  # points give nothing to motion keys
    torch.testing.assert_close(A.sum(-1), torch.ones(3, 2, 20))


# ----------------------------------------------------------------------------- shapes and pieces

def test_output_shapes_as_documented_and_short_windows():
    torch.manual_seed(0)
    cfg = tiny_config()
    net = BMLiCap(cfg).eval()
    b = _batch(B=2)
    with torch.no_grad():
        out = net(b["points"])
        short = net.decode(out.features[:, 5:12])
    assert out.features.shape == (2, 16, 16) and out.joints.shape == (2, 16, 24, 3)
    assert out.rot6d.shape == (2, 16, 24, 6) and out.rotmats.shape == (2, 16, 24, 3, 3) and out.pose.shape == (2, 16, 24, 3)
    assert [l.shape for l in out.levels] == [(2, M, 24, 9) for M in (4, 8, 16)]
    assert [l.shape for l in out.fused] == [(2, M, 24, 9) for M in (4, 8, 16)]
    torch.testing.assert_close(out.joints, out.fused[-1][..., :3])  # the finest fused anchors
    assert short.joints.shape == (2, 7, 24, 3) and short.rotmats.shape == (2, 7, 24, 3, 3)
    with pytest.raises(ValueError, match="spans 16"):
        net.decode(torch.zeros(1, 17, 16))
    with torch.no_grad():
        maps = net.attention_maps(b["points"])
    assert maps.shape == (2, 2, 2, 44, 44)


def test_aggregator_resample_matches_bezier_resample():
    rng = np.random.default_rng(0)
    lvl = rng.normal(size=(2, 4, 24, 9))
    got = resample_level(torch.from_numpy(lvl), 16, 8).numpy()
    chain = lvl.reshape(2, 4, 24, 3, 3).transpose(0, 2, 1, 3, 4)  # (B, K, M, 3, 3)
    ref = bezier.resample(chain, bezier.anchor_times(16, 8).astype(float), bezier.anchor_times(16, 4).astype(float))
    np.testing.assert_allclose(got, ref.transpose(0, 2, 1, 3, 4).reshape(2, 8, 24, 9), atol=1e-12)
    # a coarse level resampled to every frame traces the very same curve
    full = resample_level(torch.from_numpy(lvl), 16, 16).numpy()
    np.testing.assert_allclose(full[..., :3], bezier.decode(lvl, 16), atol=1e-12)
    # linear / DCT / B-spline: decode then encode again
    J = torch.from_numpy(rng.normal(size=(1, 16, 24, 3)))
    dct = representations.get("dct")
    p4 = dct.encode(J.permute(0, 2, 1, 3), 4).permute(0, 2, 1, 3)  # (1, 4, 24, 3)
    p8 = resample_level(p4, 16, 8, "dct")
    torch.testing.assert_close(p8[:, :4], p4)  # orthonormal DCT: the first coefficients stay, the rest are 0
    assert p8[:, 4:].abs().max() < 1e-12


@pytest.mark.parametrize("rep", ["bezier", "linear", "dct", "bspline"])
def test_targets_are_the_representations(rep):
    net = BMLiCap(tiny_config(representation=rep, schedule=(4, 16)))
    J = _batch()["joints"]
    got = net.targets(J)
    if rep == "bezier":
        ref = bezier.pack(J.double().numpy(), (4, 16))
    else:
        r = representations.get(rep)
        ref = [r.encode(J.double().numpy().swapaxes(1, 2), M).swapaxes(1, 2) for M in (4, 16)]
    for g, e in zip(got, ref):
        np.testing.assert_allclose(g.numpy(), e, atol=1e-5)
    # the finest level decodes to the joints themselves
    torch.testing.assert_close(net.level_joints(got[-1]), J, atol=1e-5, rtol=0)
    assert not BMLiCap(tiny_config(tad=False)).targets(J)[0].equal(BMLiCap(tiny_config()).targets(J)[0])


def test_paper_sizes():
    small, paper, p32 = make_config("small"), make_config("paper"), make_config("paper32")
    assert (paper.layers, paper.width, paper.heads) == (12, 512, 16) and paper.schedule == (4, 8, 16)
    assert p32.frames == 32 and p32.schedule == (8, 16, 32)
    assert small.encoder == make_config("small").encoder and small.layers < paper.layers
    with pytest.raises(ValueError, match="end at T=16"):
        tiny_config(schedule=(4, 8))
    with pytest.raises(ValueError, match="representation"):
        tiny_config(representation="fourier")


# ----------------------------------------------------------------------------- switches and losses

SWITCHES = ([{"schedule": s, "tad": t} for s in ((16,), (8, 16), (4, 8, 16), (2, 4, 8, 16)) for t in (True, False)]
            + [{"representation": r} for r in ("linear", "dct", "bspline")]
            + [{"block_mask": False}, {"aggregator": False}, {"schedule": (16,), "block_mask": False,
                                                              "aggregator": False},
               {"ik": IKConfig(feature_dim=0, channels=(8, 8), dropout=0.0)}])  # a joints-only IK


@pytest.mark.parametrize("kw", SWITCHES, ids=lambda kw: ",".join(f"{k}={v}" if k != "ik" else "ik-joints-only"
                                                                  for k, v in kw.items()))
def test_every_switch_builds_and_trains_a_step(kw, body):
    torch.manual_seed(0)
    net = BMLiCap(tiny_config(**kw)).train()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)
    b = _batch()
    out = net(b["points"])
    loss, terms = bmlicap_loss(out, b, net.targets(b["joints"]), BMLiCapLossConfig(), body=body)
    opt.zero_grad()
    loss.backward()
    before = [p.detach().clone() for p in net.heads.parameters()]
    opt.step()
    assert torch.isfinite(loss) and set(terms) == {"motion", "theta", "fk", "joints"}
    assert all(not a.equal(p) for a, p in zip(before, net.heads.parameters()))  # every level's head learns


def test_32_frame_schedule_trains_a_step(body):
    net = BMLiCap(tiny_config(frames=32, schedule=(8, 16, 32)))
    b = _batch(T=32)
    loss, _ = bmlicap_loss(net(b["points"]), b, net.targets(b["joints"]), body=body)
    loss.backward()
    assert torch.isfinite(loss)


def test_motion_loss_is_per_level_sum_over_control_points(body):
    """A worked example: levels off by a constant e in every number give L_M = sum_l K C e^2."""
    net = BMLiCap(tiny_config(schedule=(4, 8, 16)))
    b = _batch()
    tg = net.targets(b["joints"])
    with torch.no_grad():
        out = net(b["points"])
    e = 0.1
    fake = out._replace(levels=tuple(t + e for t in tg), fused=tuple(t + e for t in tg))
    _, terms = bmlicap_loss(fake, b, tg, BMLiCapLossConfig(fused=False), body=body)
    torch.testing.assert_close(terms["motion"], torch.tensor(3 * 24 * 9 * e * e))
    _, terms = bmlicap_loss(fake, b, tg, BMLiCapLossConfig(fused=True), body=body)
    torch.testing.assert_close(terms["motion"], torch.tensor(5 * 24 * 9 * e * e))
    fake = fake._replace(joints=b["joints"] + torch.tensor([e, 0, 0]))
    _, terms = bmlicap_loss(fake, b, tg, body=body)
    torch.testing.assert_close(terms["joints"], torch.tensor(e * e))
