"""Protocol presets: the training and evaluation protocols of the field's own code, as plain
data laid over a base configuration (``bmlicap.train.preset`` applies them).

- ``lidarcap``: LiDARCap's code (github jingyi-zhang/LiDARCap: ``train.py``, ``base.yaml``,
  ``modules/regressor.py``, ``datasets/lidarcap_dataset.py``), restated: windows of 16 frames
  of 512 points cut every 16 frames, each frame minus its ground-truth ``trans``
  (``use_trans_to_normalize``), no augmentation (``use_aug`` False), dropout 0.5 (``nn.Dropout()``
  after the first Linear), Adam with weight decay 1e-4 (coupled L2, not AdamW), lr 1e-4,
  batch 8, 200 epochs, ReduceLROnPlateau on the epoch's *training* loss (factor 0.9,
  patience 1, relative threshold 0.01, min lr 3e-8), fp32, no gradient clipping, and the
  checkpoint of the lowest training loss (``best-train-loss.pth``) is the one evaluated.
  LiDARCap's PointNet++ and ST-GCN use BatchNorm: the preset asks for it through
  ``net.encoder.norm`` and ``net.ik.norm`` (helper 11's switch, ``NORM_FIELD``) where the
  network configuration has those fields; without them the network's own norm (BatchNorm
  today) stays.
- ``livehps``: LiveHPS's code (github 4DVLab/LiveHPS: ``dataset/Livehps_dataset.py``,
  ``test.py``), restated: each frame centred on the mean of its own points (``loc =
  pc.mean(0)``, before sampling), farthest-point sampling to 256 points, windows of 32 frames
  inside one motion, lr 1e-4, and the test averaging the three LiDAR views (``eval_views``).

Our own protocol (``small`` / ``paper``) stays the default; the README names which preset
reproduces which published table.
"""
from __future__ import annotations

__all__ = ["PROTOCOLS", "NORM_FIELD", "protocol"]

# The network field that selects its normalisation layers (helper 11's switch), if present.
NORM_FIELD = "norm"

PROTOCOLS: dict[str, dict] = {
    "lidarcap": {
        "base": "paper",
        "window": {"frames": 16, "stride": None, "points": 512, "sampling": "random", "normalise": "trans"},
        "augment": None,
        "net": {"dropout": 0.5, "encoder": {NORM_FIELD: "batch"}, "ik": {NORM_FIELD: "batch"}},
        "optim": {"optimizer": "adam", "lr": 1e-4, "weight_decay": 1e-4, "batch_size": 8, "epochs": 200,
                  "schedule": "plateau", "plateau_factor": 0.9, "plateau_patience": 1, "plateau_threshold": 0.01,
                  "min_lr": 3e-8, "warmup_steps": 0, "clip_grad": 0.0, "amp": False},
        "select": "train_loss",
        "min_observed": 0.0,
    },
    "livehps": {
        "base": "paper",
        "window": {"frames": 32, "stride": None, "points": 256, "sampling": "fps", "normalise": "frame"},
        "optim": {"lr": 1e-4, "batch_size": 64, "epochs": 200},
        "eval_views": [1, 2, 3],
    },
}


def _only_norm(d: dict) -> bool:
    return all(k == NORM_FIELD or (isinstance(v, dict) and _only_norm(v)) for k, v in d.items())


def _drop_missing_norm(overrides: dict, cls) -> dict:
    """``overrides`` without the ``NORM_FIELD`` requests that dataclass ``cls`` has no field for."""
    import dataclasses
    import typing

    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    out = {}
    for k, v in overrides.items():
        if k not in names and (k == NORM_FIELD or (isinstance(v, dict) and _only_norm(v))):
            continue
        if isinstance(v, dict) and k in names and dataclasses.is_dataclass(hints[k]):
            v = _drop_missing_norm(v, hints[k])
            if not v:
                continue
        out[k] = v
    return out


def protocol(name: str, net_cls) -> tuple[str, dict]:
    """(base size, overrides) of protocol ``name``; ``net_cls``: the network configuration's
    dataclass (a norm request is dropped where it has no such switch)."""
    import copy

    if name not in PROTOCOLS:
        raise ValueError(f"protocol {name!r}: expected one of {sorted(PROTOCOLS)}")
    raw = copy.deepcopy(PROTOCOLS[name])
    base = raw.pop("base")
    if "net" in raw:
        raw["net"] = _drop_missing_norm(raw["net"], net_cls)
    return base, raw
