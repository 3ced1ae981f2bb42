"""The preview: a PNG of one frame (sweep re-simulated or stored), a GIF of a sequence, bad input."""
import numpy as np
import pytest
from PIL import Image

from simlidar.generate import main as generate
from simlidar.preview import main


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("prev")
    for name, extra in (("crop", []), ("full", ["--full-scans"])):
        assert generate(["--sequences", "1", "--frames", "3", "--points", "64", "--motions", "walk",
                         "--quiet", "--out", str(root / name), *extra]) == 0
    return root


@pytest.mark.parametrize("kind", ["crop", "full"])
def test_png_of_a_frame(data, tmp_path, kind):
    out = tmp_path / f"{kind}.png"
    assert main([str(data / kind), "--sequence", "0", "--frame", "1", "--out", str(out)]) == 0
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape[1] > 3 * img.shape[0], "four views side by side"
    red = (img[..., 0] > 180) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert red.sum() > 50, "the subject's returns are drawn in red"
    assert list(tmp_path.iterdir()) == [out], "no temporary file left behind"


def test_gif_of_a_sequence(data, tmp_path):
    out = tmp_path / "seq.gif"
    assert main([str(data / "crop"), "--gif", "--out", str(out)]) == 0
    assert Image.open(out).n_frames == 3


def test_bad_sequence_is_one_line(data, tmp_path, capsys):
    assert main([str(data / "crop"), "--sequence", "5", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sequence" in err[0]
    assert main([str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2
    assert "no dataset" in capsys.readouterr().err


def test_unknown_image_type_leaves_nothing(data, tmp_path, capsys):
    assert main([str(data / "crop"), "--out", str(tmp_path / "seq0.xyz")]) == 2
    assert "expected a file ending in" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
