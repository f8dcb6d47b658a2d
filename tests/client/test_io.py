"""Cloud-file readers and writers: round trips, files as real tools write them, errors."""
import numpy as np
import pytest

from client.io import load_cloud, read_cloud, write_pcd, write_ply


@pytest.fixture
def cloud():
    return np.random.default_rng(0).normal(scale=0.05, size=(200, 3)).astype(np.float32)


def _save_text(path, pts, sep):
    path.write_text("# x y z\n" + "".join(sep.join(f"{v:.9g}" for v in row) + "\n"
                                         for row in pts.tolist()))


@pytest.mark.parametrize("name, write, fmt", [
    ("c.ply", write_ply, "ply/binary_little_endian"),
    ("c.pcd", lambda p, x: write_pcd(p, x, binary=True), "pcd/binary"),
    ("c.pcd", lambda p, x: write_pcd(p, x, binary=False), "pcd/ascii"),
    ("c.npy", lambda p, x: np.save(p, x), "npy"),
    ("c.npy", lambda p, x: np.save(p, np.c_[x, np.ones((len(x), 2))]), "npy"),
    ("c.xyz", lambda p, x: _save_text(p, x, " "), "text"),
    ("c.txt", lambda p, x: _save_text(p, x, "\t"), "text"),
    ("c.csv", lambda p, x: _save_text(p, x, ","), "text"),
])
def test_round_trip_is_exact(tmp_path, cloud, name, write, fmt):
    path = tmp_path / name
    write(path, cloud)
    got = load_cloud(path)
    assert got.points.dtype == np.float32 and got.points.shape == (200, 3)
    np.testing.assert_array_equal(got.points, cloud)
    assert got.format == fmt and got.total == 200 and got.dropped == 0


def test_structured_npy_uses_the_xyz_fields(tmp_path, cloud):
    arr = np.zeros(len(cloud), dtype=[("intensity", "f4"), ("z", "f8"), ("y", "f4"),
                                      ("x", "f4"), ("ring", "u2")])
    arr["x"], arr["y"], arr["z"] = cloud.T
    np.save(tmp_path / "s.npy", arr)
    np.testing.assert_array_equal(read_cloud(tmp_path / "s.npy"), cloud)


def test_rows_with_nan_or_inf_are_dropped_and_counted(tmp_path, cloud):
    bad = cloud.copy()
    bad[[3, 7]] = np.nan
    bad[11, 2] = np.inf
    got = load_cloud(write_ply(tmp_path / "n.ply", bad))
    assert got.total == 200 and got.dropped == 3 and len(got.points) == 197
    np.testing.assert_array_equal(got.points, np.delete(cloud, [3, 7, 11], axis=0))


def test_writers_check_the_shape(tmp_path):
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        write_ply(tmp_path / "x.ply", np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        write_pcd(tmp_path / "x.pcd", np.zeros(6))


# --------------------------------------------------------------------------- PLY as tools write it
MESHLAB_ASCII = """\
ply
format ascii 1.0
comment VCGLIB generated
element vertex 3
property float x
property float y
property float z
property float nx
property float ny
property float nz
property uchar red
property uchar green
property uchar blue
property uchar alpha
element face 1
property list uchar int vertex_indices
end_header
0.01 0.02 0.03 0 0 1 255 0 0 255
-0.5 1e-3 2 0 1 0 0 255 0 255
1.5 -2.25 0 1 0 0 0 0 255 255
3 0 1 2
"""


def test_ascii_ply_with_colours_normals_and_faces(tmp_path):
    path = tmp_path / "meshlab.ply"
    path.write_text(MESHLAB_ASCII)
    got = load_cloud(path)
    assert got.format == "ply/ascii"
    np.testing.assert_allclose(got.points, [[0.01, 0.02, 0.03], [-0.5, 1e-3, 2],
                                            [1.5, -2.25, 0]], rtol=1e-7)


def test_ascii_ply_with_crlf_and_vertex_list_property(tmp_path):
    text = ("ply\r\nformat ascii 1.0\r\nelement vertex 2\r\nproperty list uchar float tex\r\n"
            "property double x\r\nproperty double y\r\nproperty double z\r\nend_header\r\n"
            "2 0.5 0.5 1 2 3\r\n0 4 5 6\r\n")
    (tmp_path / "c.ply").write_bytes(text.encode())
    np.testing.assert_array_equal(read_cloud(tmp_path / "c.ply"), [[1, 2, 3], [4, 5, 6]])


def test_big_endian_ply_mixed_types_after_a_face_element(tmp_path):
    header = ("ply\nformat binary_big_endian 1.0\nelement face 2\n"
              "property list uchar int vertex_indices\nelement vertex 3\n"
              "property double x\nproperty short intensity\nproperty float y\n"
              "property int z\nproperty uchar red\nend_header\n").encode()
    faces = (np.array([3], ">u1").tobytes() + np.array([0, 1, 2], ">i4").tobytes()
             + np.array([4], ">u1").tobytes() + np.array([0, 1, 2, 0], ">i4").tobytes())
    verts = np.array([(0.25, 7, -1.5, 3, 9), (1e-3, -2, 2.0, -4, 0), (5.0, 0, 0.125, 0, 1)],
                     dtype=[("x", ">f8"), ("i", ">i2"), ("y", ">f4"), ("z", ">i4"),
                            ("r", "u1")])
    path = tmp_path / "be.ply"
    path.write_bytes(header + faces + verts.tobytes())
    got = load_cloud(path)
    assert got.format == "ply/binary_big_endian"
    np.testing.assert_allclose(got.points, [[0.25, -1.5, 3], [1e-3, 2, -4], [5, 0.125, 0]],
                               rtol=1e-7)


# --------------------------------------------------------------------------- PCD as tools write it
PCL_ASCII = """\
# .PCD v0.7 - Point Cloud Data file format
VERSION 0.7
FIELDS x y z rgb
SIZE 4 4 4 4
TYPE F F F F
COUNT 1 1 1 1
WIDTH 2
HEIGHT 2
VIEWPOINT 0 0 0 1 0 0 0
POINTS 4
DATA ascii
0.1 0.2 0.3 4.2108e+06
nan nan nan 0
-1.5 2.5e-2 3 4.808e+06
0 0 0.75 1.2e+07
"""


def test_organised_ascii_pcd_with_rgb_drops_invalid_pixels(tmp_path):
    path = tmp_path / "pcl.pcd"
    path.write_text(PCL_ASCII)
    got = load_cloud(path)
    assert got.format == "pcd/ascii" and got.total == 4 and got.dropped == 1
    np.testing.assert_allclose(got.points, [[0.1, 0.2, 0.3], [-1.5, 0.025, 3], [0, 0, 0.75]],
                               rtol=1e-6)


def test_binary_pcd_with_mixed_field_types_counts_and_padding(tmp_path):
    rows = np.zeros(5, dtype=[("label", "<u1"), ("x", "<f4"), ("y", "<f4"), ("z", "<f8"),
                              ("intensity", "<f4"), ("ring", "<u2"), ("t", "<f8"),
                              ("normal", "<f4", (3,)), ("pad", "<i1", (3,))])
    xyz = np.random.default_rng(3).normal(size=(5, 3)).astype(np.float32)
    rows["x"], rows["y"], rows["z"] = xyz.T
    rows["label"], rows["ring"], rows["intensity"] = 7, 31, 0.5
    header = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
              "FIELDS label x y z intensity ring t normal _\nSIZE 1 4 4 8 4 2 8 4 1\n"
              "TYPE U F F F F U F F I\nCOUNT 1 1 1 1 1 1 1 3 3\nWIDTH 5\nHEIGHT 1\n"
              "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 5\nDATA binary\n").encode()
    assert rows.dtype.itemsize == 1 + 4 + 4 + 8 + 4 + 2 + 8 + 12 + 3  # packed, like PCL
    path = tmp_path / "lidar.pcd"
    path.write_bytes(header + rows.tobytes())
    got = load_cloud(path)
    assert got.format == "pcd/binary"
    np.testing.assert_array_equal(got.points, xyz)


def test_binary_compressed_pcd_is_refused_with_a_way_out(tmp_path):
    path = tmp_path / "packed.pcd"
    path.write_bytes(PCL_ASCII.replace("DATA ascii", "DATA binary_compressed")
                     .split("DATA")[0].encode() + b"DATA binary_compressed\n\x00\x00\x00\x10")
    with pytest.raises(ValueError) as err:
        read_cloud(path)
    msg = str(err.value)
    assert str(path) in msg and "binary_compressed is not supported" in msg
    assert "pcl_convert_pcd_ascii_binary" in msg


# --------------------------------------------------------------------------- text as tools write it
@pytest.mark.parametrize("text", [
    "x,y,z,intensity\n1,2,3,0.5\n4,5,6,0.7  # a comment\n",
    "# exported\nintensity x y z\n0.5 1 2 3\n\n0.7 4 5 6\n",
    "//X,Y,Z,R,G,B\n1,2,3,255,0,0\n4,5,6,0,255,0\n",      # CloudCompare
    "2\n1 2 3 10 255 0 0\n4 5 6 12 0 255 0\n",            # Leica .pts: count first
    "1;2;3\n4;5;6\n",
])
def test_text_clouds_with_headers_comments_and_separators(tmp_path, text):
    path = tmp_path / "c.txt"
    path.write_text(text)
    np.testing.assert_array_equal(read_cloud(path), [[1, 2, 3], [4, 5, 6]])


def test_format_is_sniffed_without_a_known_suffix(tmp_path, cloud):
    write_ply(tmp_path / "scan.bin", cloud)
    write_pcd(tmp_path / "scan.data", cloud)
    np.save(tmp_path / "arr.npy", cloud)
    (tmp_path / "arr.npy").rename(tmp_path / "arr.raw")
    for name in ("scan.bin", "scan.data", "arr.raw"):
        np.testing.assert_array_equal(read_cloud(tmp_path / name), cloud)


# --------------------------------------------------------------------------- errors
def _write(path, content):
    if isinstance(content, str):
        path.write_text(content)
    else:
        path.write_bytes(content)
    return path


@pytest.mark.parametrize("name, content, fragment", [
    ("noz.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                "property float y\nend_header\n1 2\n", "lacks z"),
    ("short.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                  "property float y\nproperty float z\nend_header\n1 2 3\n",
     "declares 3 vertices, the file ends after 1"),
    ("trunc.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 10\n"
                  b"property float x\nproperty float y\nproperty float z\nend_header\n"
                  + b"\x00" * 30, "truncated"),
    ("nohdr.ply", "ply\nformat ascii 1.0\nelement vertex 1\n", "end_header"),
    ("fmt.ply", "ply\nformat binary_middle_endian 1.0\nend_header\n", "unknown format"),
    ("mesh.ply", "ply\nformat ascii 1.0\nelement face 0\n"
                 "property list uchar int vertex_indices\nend_header\n", "no 'vertex' element"),
    ("nf.pcd", "VERSION 0.7\nFIELDS normal_x normal_y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\n"
               "WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n0 1\n", "lacks field x, y, z"),
    ("short.pcd", PCL_ASCII.rsplit("\n", 3)[0] + "\n", "truncated"),
    ("len.pcd", "VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\n"
                "DATA ascii\n0 1 2\n", "disagree"),
    ("two.npy", None, "shape (10, 2)"),
    ("bad.csv", "1,2,3\n4,5,oops\n", "line 2 is not numeric"),
    ("few.xyz", "1 2 3\n4 5\n", "line 2 has 2 values"),
])
def test_errors_name_the_file_and_the_problem(tmp_path, name, content, fragment):
    path = tmp_path / name
    if content is None:
        np.save(path, np.zeros((10, 2)))
    else:
        _write(path, content)
    with pytest.raises(ValueError) as err:
        read_cloud(path)
    assert str(path) in str(err.value) and fragment in str(err.value)


def test_missing_file_and_unknown_binary_format(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        read_cloud(tmp_path / "absent.ply")
    (tmp_path / "blob.bin").write_bytes(bytes(range(256)))
    with pytest.raises(ValueError, match="unknown cloud format"):
        read_cloud(tmp_path / "blob.bin")
