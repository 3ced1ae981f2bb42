"""6-D rotations, the ST-GCN solver's shapes and graph, and forward kinematics against the body."""
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from bmlicap import ik
from bmlicap import rotation6d as r6
from simlidar import rotations as srot
from simlidar.skeleton import PARENTS


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(3)


def _random_rotmats(n, seed=0):
    return torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix()).float()


def test_6d_matrix_round_trip():
    R = _random_rotmats(50)
    torch.testing.assert_close(r6.rot6d_to_matrix(r6.matrix_to_rot6d(R)), R, atol=1e-6, rtol=0)


def test_6d_decodes_any_input_to_a_rotation(gen):
    R = r6.rot6d_to_matrix(torch.randn(4, 7, 6, generator=gen))
    eye = torch.eye(3).expand_as(R)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye, atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(4, 7), atol=1e-5, rtol=0)


def test_6d_keeps_the_first_column_direction(gen):
    x = torch.randn(10, 6, generator=gen)
    R = r6.rot6d_to_matrix(x)
    torch.testing.assert_close(R[..., :, 0], x[:, :3] / x[:, :3].norm(dim=-1, keepdim=True))


def test_axis_angle_matches_scipy_and_simlidar():
    rv = Rotation.random(40, random_state=1).as_rotvec()
    rv[0] = 0.0
    rv[1] = [1e-7, 0, 0]
    rv[2] = [np.pi - 1e-4, 0, 0]  # near the half turn
    t = torch.from_numpy(rv)
    M = r6.axis_angle_to_matrix(t)
    np.testing.assert_allclose(M.numpy(), Rotation.from_rotvec(rv).as_matrix(), atol=1e-10)
    np.testing.assert_allclose(M.numpy(), srot.axis_angle_to_matrix(rv), atol=1e-9)
    back = r6.matrix_to_axis_angle(M).numpy()
    np.testing.assert_allclose(back, rv, atol=1e-7)


def test_axis_angle_gradient_is_finite_at_zero():
    aa = torch.zeros(3, 3, requires_grad=True)
    r6.axis_angle_to_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()
    R = torch.eye(3).repeat(2, 1, 1).requires_grad_(True)
    r6.matrix_to_axis_angle(R).sum().backward()
    assert torch.isfinite(R.grad).all()


def test_partitions_follow_the_smpl_tree():
    A = ik.smpl_partitions()
    assert A.shape == (3, 24, 24)
    np.testing.assert_allclose(A.sum((0, 1)), 1.0, atol=1e-6)  # each output averages its neighbours
    for child, parent in enumerate(PARENTS):
        if parent >= 0:
            assert A[1, child, parent] > 0 and A[2, parent, child] > 0
    assert np.count_nonzero(A[1]) == 23 and np.count_nonzero(A[2]) == 23


def test_ik_output_shapes_and_gradients(gen):
    cfg = ik.IKConfig(feature_dim=16, channels=(32, 16, 8))
    net = ik.STGCNIK(cfg)
    joints = torch.randn(2, 5, 24, 3, generator=gen)
    feats = torch.randn(2, 5, 16, generator=gen)
    out = net(joints, feats)
    assert out.rot6d.shape == (2, 5, 24, 6)
    assert out.rotmats.shape == (2, 5, 24, 3, 3)
    assert out.pose.shape == (2, 5, 24, 3)
    torch.testing.assert_close(r6.axis_angle_to_matrix(out.pose), out.rotmats, atol=1e-5, rtol=0)
    out.rotmats.sum().backward()
    assert all(p.grad is not None for p in net.parameters() if p.requires_grad)


def test_ik_default_has_lidarcap_sizes_and_rejects_bad_input():
    net = ik.STGCNIK()
    assert net.cfg.channels == (256, 128, 64) and net.cfg.temporal_kernel == 5 and net.cfg.feature_dim == 1024
    with pytest.raises(ValueError, match="features has shape"):
        net(torch.zeros(1, 4, 24, 3))
    with pytest.raises(ValueError, match="joints has shape"):
        net(torch.zeros(1, 4, 23, 3), torch.zeros(1, 4, 1024))
    for bad, match in (({"temporal_kernel": 4}, "temporal_kernel"), ({"joint_input": "uvw"}, "joint_input"),
                       ({"feature_fusion": "early"}, "feature_fusion"), ({"norm": "instance"}, "norm"),
                       ({"joint_scale": 0.0}, "joint_scale"), ({"joint_dim": 4}, "joint_dim")):
        with pytest.raises(ValueError, match=match):
            ik.IKConfig(**bad)


def test_lidarcap_ik_keeps_the_published_input_and_its_checkpoint_keys():
    cfg = ik.LIDARCAP_IK
    assert (cfg.joint_input, cfg.joint_embedding, cfg.feature_proj, cfg.norm) == ("xyz", 0, 0, "batch")
    net = ik.STGCNIK(cfg)
    # LiDARCap's node input: 3 xyz + the whole feature, batch-normalised per (joint, channel)
    assert net.data_bn.num_features == 24 * (3 + 1024) and net.blocks[0].gcn.in_channels == 3 + 1024
    assert not any(k.startswith(("embedding", "feat_proj", "late")) for k in net.state_dict())


@pytest.mark.parametrize("fusion", ["input", "late"])
def test_fixed_ik_node_input(fusion, gen):
    cfg = ik.IKConfig(feature_dim=16, channels=(32, 16, 8), feature_proj=4, joint_embedding=5, feature_fusion=fusion)
    net = ik.STGCNIK(cfg).eval()
    # 6 relative channels + 5 embedding (+ 4 projected feature channels at the input)
    assert net.blocks[0].gcn.in_channels == 6 + 5 + (4 if fusion == "input" else 0)
    assert net.data_bn is None
    joints = torch.randn(2, 3, 24, 3, generator=gen)
    feats = torch.randn(2, 3, 16, generator=gen)
    out = net(joints, feats)
    # positions enter only relative to the root and to the parent: a shift of the whole body is invisible
    torch.testing.assert_close(net(joints + torch.tensor([1.0, -2.0, 0.5]), feats).rot6d, out.rot6d, atol=1e-5, rtol=0)
    # the features still matter
    assert (net(joints, feats.flip(0)).rot6d - out.rot6d).abs().max() > 1e-4
    out.rot6d.sum().backward()
    assert all(p.grad is not None for p in net.parameters() if p.requires_grad)


def test_ik_without_features(gen):
    net = ik.STGCNIK(ik.IKConfig(feature_dim=0, channels=(16, 8, 8)))
    assert net(torch.randn(1, 4, 24, 3, generator=gen)).rot6d.shape == (1, 4, 24, 6)


@pytest.mark.parametrize("norm", ["group", "layer"])
def test_sample_norms_give_train_and_eval_mode_the_same_function(norm, gen):
    cfg = ik.IKConfig(feature_dim=8, channels=(16, 16, 8), dropout=0.0, norm=norm)
    net = ik.STGCNIK(cfg)
    joints, feats = torch.randn(3, 5, 24, 3, generator=gen), torch.randn(3, 5, 8, generator=gen)
    with torch.no_grad():
        train_out = net.train()(joints, feats).rot6d
        eval_out = net.eval()(joints, feats).rot6d
        one = net(joints[:1], feats[:1]).rot6d  # a window alone is scored as inside a batch
    torch.testing.assert_close(train_out, eval_out, atol=1e-5, rtol=0)
    torch.testing.assert_close(one, eval_out[:1], atol=1e-5, rtol=0)
    bn = ik.STGCNIK(replace(cfg, norm="batch"))
    with torch.no_grad():
        assert (bn.train()(joints, feats).rot6d - bn.eval()(joints, feats).rot6d).abs().max() > 1e-3


def test_fk_of_rotations_equals_body_forward(body, gen):
    pose = 0.4 * torch.randn(2, 3, 24, 3, generator=gen)
    betas = torch.randn(2, 3, 10, generator=gen)
    trans = torch.randn(2, 3, 3, generator=gen)
    joints, verts = ik.forward_kinematics(r6.axis_angle_to_matrix(pose), betas, trans, body, vertices=True)
    v_ref, j_ref = body.forward(pose.reshape(-1, 24, 3), betas.reshape(-1, 10), trans.reshape(-1, 3))
    assert joints.shape == (2, 3, 24, 3) and verts.shape == (2, 3, body.num_vertices, 3)
    torch.testing.assert_close(joints.reshape(-1, 24, 3), j_ref, atol=1e-5, rtol=0)
    torch.testing.assert_close(verts.reshape(-1, body.num_vertices, 3), v_ref, atol=1e-5, rtol=0)


def test_fk_of_ik_rotations_is_differentiable_and_matches_the_body(body, gen):
    net = ik.STGCNIK(ik.IKConfig(feature_dim=0, channels=(16, 8, 8))).eval()
    out = net(torch.randn(1, 4, 24, 3, generator=gen))
    joints = ik.forward_kinematics(out.rotmats, body=body)
    _, j_ref = body.forward(out.pose.detach().reshape(-1, 24, 3))
    torch.testing.assert_close(joints.detach().reshape(-1, 24, 3), j_ref, atol=1e-5, rtol=0)
    joints.sum().backward()
    assert net.head.weight.grad is not None and torch.isfinite(net.head.weight.grad).all()
