"""LiDARCap's losses: zero on ground truth, each term sees its own error."""
import pytest
import torch

from bmlicap.baselines import LiDARCapOutput
from bmlicap.losses import LossConfig, lidarcap_loss
from bmlicap.rotation6d import axis_angle_to_matrix, matrix_to_rot6d


def _batch(seed=0, B=2, T=3):
    g = torch.Generator().manual_seed(seed)
    return {"pose": 0.4 * torch.randn(B, T, 24, 3, generator=g), "betas": torch.randn(B, T, 10, generator=g),
            "joints": torch.randn(B, T, 24, 3, generator=g)}


def _output(pose, joints):
    R = axis_angle_to_matrix(pose)
    return LiDARCapOutput(torch.zeros(*pose.shape[:2], 8), joints, matrix_to_rot6d(R), R, pose)


def test_zero_on_ground_truth(body):
    b = _batch()
    total, terms = lidarcap_loss(_output(b["pose"], b["joints"]), b, body=body)
    assert float(total) < 1e-10 and set(terms) == {"rot", "fk", "joints"}


def test_each_term_reacts_to_its_error(body):
    b = _batch()
    pose = b["pose"].clone()
    pose[:, :, 18] += 0.5  # bend an elbow: rotations and FK joints change, regressed joints do not
    _, t = lidarcap_loss(_output(pose, b["joints"]), b, body=body)
    assert t["rot"] > 0 and t["fk"] > 0 and t["joints"] == 0
    # shifted regressed joints: only the joints term sees it (0.1 m on every coordinate)
    _, t = lidarcap_loss(_output(b["pose"], b["joints"] + 0.1), b, body=body)
    assert t["rot"] < 1e-12 and t["fk"] < 1e-12 and t["joints"] == pytest.approx(0.01, rel=1e-5)


def test_weights_and_bad_shapes(body):
    b = _batch()
    out = _output(b["pose"] + 0.1, b["joints"] + 0.1)
    total, t = lidarcap_loss(out, b, LossConfig(rot=2.0, fk=0.0, joints=3.0), body=body)
    torch.testing.assert_close(total, 2 * t["rot"] + 3 * t["joints"])
    with pytest.raises(ValueError, match="rotmats"):
        lidarcap_loss(_output(b["pose"][:, :2], b["joints"][:, :2]), b, body=body)
