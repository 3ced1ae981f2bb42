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
  LiDARCap's PointNet++ uses BatchNorm: the preset asks for it through ``net.norm`` where the
  network has that switch (``NORM_FIELD``); without it the network's own norm stays.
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
        "net": {"dropout": 0.5, NORM_FIELD: "batch"},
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


def protocol(name: str, net_fields) -> tuple[str, dict]:
    """(base size, overrides) of protocol ``name``; ``net_fields``: the network config's field
    names (a norm request is dropped when the network has no such switch)."""
    if name not in PROTOCOLS:
        raise ValueError(f"protocol {name!r}: expected one of {sorted(PROTOCOLS)}")
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in PROTOCOLS[name].items()}
    base = raw.pop("base")
    if "net" in raw and NORM_FIELD not in set(net_fields):
        raw["net"].pop(NORM_FIELD, None)
    return base, raw
