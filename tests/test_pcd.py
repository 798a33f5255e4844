"""The PCD reader against open3d's writer and reader, and against files written here by hand."""

import numpy as np
import pytest

from exo_service.perception.inputs import InputError, load
from exo_service.perception.pcd import PcdError, read_pcd

HEAD = "# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {type}\nCOUNT {count}\nWIDTH {w}\n" \
       "HEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"


def _head(fields="x y z", size="4 4 4", type="F F F", count="1 1 1", w=3, h=1, n=None, data="binary"):
    return HEAD.format(fields=fields, size=size, type=type, count=count, w=w, h=h, n=w * h if n is None else n,
                       data=data).encode()


@pytest.fixture(scope="module")
def cloud():
    return np.random.default_rng(3).uniform(-2.0, 3.0, (500, 3))


@pytest.mark.parametrize("ascii_, colours", [(False, False), (True, False), (False, True), (True, True)])
def test_what_open3d_writes_reads_the_same(tmp_path, cloud, ascii_, colours):
    o3d = pytest.importorskip("open3d")
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(cloud)
    if colours:
        pc.colors = o3d.utility.Vector3dVector(np.random.default_rng(1).uniform(0, 1, cloud.shape))
        pc.normals = o3d.utility.Vector3dVector(np.random.default_rng(2).normal(size=cloud.shape))
    path = tmp_path / "c.pcd"
    o3d.io.write_point_cloud(str(path), pc, write_ascii=ascii_)
    ours = read_pcd(path)
    theirs = np.asarray(o3d.io.read_point_cloud(str(path)).points)
    np.testing.assert_array_equal(ours, theirs)
    np.testing.assert_allclose(ours, cloud, atol=1e-6 if not ascii_ else 1e-5)


def test_compressed_files_go_to_open3d(tmp_path, cloud):
    o3d = pytest.importorskip("open3d")
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(cloud)
    path = tmp_path / "c.pcd"
    o3d.io.write_point_cloud(str(path), pc, compressed=True)
    assert b"binary_compressed" in path.read_bytes()[:400] and read_pcd(path) is None
    np.testing.assert_allclose(load(path).points, cloud, atol=1e-6)


def test_other_fields_padding_doubles_and_an_organized_cloud_with_nan(tmp_path):
    # x (f8), padding of 2 bytes twice, rgb (u4), a 3-vector normal (f4 x 3), y, z (f8); 2 x 2 organized.
    rec = np.zeros(4, dtype=[("x", "<f8"), ("_a", "u1", (2,)), ("rgb", "<u4"), ("_b", "u1", (2,)),
                             ("normal", "<f4", (3,)), ("y", "<f8"), ("z", "<f8")])
    rec["x"], rec["y"], rec["z"] = [1, 2, np.nan, 4], [5, 6, np.nan, 8], [9, 10, np.nan, 12]
    rec["rgb"], rec["normal"] = 0xFFFFFFFF, 7.0
    head = _head("x _ rgb _ normal y z", "8 1 4 1 4 8 8", "F U U U F F F", "1 2 1 2 3 1 1", w=2, h=2)
    (tmp_path / "o.pcd").write_bytes(head + rec.tobytes())
    pts = read_pcd(tmp_path / "o.pcd")
    np.testing.assert_array_equal(pts, np.c_[rec["x"], rec["y"], rec["z"]])
    ascii_ = "\n".join(f"{r['x']} 0 0 1 0 0 0 0 0 {r['y']} {r['z']}" for r in rec)
    (tmp_path / "a.pcd").write_bytes(_head("x _ rgb _ normal y z", "8 1 4 1 4 8 8", "F U U U F F F",
                                           "1 2 1 2 3 1 1", w=2, h=2, data="ascii") + ascii_.encode())
    np.testing.assert_array_equal(read_pcd(tmp_path / "a.pcd"), pts)


@pytest.mark.parametrize("blob, problem", [
    (_head() + b"\0" * 20, "truncated: the header declares 3 points, 1 could be read"),
    (_head(data="ascii") + b"1 2 3\n4 5", "truncated: the header declares 3 points, the data has 2 lines"),
    (_head(data="ascii") + b"1 2 3\n4 5 6\n7 8 nine\n", "point 2 has a value that is not a number"),
    # One point a line: a short line is not made up from the next one.
    (_head(w=2, data="ascii") + b"1 2\n3 4 5\n6\n", "point 0 has 2 values, the fields make 3"),
    (_head(w=1, data="ascii") + b"1 2 3 4\n", "point 0 has 4 values, the fields make 3"),
    (_head(size="4 4 4 1", fields="x y z rgb", type="F F F F", count="1 1 1 1"), "field rgb: SIZE 1 TYPE F"),
    (_head(size="2 4 4"), "field x: SIZE 2 TYPE F"),
    (_head(fields="x y intensity"), "no z field"),
    (_head(type="F I F"), "field y is TYPE I"),
    (_head(size="4 4 3"), "field z: SIZE 3"),
    (_head(count="1 1"), "3 FIELDS, 3 SIZE, 3 TYPE, 2 COUNT"),
    (_head(n=5), "POINTS 5 is not WIDTH x HEIGHT = 3 x 1"),
    (_head(data="lzma"), "unknown DATA 'lzma'"),
    (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\n", "no DATA line"),
    (b"ply\nformat ascii 1.0\n", "not a PCD file"),
    (_head().replace(b"WIDTH 3", b"WIDTH three"), "WIDTH 'three' is not a count"),
    (_head().replace(b"VIEWPOINT", b"COLOUR"), "unknown header line 'COLOUR"),
])
def test_bad_files_say_what_is_wrong(tmp_path, blob, problem):
    path = tmp_path / "bad.pcd"
    path.write_bytes(blob)
    with pytest.raises(PcdError, match=None) as err:
        read_pcd(path)
    assert problem in str(err.value), str(err.value)
    with pytest.raises(InputError) as err:  # and through the loader, with the file's name
        load(path)
    assert str(path) in str(err.value) and problem in str(err.value)
