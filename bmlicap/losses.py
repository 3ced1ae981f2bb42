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

:func:`bmlicap_loss` is BMLiCap's (paper section 3.2), in the paper's normalisation:

- ``motion`` L_M: per level, the squared Frobenius norm of the predicted level minus its target
  (``BMLiCap.targets``) over (M_l, 24, C), divided by M_l, summed over levels; with ``fused``
  the aggregator's fused levels 2..L are held to the same targets too (the paper leaves the
  aggregator's supervision unstated: without it the fused chain would learn only through the IK).
- ``theta`` L_theta: squared Frobenius norm of predicted minus ground-truth rotation matrices
  (the continuous stand-in for the pose parameters, as LiDARCap's term), mean over joints and
  frames (1 / KT).
- ``fk`` L_FK: squared distance of the forward-kinematics joints of the predicted and of the
  ground-truth rotations (as ``fk`` above), mean over joints and frames.
- ``joints``: squared distance of the final joints to the ground truth, mean over joints and
  frames: the supervision that stands in for L_M in the ablation without motion loss
  (weight 0 by default; always reported).

All are means over the batch; the weights default to the paper's 0.5, 1, 1 (and 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from bmlicap.ik import forward_kinematics
from bmlicap.rotation6d import axis_angle_to_matrix

__all__ = ["LossConfig", "lidarcap_loss", "BMLiCapLossConfig", "bmlicap_loss"]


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


@dataclass(frozen=True)
class BMLiCapLossConfig:
    """Weights of BMLiCap's terms (paper: lambda_M 0.5, lambda_theta 1, lambda_FK 1).

    motion 0 with joints > 0 is the ablation "without motion loss"; fused : also hold the
    aggregator's fused levels to the targets.
    """
    motion: float = 0.5
    theta: float = 1.0
    fk: float = 1.0
    joints: float = 0.0
    fused: bool = True


def bmlicap_loss(out, batch: dict, targets, cfg: BMLiCapLossConfig = BMLiCapLossConfig(), body=None
                 ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The weighted sum and its terms.

    Parameters
    ----------
    out : a ``bmlicap.model.BMLiCapOutput``: levels / fused L x (B, M_l, 24, C), rotmats
        (B, T, 24, 3, 3), joints (B, T, 24, 3) metres
    batch : pose (B, T, 24, 3) axis-angle, betas (B, T, 10), joints (B, T, 24, 3) metres
    targets : L x (B, M_l, 24, C), ``BMLiCap.targets(batch["joints"])``
    cfg : the weights; body : the ``simlidar.body.Body`` for forward kinematics

    Returns
    -------
    total : () float; terms : {"motion", "theta", "fk", "joints"} -> () float (unweighted, detached)
    """
    if len(targets) != len(out.levels):
        raise ValueError(f"{len(targets)} target levels for {len(out.levels)} predicted levels")
    B = out.rotmats.shape[0]

    def level_term(pred, gt):
        return ((pred.float() - gt.float()) ** 2).sum() / (B * pred.shape[1])

    motion = sum(level_term(p, g) for p, g in zip(out.levels, targets))
    if cfg.fused:
        motion = motion + sum((level_term(p, g) for p, g in zip(out.fused[1:], targets[1:])), torch.zeros(()))
    R = out.rotmats.float()
    if R.shape[:-2] != batch["pose"].shape[:-1]:
        raise ValueError(f"rotmats has shape {tuple(R.shape)}, expected {tuple(batch['pose'].shape[:-1])} + (3, 3)")
    gt_R = axis_angle_to_matrix(batch["pose"].float())  # (B, T, 24, 3, 3)
    theta = ((R - gt_R) ** 2).sum((-1, -2)).mean()
    betas = batch["betas"].float()
    with torch.no_grad():
        gt_fk = forward_kinematics(gt_R, betas, body=body)  # (B, T, 24, 3)
    fk = ((forward_kinematics(R, betas, body=body) - gt_fk) ** 2).sum(-1).mean()
    joints = ((out.joints.float() - batch["joints"].float()) ** 2).sum(-1).mean()
    total = cfg.motion * motion + cfg.theta * theta + cfg.fk * fk + cfg.joints * joints
    return total, {"motion": motion.detach(), "theta": theta.detach(), "fk": fk.detach(), "joints": joints.detach()}
