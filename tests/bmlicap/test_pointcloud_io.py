"""bmlicap.pointcloud_io: the numpy path over the libraries' parsed headers reads what
plyfile's and pypcd4's own full readers read, on files those libraries wrote themselves."""
import numpy as np
import pytest
from plyfile import PlyData, PlyElement
from pypcd4 import Encoding, PointCloud

from bmlicap import pointcloud_io as pio


def labelled(rng, m=37):
    """A structured cloud: x, y, z float32 and label fields of several types."""
    rec = np.empty(m, [("x", "f4"), ("y", "f4"), ("z", "f4"), ("body_label", "u1"), ("body_part", "i1"),
                       ("ring", "u2"), ("instance", "i4"), ("intensity", "f4"), ("range", "f8")])
    rec["x"], rec["y"], rec["z"] = (rng.normal(size=(m, 3)) * [3, 3, 1] + [8, 0, 1]).T
    rec["body_label"] = rng.integers(0, 2, m)
    rec["body_part"] = rng.integers(-1, 24, m)
    rec["ring"] = rng.integers(0, 128, m)
    rec["instance"] = rng.integers(-1, 2000, m)
    rec["intensity"] = rng.uniform(size=m)
    rec["range"] = rng.uniform(0.5, 100, m)
    return rec


def xyz(rec):
    return np.stack([rec["x"], rec["y"], rec["z"]], -1).astype(np.float32)


def plyfile_read(path):
    v = PlyData.read(str(path))["vertex"].data
    return np.stack([v["x"], v["y"], v["z"]], -1).astype(np.float32)


def pypcd4_read(path):
    return PointCloud.from_path(path).numpy(("x", "y", "z")).astype(np.float32)


def _boom(path):
    raise AssertionError(f"{path}: went through the library's full reader, expected the numpy path")


PLY_LAYOUTS = {
    # name: (elements before the vertices, element after them, text, byte order, numpy path?)
    "binary little-endian": ([], [], False, "<", True),
    "binary big-endian": ([], [], False, ">", True),
    "ascii": ([], [], True, "=", True),
    "scalar element first, binary": (["camera"], [], False, "<", True),
    "scalar element first, ascii": (["camera"], [], True, "=", True),
    "faces after, binary": ([], ["face"], False, "<", True),
    "faces after, ascii": ([], ["face"], True, "=", True),
    "list element first, binary": (["face"], [], False, "<", False),
    "list element first, ascii": (["face"], [], True, "=", False),
}


def _element(name, rng):
    if name == "camera":
        cam = np.empty(2, [("fx", "f8"), ("id", "i2")])
        cam["fx"], cam["id"] = rng.uniform(size=2), [3, 4]
        return PlyElement.describe(cam, "camera")
    faces = np.empty(3, [("vertex_indices", "O")])
    faces["vertex_indices"] = [np.array([0, 1, 2], "i4"), np.array([1, 2, 3, 4], "i4"), np.array([5], "i4")]
    return PlyElement.describe(faces, "face")


@pytest.mark.parametrize("layout", list(PLY_LAYOUTS))
def test_ply_equals_plyfile_on_plyfiles_own_files(tmp_path, rng, monkeypatch, layout):
    before, after, text, order, fast = PLY_LAYOUTS[layout]
    rec = labelled(rng)
    elements = [_element(e, rng) for e in before] + [PlyElement.describe(rec, "vertex")] + \
               [_element(e, rng) for e in after]
    path = tmp_path / "c.ply"
    PlyData(elements, text=text, byte_order=order, comments=["made by plyfile"]).write(str(path))
    if fast:
        monkeypatch.setattr(pio, "_read_ply_library", _boom)
    got = pio.read_points(path)
    assert got.dtype == np.float32 and got.shape == (len(rec), 3)
    np.testing.assert_array_equal(got, plyfile_read(path))
    np.testing.assert_array_equal(got, xyz(rec))  # plyfile's text is %.18g: exact too


FIELD_ORDERS = {
    "x y z first": [("x", "f4"), ("y", "f4"), ("z", "f4"), ("range", "f8")],
    "after a field": [("intensity", "f4"), ("x", "f4"), ("y", "f4"), ("z", "f4")],
    "shuffled": [("z", "f4"), ("x", "f4"), ("y", "f4")],
    "not adjacent": [("x", "f4"), ("y", "f4"), ("range", "f8"), ("z", "f4")],
    "float64 z": [("x", "f4"), ("y", "f4"), ("z", "f8")],
}


@pytest.mark.parametrize("order", list(FIELD_ORDERS))
@pytest.mark.parametrize("fmt", ["ply", "pcd"])
def test_any_field_order_and_types(tmp_path, rng, monkeypatch, fmt, order):
    """x, y, z anywhere, adjacent or not, float32 or float64: the libraries' points, in an
    array of the caller's own."""
    src = labelled(rng)
    rec = np.empty(len(src), FIELD_ORDERS[order])
    for n in rec.dtype.names:
        rec[n] = src[n]
    path = tmp_path / f"o.{fmt}"
    if fmt == "ply":
        PlyData([PlyElement.describe(rec, "vertex")]).write(str(path))
        want = plyfile_read(path)
    else:
        names = list(rec.dtype.names)
        PointCloud.from_points([rec[n] for n in names], names, [rec.dtype[n] for n in names]).save(path)
        want = pypcd4_read(path)
    monkeypatch.setattr(pio, f"_read_{fmt}_library", _boom)
    got = pio.read_points(path)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got, xyz(rec))
    assert got.flags.writeable and got.flags.c_contiguous


@pytest.mark.parametrize("text", [False, True])
def test_ply_crlf_header_and_empty_vertices(tmp_path, rng, monkeypatch, text):
    rec = labelled(rng, 5)
    path = tmp_path / "crlf.ply"
    PlyData([PlyElement.describe(rec, "vertex")], text=text).write(str(path))
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    head = raw[:end].replace(b"\n", b"\r\n")
    path.write_bytes(head + (raw[end:].replace(b"\n", b"\r\n") if text else raw[end:]))
    monkeypatch.setattr(pio, "_read_ply_library", _boom)
    np.testing.assert_array_equal(pio.read_points(path), plyfile_read(path))
    PlyData([PlyElement.describe(rec[:0], "vertex")], text=text).write(str(tmp_path / "e.ply"))
    assert pio.read_points(tmp_path / "e.ply").shape == (0, 3)


@pytest.mark.parametrize("encoding", [Encoding.BINARY, Encoding.ASCII, Encoding.BINARY_COMPRESSED])
def test_pcd_equals_pypcd4_on_its_own_files(tmp_path, rng, monkeypatch, encoding):
    rec = labelled(rng)
    names = list(rec.dtype.names)
    path = tmp_path / "c.pcd"
    PointCloud.from_points([rec[n] for n in names], names, [rec.dtype[n] for n in names]).save(path, encoding)
    if encoding != Encoding.BINARY_COMPRESSED:
        monkeypatch.setattr(pio, "_read_pcd_library", _boom)
    got = pio.read_points(path)
    assert got.dtype == np.float32 and got.shape == (len(rec), 3)
    np.testing.assert_array_equal(got, pypcd4_read(path))
    if encoding != Encoding.ASCII:  # pypcd4 writes text floats with %.10f, not exact
        np.testing.assert_array_equal(got, xyz(rec))
    PointCloud.from_points([rec[n][:0] for n in names], names, [rec.dtype[n] for n in names]).save(
        tmp_path / "e.pcd", encoding)
    assert pio.read_points(tmp_path / "e.pcd").shape == (0, 3)


def test_pcd_comments_padding_and_multi_count_fields(tmp_path, rng, monkeypatch):
    """A PCL-style file: a comment line, a padding field '_' and a field with COUNT 3."""
    m = 6
    rec = np.empty(m, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "u1"), ("normal", "<f4", (3,))])
    rec["x"], rec["y"], rec["z"] = rng.normal(size=(3, m))
    rec["_"], rec["normal"] = 0, rng.normal(size=(m, 3))
    head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z _ normal\n"
            "SIZE 4 4 4 1 4\nTYPE F F F U F\nCOUNT 1 1 1 1 3\nWIDTH 6\nHEIGHT 1\n"
            "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 6\nDATA binary\n")
    (tmp_path / "pcl.pcd").write_bytes(head.encode() + rec.tobytes())
    monkeypatch.setattr(pio, "_read_pcd_library", _boom)
    got = pio.read_points(tmp_path / "pcl.pcd")
    np.testing.assert_array_equal(got, xyz(rec))
    monkeypatch.undo()
    np.testing.assert_array_equal(got, pypcd4_read(tmp_path / "pcl.pcd"))


def test_errors_name_the_file_in_one_line(tmp_path, rng):
    rec = labelled(rng, 4)
    PlyData([PlyElement.describe(rec, "vertex")], text=True).write(str(tmp_path / "short.ply"))
    raw = (tmp_path / "short.ply").read_bytes()
    (tmp_path / "short.ply").write_bytes(raw[:raw.rindex(b"\n", 0, len(raw) - 1) + 1])  # one row gone
    (tmp_path / "badtype.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty real x\n"
                                           b"end_header\n1\n")
    (tmp_path / "letters.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                                           b"property float y\nproperty float z\nend_header\n1 two 3\n")
    (tmp_path / "noend.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\n")
    names = list(rec.dtype.names)
    cloud = PointCloud.from_points([rec[n] for n in names], names, [rec.dtype[n] for n in names])
    cloud.save(tmp_path / "short.pcd", Encoding.BINARY)
    (tmp_path / "short.pcd").write_bytes((tmp_path / "short.pcd").read_bytes()[:-3])
    cloud.save(tmp_path / "letters.pcd", Encoding.ASCII)
    text = (tmp_path / "letters.pcd").read_bytes()
    (tmp_path / "letters.pcd").write_bytes(text[:-4] + b"ab\n")
    (tmp_path / "nopoints.pcd").write_bytes(b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
                                            b"COUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nDATA ascii\n1 2 3\n")
    for name, words in (("short.ply", "truncated"), ("badtype.ply", "malformed PLY header"),
                        ("letters.ply", "malformed PLY"), ("noend.ply", "malformed PLY"),
                        ("short.pcd", "truncated"), ("letters.pcd", "malformed PCD"),
                        ("nopoints.pcd", "malformed PCD")):
        with pytest.raises(pio.PointCloudFormatError, match=words) as e:
            pio.read_points(tmp_path / name)
        assert "\n" not in str(e.value) and name in str(e.value), str(e.value)
