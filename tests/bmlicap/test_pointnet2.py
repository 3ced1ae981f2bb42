"""PointNet++ ops against their loop twins, and the encoder's documented shapes."""
import pytest
import torch

from bmlicap import pointnet2 as pn


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(7)


def test_fps_matches_its_naive_twin(gen):
    xyz = torch.rand(3, 60, 3, generator=gen)
    start = torch.tensor([0, 5, 59])
    fast = pn.farthest_point_sample(xyz, 12, start)
    assert torch.equal(fast, pn.farthest_point_sample_naive(xyz, 12, start))
    assert torch.equal(fast[:, 0], start)


def test_fps_really_picks_the_farthest_points(gen):
    xyz = torch.rand(2, 40, 3, generator=gen)
    idx = pn.farthest_point_sample(xyz, 8)
    for b in range(2):
        for i in range(1, 8):
            chosen = xyz[b, idx[b, :i]]  # (i, 3)
            d = torch.cdist(xyz[b], chosen).min(1).values  # distance of every point to the set
            assert d[idx[b, i]] == pytest.approx(float(d.max()), abs=1e-6)
    assert all(len(set(r.tolist())) == 8 for r in idx)  # no repeats


def test_fps_picks_the_corners_of_a_square_first():
    corners = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=torch.float32)
    inner = torch.rand(20, 3, generator=torch.Generator().manual_seed(1)) * 0.5 + 0.25
    inner[:, 2] = 0
    xyz = torch.cat((corners, inner))[None]
    assert set(pn.farthest_point_sample(xyz, 4)[0].tolist()) == {0, 1, 2, 3}


def test_ball_query_matches_brute_force(gen):
    xyz = torch.rand(2, 80, 3, generator=gen)
    centres = torch.rand(2, 10, 3, generator=gen)
    centres[0, 0] = 5.0  # far from everything: no neighbour
    fast = pn.ball_query(xyz, centres, 0.3, 6)
    slow = pn.ball_query_naive(xyz, centres, 0.3, 6)
    assert torch.equal(fast.idx, slow.idx) and torch.equal(fast.count, slow.count)
    assert fast.count[0, 0] == 0


def test_ball_query_returns_only_neighbours_within_the_radius(gen):
    xyz = torch.rand(2, 100, 3, generator=gen)
    centres = xyz[:, :15]
    r = 0.25
    q = pn.ball_query(xyz, centres, r, 8)
    d = torch.linalg.norm(pn.gather_points(xyz, q.idx) - centres[:, :, None], dim=-1)
    assert bool((d < r).all())  # every slot, padding included, is a real neighbour
    # the count is the true number of neighbours, capped at nsample
    true = (((centres[:, :, None] - xyz[:, None]) ** 2).sum(-1) < r * r).sum(-1).clamp_max(8)
    assert torch.equal(q.count, true)
    for b in range(2):
        for s in range(15):
            k = int(q.count[b, s])
            assert len(set(q.idx[b, s, :k].tolist())) == k  # distinct before the padding


def test_ball_query_nsample_above_n_pads(gen):
    xyz = torch.rand(1, 5, 3, generator=gen)
    q = pn.ball_query(xyz, xyz, 10.0, 8)
    assert q.idx.shape == (1, 5, 8) and torch.equal(q.idx[0, 0, :5], torch.arange(5))
    assert bool((q.idx[0, :, 5:] == 0).all())


def test_encoder_shapes_lidarcap_and_scaled(gen):
    cfg = pn.PointNet2Config()
    assert cfg.out_features == 1024 and cfg.levels[0].npoint == 256 and cfg.levels[1].radius == 0.4
    small = cfg.scaled(0.125)
    small = pn.PointNet2Config(levels=tuple(pn.SAConfig(16, l.radius, 8, l.mlp) for l in small.levels),
                               global_mlp=small.global_mlp)
    enc = pn.PointNet2Encoder(small).eval()
    x = torch.rand(2, 3, 64, 3, generator=gen)
    out = enc(x)
    assert out.shape == (2, 3, small.out_features)
    assert enc(x[:, 1]).shape == (2, small.out_features)
    torch.testing.assert_close(enc(x[:, 1]), out[:, 1])  # frames are encoded independently
    out.sum().backward()


def test_encoder_extra_features_and_bad_input(gen):
    cfg = pn.PointNet2Config(levels=(pn.SAConfig(8, 0.3, 4, (8,)),), global_mlp=(16,), in_features=2)
    enc = pn.PointNet2Encoder(cfg)
    assert enc(torch.rand(2, 32, 5, generator=gen)).shape == (2, 16)
    with pytest.raises(ValueError, match="points has shape"):
        enc(torch.rand(2, 32, 3))
    with pytest.raises(ValueError, match="npoint"):
        pn.farthest_point_sample(torch.rand(1, 4, 3), 5)
    with pytest.raises(ValueError, match="radius"):
        pn.ball_query(torch.rand(1, 4, 3), torch.rand(1, 2, 3), 0.0, 2)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_ops_on_cuda_match_cpu(gen):
    xyz = torch.rand(2, 200, 3, generator=gen)
    idx = pn.farthest_point_sample(xyz, 32)
    assert torch.equal(pn.farthest_point_sample(xyz.cuda(), 32).cpu(), idx)
    q = pn.ball_query(xyz, xyz[:, :32], 0.2, 16)
    qc = pn.ball_query(xyz.cuda(), xyz[:, :32].cuda(), 0.2, 16)
    assert torch.equal(qc.idx.cpu(), q.idx) and torch.equal(qc.count.cpu(), q.count)
    enc = pn.PointNet2Encoder().eval()
    with torch.no_grad():
        torch.testing.assert_close(enc.cuda()(xyz.cuda()).cpu(), enc.cpu()(xyz), atol=1e-4, rtol=1e-4)


def test_fps_numpy_and_torch_routes_pick_the_same_points(gen):
    """The CPU route (numpy) and the accelerator route (torch) share their arithmetic; run both on
    the CPU, with duplicated points so that ties occur, from given starts."""
    for B, N, S in ((3, 50, 20), (8, 200, 64), (1, 7, 7)):
        xyz = torch.randn(B, N, 3, generator=gen)
        xyz[:, N // 2:] = xyz[:, : N - N // 2].clone()  # points repeated: equal distances, ties
        start = torch.randint(0, N, (B,), generator=gen)
        a = pn._fps_numpy(xyz.numpy(), S, start.numpy())
        b = pn._fps_torch(xyz, S, start)
        assert (torch.from_numpy(a) == b).all()
        assert (pn.farthest_point_sample(xyz, S, start) == b).all()


@pytest.mark.parametrize("norm", ["batch", "group", "layer"])
def test_channels_last_shared_mlp_is_the_module_stack(gen, norm):
    """apply_shared_mlp against running the Sequential itself on NCHW input: outputs, the input's
    and the weights' gradients, and BatchNorm's running statistics, in train then eval mode (where
    a BatchNorm is folded into the product)."""
    import copy

    torch.manual_seed(0)
    fast = pn._shared_mlp((5, 16, 8), norm)
    slow = copy.deepcopy(fast)
    for mode in ("train", "eval"):
        fast.train(mode == "train"), slow.train(mode == "train")
        x = torch.randn(2, 6, 4, 5, generator=gen, requires_grad=True)
        xs = x.detach().clone().requires_grad_(True)
        got = pn.apply_shared_mlp(fast, x)
        want = slow(xs.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)
        assert got.shape == (2, 6, 4, 8)
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
        w = torch.randn(got.shape, generator=gen)
        (got * w).sum().backward(), (want * w).sum().backward()
        torch.testing.assert_close(x.grad, xs.grad, rtol=1e-4, atol=1e-5)
        for p, q in zip(fast.parameters(), slow.parameters()):
            torch.testing.assert_close(p.grad, q.grad, rtol=1e-4, atol=1e-5)
        for a, b in zip(fast.buffers(), slow.buffers()):
            torch.testing.assert_close(a, b)
