"""The model registry: every network the commands can train, by name, with its sizes.

- ``lidarcap`` and ``lidarcap-transformer`` (the paper's Base): ``bmlicap.baselines``, sizes
  small and paper.
- ``bmlicap``: ``bmlicap.model``, sizes small, paper (T = 16) and paper32 (T = 32).

:func:`make_config` gives a named network configuration, :func:`build_model` the network of a
configuration (chosen by its type), :func:`with_encoder` a configuration with another encoder.
Every network answers ``encode(points)`` / ``decode(features)`` / ``forward(points)`` with an
output whose first five fields are ``features, joints, rot6d, rotmats, pose``
(``bmlicap.baselines.LiDARCapOutput``'s); :func:`model_joints` turns such an output into the
joints a run validates and evaluate scores.
"""
from __future__ import annotations

from bmlicap import baselines
from bmlicap import model as bmodel

__all__ = ["MODELS", "SIZES", "sizes", "make_config", "build_model", "with_encoder", "max_window", "model_joints"]

MODELS = baselines.MODELS + ("bmlicap",)
SIZES = ("small", "paper", "paper32")


def sizes(model: str) -> tuple[str, ...]:
    """The sizes ``model`` comes in."""
    if model not in MODELS:
        raise ValueError(f"model is {model!r}, expected one of {MODELS}")
    return bmodel.SIZES if model == "bmlicap" else baselines.SIZES


def make_config(model: str = "lidarcap", size: str = "small"):
    """The named configuration of ``model`` at ``size`` (see :func:`sizes`)."""
    if size not in sizes(model):
        raise ValueError(f"size is {size!r}, expected one of {sizes(model)} for model {model}")
    if model == "bmlicap":
        return bmodel.make_config(size)
    return baselines.make_config(model, size)


def build_model(cfg):
    """The network of a ``LiDARCapConfig`` or ``BMLiCapConfig``."""
    if isinstance(cfg, bmodel.BMLiCapConfig):
        return bmodel.BMLiCap(cfg)
    if isinstance(cfg, baselines.LiDARCapConfig):
        return baselines.LiDARCap(cfg)
    raise TypeError(f"no network for a {type(cfg).__name__}")


def with_encoder(cfg, encoder):
    """``cfg`` with another encoder, the IK's feature width following it."""
    if isinstance(cfg, bmodel.BMLiCapConfig):
        return bmodel.with_encoder(cfg, encoder)
    return baselines.with_encoder(cfg, encoder)


def max_window(cfg) -> int | None:
    """The longest window a network takes (None: any)."""
    if isinstance(cfg, bmodel.BMLiCapConfig):
        return cfg.frames
    return cfg.max_frames if cfg.temporal == "transformer" else None


def model_joints(out, betas, body=None):
    """Joints of the predicted rotations (forward kinematics with ``betas`` (B, T, 10)), their root
    moved onto the regressed root joint: (B, T, 24, 3) metres in the frame of the points."""
    from bmlicap.ik import forward_kinematics

    J = forward_kinematics(out.rotmats.float(), betas.float(), body=body)  # (B, T, 24, 3)
    return J - J[:, :, :1] + out.joints[:, :, :1].float()
