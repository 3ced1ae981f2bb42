"""LiDARCap's training losses (REFERENCE.md section 3): three mean squared errors, equal weights.

- ``rot``: predicted rotation matrices against the ground truth's (SMPL pose through
  ``axis_angle_to_matrix``), every joint, global orientation included.
- ``fk``: SMPL joints from the predicted rotations (``bmlicap.ik.forward_kinematics``, ground
  truth betas, no translation) against the joints of the ground-truth rotations through the same
  body. Both sides go through one body, so the term is zero on ground truth whichever body model
  made the data; with no translation both roots sit at the rest pelvis, so it scores pose only.
- ``joints``: the temporal model's regressed joints against the window's ground-truth joints
  (metres, the window-centred frame of the points).

Every term is a mean over all elements (squared metres for the joint terms).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from bmlicap.ik import forward_kinematics
from bmlicap.rotation6d import axis_angle_to_matrix

__all__ = ["LossConfig", "lidarcap_loss"]


@dataclass(frozen=True)
class LossConfig:
    """Weights of the three terms (LiDARCap: all 1)."""
    rot: float = 1.0
    fk: float = 1.0
    joints: float = 1.0


def lidarcap_loss(out, batch: dict, cfg: LossConfig = LossConfig(), body=None
                  ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The weighted sum and its terms.

    Parameters
    ----------
    out : a ``bmlicap.baselines.LiDARCapOutput`` (rotmats (B, T, 24, 3, 3), joints (B, T, 24, 3))
    batch : ``bmlicap.data.collate`` output: pose (B, T, 24, 3) axis-angle, betas (B, T, 10),
        joints (B, T, 24, 3) metres; on the device of ``out``
    cfg : the weights
    body : the ``simlidar.body.Body`` for forward kinematics (None: the default body)

    Returns
    -------
    total : () float; terms : {"rot", "fk", "joints"} -> () float (unweighted, detached)
    """
    R = out.rotmats.float()
    if R.shape[:-2] != batch["pose"].shape[:-1]:
        raise ValueError(f"rotmats has shape {tuple(R.shape)}, expected {tuple(batch['pose'].shape[:-1])} + (3, 3)")
    gt_R = axis_angle_to_matrix(batch["pose"].float())  # (B, T, 24, 3, 3)
    betas = batch["betas"].float()
    rot = F.mse_loss(R, gt_R)
    with torch.no_grad():
        gt_fk = forward_kinematics(gt_R, betas, body=body)  # (B, T, 24, 3)
    fk = F.mse_loss(forward_kinematics(R, betas, body=body), gt_fk)
    joints = F.mse_loss(out.joints.float(), batch["joints"].float())
    total = cfg.rot * rot + cfg.fk * fk + cfg.joints * joints
    return total, {"rot": rot.detach(), "fk": fk.detach(), "joints": joints.detach()}
