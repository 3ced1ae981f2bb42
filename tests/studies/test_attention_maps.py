"""studies/attention_maps.py: the occluded twin of a window and the PLY frames infer reads back."""
import pathlib
import subprocess
import sys

import numpy as np

from bmlicap.pointcloud_io import read_points
from studies.attention_maps import EMPTY, occlude, write_ply_points

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_occlude_keeps_the_upper_half_and_empties_a_third_of_the_window():
    rng = np.random.default_rng(0)
    frames = [rng.normal(size=(int(n), 3)).astype(np.float32) for n in rng.integers(40, 80, size=32)]
    start = 8
    out = occlude(frames, start)
    assert len(out) == len(frames)
    for i, (c, o) in enumerate(zip(frames, out)):
        if i - start in EMPTY:
            assert o.shape == (0, 3)
            continue
        med = np.median(c[:, 2])
        # exactly the points above the median height, in their order
        np.testing.assert_array_equal(o, c[c[:, 2] > med])
        assert len(o) == int(np.sum(c[:, 2] > med)) and len(o) <= (len(c) + 1) // 2


def test_ply_frames_read_back_including_an_empty_one(tmp_path):
    xyz = np.array([[1.0, -2.5, 0.25], [8.123456, 0.0, 1.5]], np.float32)
    write_ply_points(tmp_path / "a.ply", xyz)
    write_ply_points(tmp_path / "b.ply", xyz[:0])
    np.testing.assert_allclose(read_points(tmp_path / "a.ply"), xyz, atol=1e-6)
    assert read_points(tmp_path / "b.ply").reshape(-1, 3).shape == (0, 3)


def test_missing_checkpoint_is_one_line_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "studies.attention_maps", "--ckpt", str(tmp_path / "none.pt")],
                       capture_output=True, text=True, cwd=str(ROOT))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--ckpt" in r.stderr
