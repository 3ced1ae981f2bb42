"""simlidar.export: PLY and PCD files read back by small independent parsers."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from simlidar import export as E


def _load_test_dataset():
    """tests/simlidar/test_dataset.py by path, for its small synthetic dataset writer."""
    spec = importlib.util.spec_from_file_location("_simlidar_test_dataset",
                                                  Path(__file__).with_name("test_dataset.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


write_run = _load_test_dataset().write_run

PLY_TYPES = {"float": "<f4", "double": "<f8", "char": "i1", "uchar": "u1", "short": "<i2",
             "ushort": "<u2", "int": "<i4", "uint": "<u4"}
PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("U", 1): "u1", ("I", 2): "<i2",
             ("U", 2): "<u2", ("I", 4): "<i4", ("U", 4): "<u4"}


def read_ply(path):
    """-> (header lines, structured array). Written from the PLY spec, not from the writer."""
    raw = Path(path).read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    assert header[0] == "ply"
    fmt = header[1].split()[1]
    count = next(int(h.split()[2]) for h in header if h.startswith("element vertex"))
    props = [(h.split()[2], PLY_TYPES[h.split()[1]]) for h in header if h.startswith("property")]
    dtype = np.dtype(props)
    if fmt == "binary_little_endian":
        assert len(raw) - end == count * dtype.itemsize
        return header, np.frombuffer(raw[end:], dtype=dtype, count=count)
    assert fmt == "ascii"
    rows = [line.split() for line in raw[end:].decode().splitlines()]
    assert len(rows) == count
    out = np.zeros(count, dtype)
    for j, (name, _) in enumerate(props):
        out[name] = [r[j] for r in rows]
    return header, out


def read_pcd(path):
    """-> (header dict, structured array), from the PCD v0.7 description."""
    raw = Path(path).read_bytes()
    header, pos = {}, 0
    while True:
        nl = raw.index(b"\n", pos)
        line = raw[pos:nl].decode("ascii")
        pos = nl + 1
        if line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key] = vals
        if key == "DATA":
            break
    names, sizes, types = header["FIELDS"], list(map(int, header["SIZE"])), header["TYPE"]
    assert header["COUNT"] == ["1"] * len(names) and header["HEIGHT"] == ["1"]
    n = int(header["POINTS"][0])
    assert int(header["WIDTH"][0]) == n
    dtype = np.dtype([(nm, PCD_TYPES[(t, s)]) for nm, t, s in zip(names, types, sizes)])
    if header["DATA"] == ["binary"]:
        assert len(raw) - pos == n * dtype.itemsize
        return header, np.frombuffer(raw[pos:], dtype=dtype, count=n)
    assert header["DATA"] == ["ascii"]
    rows = [line.split() for line in raw[pos:].decode().splitlines()]
    assert len(rows) == n
    out = np.zeros(n, dtype)
    for j, nm in enumerate(names):
        out[nm] = [r[j] for r in rows]
    return header, out


def cloud(rng, m=40):
    pts = rng.normal(size=(m, 3)).astype(np.float32)
    fields = {"intensity": rng.uniform(size=m).astype(np.float32),
              "ring": rng.integers(0, 128, m).astype(np.int16),
              "instance": rng.integers(0, 2000, m).astype(np.int32),
              "semantic": rng.integers(0, 9, m).astype(np.int16),
              "part": rng.integers(-1, 24, m).astype(np.int8),
              "body_label": rng.integers(0, 2, m).astype(bool)}
    return pts, fields


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("fmt", ["ply", "pcd"])
def test_round_trip_through_an_independent_reader(tmp_path, rng, fmt, binary):
    pts, fields = cloud(rng)
    write, read = (E.write_ply, read_ply) if fmt == "ply" else (E.write_pcd, read_pcd)
    path = write(tmp_path / f"c.{fmt}", pts, fields, binary=binary)
    header, rec = read(path)
    assert rec.dtype.names == ("x", "y", "z", *fields)
    np.testing.assert_array_equal(np.stack([rec["x"], rec["y"], rec["z"]], 1), pts)
    for name, value in fields.items():
        np.testing.assert_array_equal(rec[name], value.astype(rec[name].dtype), err_msg=name)
    if fmt == "ply":
        assert "property short ring" in header and "property char part" in header
        assert "property uchar body_label" in header and "property int instance" in header
    else:
        assert header["VERSION"] == ["0.7"] and list(map(float, header["VIEWPOINT"])) == [0, 0, 0, 1, 0, 0, 0]
        # the PCD v0.7 order of the header entries, as PCL writes them
        assert list(header) == ["VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT",
                                "POINTS", "DATA"]
        assert header["TYPE"][:4] == ["F", "F", "F", "F"] and header["SIZE"][4] == "2"
    assert [p.name for p in tmp_path.iterdir()] == [f"c.{fmt}"]  # no temp file left


def _twin_records(pts, fields):
    """The rows the libraries are given: x, y, z then the fields, bool as uint8."""
    cols = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2],
            **{n: v.astype(np.uint8) if v.dtype == bool else v for n, v in fields.items()}}
    rec = np.empty(len(pts), [(n, v.dtype.newbyteorder("<")) for n, v in cols.items()])
    for n, v in cols.items():
        rec[n] = v
    return rec


@pytest.mark.parametrize("m", [40, 0])
@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("fmt", ["ply", "pcd"])
def test_files_are_the_libraries_own(tmp_path, rng, fmt, binary, m):
    """Binary: byte for byte what plyfile / pypcd4 write. ASCII: the libraries' header byte for
    byte, and rows their readers read back exactly (their text writers are slow and, pypcd4's,
    inexact; ours are %.9g / %.17g / %d)."""
    from plyfile import PlyData, PlyElement
    from pypcd4 import Encoding, PointCloud
    pts, fields = cloud(rng, m)
    fields["range"] = rng.uniform(0.5, 120, m)  # float64
    fields["column"] = rng.integers(0, 2048, m).astype(np.uint16)
    fields["tiny"] = (rng.normal(size=m) * 1e-12).astype(np.float32)  # below %.10f's digits
    rec = _twin_records(pts, fields)
    ours = (E.write_ply if fmt == "ply" else E.write_pcd)(tmp_path / f"ours.{fmt}", pts, fields, binary=binary)
    lib = tmp_path / f"lib.{fmt}"
    if fmt == "ply":
        PlyData([PlyElement.describe(rec, "vertex")], text=not binary, byte_order="<",
                comments=["simlidar export"]).write(str(lib))
        back = PlyData.read(str(ours))["vertex"].data
        end = b"end_header\n"
    else:
        names = list(rec.dtype.names)
        PointCloud.from_points([rec[n] for n in names], names, [rec.dtype[n] for n in names]).save(
            lib, Encoding.BINARY if binary else Encoding.ASCII)
        back = PointCloud.from_path(ours).pc_data
        end = b"DATA binary\n" if binary else b"DATA ascii\n"
    a, b = ours.read_bytes(), lib.read_bytes()
    if binary:
        assert a == b
    else:
        assert a[:a.index(end) + len(end)] == b[:b.index(end) + len(end)]
    assert back.dtype.names == rec.dtype.names and len(back) == m
    for name in rec.dtype.names:
        assert back[name].dtype == rec[name].dtype, name
        np.testing.assert_array_equal(back[name], rec[name], err_msg=name)


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("fmt", ["ply", "pcd"])
def test_big_endian_and_strided_input_writes_the_same_file(tmp_path, rng, fmt, binary):
    pts, fields = cloud(rng)
    write = E.write_ply if fmt == "ply" else E.write_pcd
    native = write(tmp_path / f"n.{fmt}", pts, fields, binary=binary).read_bytes()
    swapped = {n: v.astype(v.dtype.newbyteorder(">")) for n, v in fields.items()}
    strided = np.repeat(pts.astype(">f4"), 2, axis=0)[::2]
    assert write(tmp_path / f"b.{fmt}", strided, swapped, binary=binary).read_bytes() == native


def test_empty_cloud_and_bad_fields(tmp_path):
    _, rec = read_ply(E.write_ply(tmp_path / "e.ply", np.zeros((0, 3)), {"ring": np.zeros(0, np.int16)}))
    assert len(rec) == 0
    _, rec = read_pcd(E.write_pcd(tmp_path / "e.pcd", np.zeros((0, 3)), binary=False))
    assert len(rec) == 0
    with pytest.raises(ValueError, match=r"bad.ply.*'ring'.*expected \(3,\)"):
        E.write_ply(tmp_path / "bad.ply", np.zeros((3, 3)), {"ring": np.zeros(2)})
    with pytest.raises(ValueError, match=r"points have shape \(3, 2\)"):
        E.write_pcd(tmp_path / "bad.pcd", np.zeros((3, 2)))
    assert not (tmp_path / "bad.ply").exists() and not (tmp_path / "bad.pcd").exists()


@pytest.mark.parametrize("fmt", ["ply", "pcd"])
def test_export_sequence_crop_and_sweep(tmp_path, fmt):
    from simlidar.dataset import DatasetError, main, open_dataset
    data = write_run(tmp_path / "d.h5", indices=[0, 1], scans=True)
    read = read_ply if fmt == "ply" else read_pcd
    with open_dataset(data) as ds:
        s = ds.sequences[1]
        crops = E.export_sequence(ds, 1, tmp_path / "crop", fmt=fmt)
        assert len(crops) == s.length and crops[0].name == f"seq000001_frame000000.{fmt}"
        seq = ds.sequence(1)
        for j, path in enumerate(crops):
            _, rec = read(path)
            if seq["points_num"][j] == 0:
                assert len(rec) == 0  # hidden: no placeholder points in the export
                continue
            np.testing.assert_array_equal(rec["x"], seq["point_clouds"][j, :, 0])
            np.testing.assert_array_equal(rec["body_part"], seq["body_part"][j])
        sweeps = E.export_sequence(ds, 1, tmp_path / "scan", fmt=fmt, source="scan", binary=False)
        for j, path in enumerate(sweeps):
            _, rec = read(path)
            full = ds.full_scan(s.start + j)
            for name in ("intensity", "ring", "instance", "semantic", "part", "range"):
                np.testing.assert_array_equal(rec[name], full[name], err_msg=name)
    assert main(["export", str(data), "--sequence", "0", "--out", str(tmp_path / "cli"),
                 "--format", fmt]) == 0
    assert len(list((tmp_path / "cli").iterdir())) == ds.sequences[0].length
    # The same through a real process: there the open file is a __main__.Dataset.
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "simlidar.dataset", "export", str(data), "--sequence", "0",
                        "--out", str(tmp_path / "cli2"), "--format", fmt], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert len(list((tmp_path / "cli2").iterdir())) == ds.sequences[0].length
    no_scans = write_run(tmp_path / "n.h5", indices=[0])
    with pytest.raises(DatasetError, match="n.h5.*no full sweeps"):
        E.export_sequence(no_scans, 0, tmp_path / "x", fmt=fmt, source="scan")


def test_readers_take_big_endian_ply_compressed_pcd_and_meshes(tmp_path, rng):
    from plyfile import PlyData, PlyElement
    from pypcd4 import Encoding, PointCloud

    from bmlicap.pointcloud_io import read_points
    pts, fields = cloud(rng)
    rec = np.empty(len(pts), [("x", ">f4"), ("y", ">f4"), ("z", ">f4")])
    rec["x"], rec["y"], rec["z"] = pts.T
    faces = np.array([([0, 1, 2],)], dtype=[("vertex_indices", "i4", (3,))])
    PlyData([PlyElement.describe(rec, "vertex"), PlyElement.describe(faces, "face")], byte_order=">").write(
        str(tmp_path / "be.ply"))
    np.testing.assert_array_equal(read_points(tmp_path / "be.ply"), pts)
    PointCloud.from_points([pts[:, 0], pts[:, 1], pts[:, 2], fields["ring"]], ["x", "y", "z", "ring"],
                           [np.float32, np.float32, np.float32, np.int16]).save(tmp_path / "c.pcd",
                                                                                 encoding=Encoding.BINARY_COMPRESSED)
    np.testing.assert_array_equal(read_points(tmp_path / "c.pcd"), pts)


def test_open3d_reads_the_fields_when_installed(tmp_path, rng):
    o3d = pytest.importorskip("open3d")
    pts, fields = cloud(rng)
    for fmt, write in (("ply", E.write_ply), ("pcd", E.write_pcd)):
        pc = o3d.t.io.read_point_cloud(str(write(tmp_path / f"c.{fmt}", pts, fields)))
        np.testing.assert_allclose(pc.point.positions.numpy(), pts)
        np.testing.assert_allclose(pc.point.intensity.numpy().ravel(), fields["intensity"])
