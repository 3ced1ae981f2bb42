"""The tiny simlidar dataset file and training options the bmlicap and studies tests share.

Importable from every test as ``from tiny_data import TINY, write_tiny_dataset``: this folder,
``tests/``, holds the root conftest.py and no ``__init__.py``, so pytest puts it on ``sys.path``
for the whole run (its default "prepend" import mode).
"""
import numpy as np

from simlidar.dataset import DatasetWriter, SequenceInfo

P = 32  # points per crop
# bmlicap.train options that make a run of a few seconds on the tiny file
TINY = ["--set", "window.frames=4", "--set", "window.points=32", "--set", "window.stride=2",
        "--set", "optim.batch_size=3", "--set", "optim.warmup_steps=2", "--set", "optim.lr=3e-3"]


def write_tiny_dataset(path, sequences=4, frames=10, seed=0, points=P):
    """A simlidar file of a few random-walk people: points scattered about their joints."""
    from simlidar.body import load_body
    body = load_body()
    rng = np.random.default_rng(seed)
    w = DatasetWriter(path, config={"test": True}, seed=seed, points=points)
    for k in range(sequences):
        pose = (0.15 * rng.normal(size=(frames, 72))).astype(np.float32)
        pose[:, :3] = [0.0, 0.0, rng.uniform(-np.pi, np.pi)]
        trans = (np.array([8.0 + k, 0.5 * k, 0.0]) + np.cumsum(0.05 * rng.normal(size=(frames, 3)), 0)).astype(np.float32)
        betas = np.zeros((frames, 10), np.float32)
        _, joints = body.forward(pose.reshape(frames, 24, 3), betas, trans)
        clouds = (joints[:, rng.integers(0, 24, points)] + 0.03 * rng.normal(size=(frames, points, 3))).astype(np.float32)
        w.write_sequence(SequenceInfo(k, "test", "vlp16", "walk", 10.0, k), {
            "pose": pose, "shape": betas, "trans": trans, "full_joints": joints - trans[:, None],
            "point_clouds": clouds, "points_num": np.full(frames, points, np.int32),
            "body_label": np.ones((frames, points), np.uint8),
            "body_part": rng.integers(0, 24, (frames, points)).astype(np.int8),
            "visible_share": np.full(frames, 0.4, np.float32), "joint_visibility": np.full((frames, 24), 0.4, np.float32),
            "sensor_rotation": np.tile(np.eye(3, dtype=np.float32), (frames, 1, 1)),
            "sensor_origin": np.zeros((frames, 3), np.float32), "timestamp": np.arange(frames) / 10.0})
    return w.finalize()
