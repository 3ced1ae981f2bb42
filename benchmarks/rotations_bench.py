"""Which rotation helpers scipy should compute: hand-written numpy against scipy.spatial.transform.

For each function of ``simlidar.rotations``, side A is hand-written numpy (the module's own
function where it is kept, else the former hand-written form below) and side B the scipy call
(the module's function where scipy is used). Shapes: (24,) joints of one frame (what every
sweep does per person) and (300, 24) (a clip). Sides alternate A B A B; the median of the
per-round B/A ratios comes last: above 1.05 keeps the hand-written form.

    python benchmarks/rotations_bench.py [--rounds 7]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

from simlidar import rotations as rot


def _handwritten_quat_to_matrix(q):
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                  2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                  2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def _scipy_slerp(q0, q1, t):
    a = Rotation.from_quat(q0.reshape(-1, 4), scalar_first=True)
    b = Rotation.from_quat(q1.reshape(-1, 4), scalar_first=True)
    return (a * Rotation.from_rotvec((a.inv() * b).as_rotvec() * t)).as_quat(scalar_first=True)


def cases(shape, rng):
    aa = rng.normal(size=shape + (3,))
    q = rot.axis_angle_to_quat(aa)
    m = rot.axis_angle_to_matrix(aa)
    ang = rng.normal(size=shape)
    flat = lambda x, k: x.reshape(-1, k)  # noqa: E731
    return {
        "axis_angle_to_matrix": (lambda: _handwritten_quat_to_matrix(rot.axis_angle_to_quat(aa)),
                                 lambda: rot.axis_angle_to_matrix(aa)),
        "quat_to_matrix": (lambda: _handwritten_quat_to_matrix(q), lambda: rot.quat_to_matrix(q)),
        "axis_angle_to_quat": (lambda: rot.axis_angle_to_quat(aa),
                               lambda: Rotation.from_rotvec(flat(aa, 3)).as_quat(scalar_first=True)),
        "quat_to_axis_angle": (lambda: rot.quat_to_axis_angle(q),
                               lambda: Rotation.from_quat(flat(q, 4), scalar_first=True).as_rotvec()),
        "matrix_to_quat": (lambda: rot.matrix_to_quat(m),
                           lambda: Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat(canonical=True, scalar_first=True)),
        "matrix_to_axis_angle": (lambda: rot.matrix_to_axis_angle(m),
                                 lambda: Rotation.from_matrix(m.reshape(-1, 3, 3)).as_rotvec()),
        "slerp": (lambda: rot.slerp(q, q[::-1], 0.3), lambda: _scipy_slerp(q, q[::-1], 0.3)),
        "rot_z (scalar)": (lambda: rot.rot_z(0.3), lambda: Rotation.from_euler("z", 0.3).as_matrix()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"{'function':24s} {'shape':10s} {'numpy us':>10s} {'scipy us':>10s} {'scipy/numpy':>12s}  used")
    for shape in ((24,), (300, 24)):
        n = 500 if len(shape) == 1 else 40
        for name, (a, b) in cases(shape, rng).items():
            ratios, ta, tb = [], [], []
            for _ in range(args.rounds):
                for side, f in (("a", a), ("b", b)):
                    t = time.perf_counter()
                    for _ in range(n):
                        f()
                    (ta if side == "a" else tb).append((time.perf_counter() - t) / n)
                ratios.append(tb[-1] / ta[-1])
            used = "scipy" if name in ("axis_angle_to_matrix", "quat_to_matrix") else "numpy"
            print(f"{name:24s} {str(shape):10s} {1e6 * np.median(ta):10.1f} {1e6 * np.median(tb):10.1f} "
                  f"{np.median(ratios):12.2f}  {used}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
