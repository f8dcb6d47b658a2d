"""Point-cloud files in and out: PLY, PCD, NPY and XYZ/TXT/CSV text. numpy only.

    from client.io import read_cloud, load_cloud
    pts = read_cloud("mug.ply")            # (M, 3) float32, the file's frame, metres assumed
    cf = load_cloud("scan.pcd")            # the same plus what was read and dropped
    cf.points, cf.format, cf.dropped       # (M, 3) float32, "pcd/binary", 1234

What is read:

- PLY: ``ascii``, ``binary_little_endian`` and ``binary_big_endian``; the ``vertex``
  element's ``x``, ``y``, ``z`` properties of any scalar type. Other vertex properties
  (colours, normals, intensity) and other elements (faces) are skipped.
- PCD (v0.5-0.7): ``DATA ascii`` and ``DATA binary`` with any field types and counts
  (``rgb``, ``intensity``, ``_`` padding); ``binary_compressed`` is refused with a note
  on how to convert it.
- NPY: ``(M, 3)``, ``(M, K >= 3)`` (the first three columns) or a structured array with
  ``x``, ``y``, ``z`` fields.
- Text (``.xyz``, ``.txt``, ``.csv``, ``.pts``, ``.asc``): whitespace or comma separated,
  the first three columns (or the ``x``, ``y``, ``z`` columns of a header row), ``#``
  comments.

Rows with a NaN or Inf coordinate (invalid depth pixels, organised clouds) are dropped
and counted: the service refuses non-finite points.

A depth image becomes a cloud with :func:`cloud_from_depth` (camera optical frame: x
right, y down, z forward), which keeps the pixel of each point so that a 2-D instance
mask becomes a request's ``target.indices``. Every failure is a ``ValueError``
that names the file and says what is wrong.
"""
from __future__ import annotations

import io as _io
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np

PathLike = Union[str, Path]

TEXT_SUFFIXES = (".xyz", ".txt", ".csv", ".pts", ".asc")


@dataclass
class CloudFile:
    """A cloud read from a file.

    Attributes
    ----------
    points : (M, 3) float32, the file's frame, finite rows only
    format : what was read, e.g. ``"ply/binary_little_endian"``, ``"pcd/ascii"``, ``"npy"``
    total : rows in the file, before dropping
    dropped : rows dropped for a NaN or Inf coordinate
    rows : (M,) int64, the file row of each point (None: every row kept, in order)
    """

    points: np.ndarray
    format: str
    total: int
    dropped: int
    rows: Optional[np.ndarray] = None

    def indices_of_rows(self, file_rows) -> np.ndarray:
        """File row numbers (e.g. a target's indices written against the file) as indices
        into :attr:`points`; a dropped or missing row is a ``ValueError``."""
        r = np.asarray(file_rows, dtype=np.int64).reshape(-1)
        if self.rows is None:
            bad = r[(r < 0) | (r >= len(self.points))]
            if len(bad):
                raise ValueError(f"row {int(bad[0])} is not in the cloud ({self.total} rows)")
            return r
        pos = np.searchsorted(self.rows, r)
        ok = (pos < len(self.rows)) & (self.rows[np.minimum(pos, len(self.rows) - 1)] == r)
        if not ok.all():
            raise ValueError(f"row {int(r[~ok][0])} is not in the cloud: out of range or "
                             "dropped for a NaN/Inf coordinate")
        return pos

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        """``np.asarray(cloud)`` is ``cloud.points``: a ``CloudFile`` goes straight to
        ``GraspClient.plan`` and the gRPC client."""
        return np.asarray(self.points, dtype=dtype)

    def __len__(self) -> int:
        return len(self.points)


def read_cloud(path: PathLike) -> np.ndarray:
    """The finite points of a cloud file as ``(M, 3) float32``; see the module docstring."""
    return load_cloud(path).points


def load_cloud(path: PathLike) -> CloudFile:
    """Read a PLY, PCD, NPY or text cloud; the format comes from the suffix, else the
    file's first bytes. Raises ``ValueError`` naming the file and the problem."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, not a cloud file") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror or exc})") from None
    kind = _detect(path, data)
    reader = {"ply": _read_ply, "pcd": _read_pcd, "npy": _read_npy, "text": _read_text}[kind]
    try:
        xyz, fmt = reader(data)
    except _Bad as exc:
        raise ValueError(f"{path}: {exc}") from None
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(xyz).all(axis=1)
    points = np.ascontiguousarray(xyz[finite], dtype=np.float32)
    # A finite float64 can still overflow float32 (a corrupt file, wrong units).
    if not np.isfinite(points).all():
        raise ValueError(f"{path}: coordinates overflow float32 (|value| > 3.4e38); "
                         "is this really a cloud in metres?")
    dropped = int((~finite).sum())
    return CloudFile(points=points, format=fmt, total=len(xyz), dropped=dropped,
                     rows=np.nonzero(finite)[0] if dropped else None)


class _Bad(Exception):
    """A format problem; ``load_cloud`` adds the file name."""


def _detect(path: Path, data: bytes) -> str:
    suffix = path.suffix.lower()
    if suffix == ".ply":
        return "ply"
    if suffix == ".pcd":
        return "pcd"
    if suffix == ".npy":
        return "npy"
    if suffix in TEXT_SUFFIXES:
        return "text"
    head = data[:256]
    if head.startswith(b"ply") and head[3:4] in (b"\n", b"\r"):
        return "ply"
    if head.startswith(b"\x93NUMPY"):
        return "npy"
    if re.match(rb"\s*(#[^\n]*\n\s*)*(VERSION|FIELDS)\b", head):
        return "pcd"
    if suffix == ".npz":
        raise ValueError(f"{path}: .npz archives are not read; save one array with "
                         "np.save('cloud.npy', points)")
    try:
        head.decode("ascii")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: unknown cloud format (suffix {suffix or '(none)'!r}); "
                         "use .ply, .pcd, .npy, .xyz, .txt or .csv") from None
    return "text"


# --------------------------------------------------------------------------- PLY
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class _PlyProp:
    name: str
    dtype: str  # numpy type code without byte order
    list_count: str | None = None  # type of the count of a list property


@dataclass
class _PlyElement:
    name: str
    count: int
    props: list[_PlyProp]


def _header_end(data: bytes, marker: bytes) -> int:
    m = re.search(rb"(^|\n)" + marker + rb"[^\n]*\n", data[:1 << 20])
    return -1 if m is None else m.end()


def _read_ply(data: bytes):
    if not data.startswith(b"ply"):
        raise _Bad("not a PLY file (it does not start with 'ply')")
    end = _header_end(data, rb"end_header")
    if end < 0:
        raise _Bad("PLY header has no 'end_header' line")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt, elements = None, []
    for lineno, raw in enumerate(header[1:-1], start=2):
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        key = words[0]
        if key == "format":
            if len(words) < 2 or words[1] not in _PLY_FORMATS:
                raise _Bad(f"PLY header line {lineno}: unknown format {raw.strip()!r}; "
                           f"expected one of {', '.join(_PLY_FORMATS)}")
            fmt = words[1]
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise _Bad(f"PLY header line {lineno}: expected 'element NAME COUNT', "
                           f"got {raw.strip()!r}")
            elements.append(_PlyElement(words[1], int(words[2]), []))
        elif key == "property":
            if not elements:
                raise _Bad(f"PLY header line {lineno}: property before any element")
            if len(words) == 5 and words[1] == "list":
                types, name = words[2:4], words[4]
            elif len(words) == 3:
                types, name = [words[1]], words[2]
            else:
                raise _Bad(f"PLY header line {lineno}: malformed property {raw.strip()!r}")
            unknown = [t for t in types if t not in _PLY_TYPES]
            if unknown:
                raise _Bad(f"PLY header line {lineno}: unknown property type {unknown[0]!r}")
            if len(types) == 2:
                elements[-1].props.append(_PlyProp(name, _PLY_TYPES[types[1]],
                                                   _PLY_TYPES[types[0]]))
            else:
                elements[-1].props.append(_PlyProp(name, _PLY_TYPES[types[0]]))
        else:
            raise _Bad(f"PLY header line {lineno}: unexpected {raw.strip()!r}")
    if fmt is None:
        raise _Bad("PLY header has no 'format' line")
    vertex = next((e for e in elements if e.name == "vertex"), None)
    if vertex is None:
        names = ", ".join(e.name for e in elements) or "none"
        raise _Bad(f"PLY file has no 'vertex' element (elements: {names})")
    names = [p.name for p in vertex.props]
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise _Bad(f"PLY vertex element lacks {', '.join(missing)} "
                   f"(properties: {', '.join(names) or 'none'})")
    for p in vertex.props:
        if p.name in "xyz" and p.list_count is not None:
            raise _Bad(f"PLY vertex property {p.name!r} is a list, expected a scalar")
    body = data[end:]
    if fmt == "ascii":
        return _ply_ascii(body, elements, vertex), "ply/ascii"
    return _ply_binary(body, elements, vertex, _PLY_FORMATS[fmt]), f"ply/{fmt}"


def _ply_ascii(body: bytes, elements: list[_PlyElement], vertex: _PlyElement) -> np.ndarray:
    lines = [ln for ln in body.decode("ascii", errors="replace").splitlines() if ln.strip()]
    start = 0
    for e in elements:
        if e is vertex:
            break
        start += e.count
    rows = lines[start:start + vertex.count]
    if len(rows) < vertex.count:
        raise _Bad(f"PLY header declares {vertex.count} vertices, the file ends after "
                   f"{len(rows)}")
    cols = [[p.name for p in vertex.props].index(c) for c in "xyz"]
    if all(p.list_count is None for p in vertex.props):
        width = len(vertex.props)
        split = [r.split() for r in rows]
        bad = next((i for i, r in enumerate(split) if len(r) != width), None)
        if bad is not None:
            raise _Bad(f"PLY vertex {bad} has {len(split[bad])} values, the header "
                       f"declares {width} properties")
        try:
            table = np.array(split, dtype=np.float64).reshape(vertex.count, width)
        except ValueError as exc:
            raise _Bad(f"PLY vertex data is not numeric ({exc})") from None
        return table[:, cols]
    # A list property among the vertex properties: walk each row.
    out = np.empty((vertex.count, 3))
    for i, row in enumerate(rows):
        values, tokens, k = {}, row.split(), 0
        try:
            for p in vertex.props:
                if p.list_count is not None:
                    k += int(tokens[k]) + 1
                else:
                    values[p.name] = float(tokens[k])
                    k += 1
        except (IndexError, ValueError):
            raise _Bad(f"PLY vertex {i} is malformed: {row.strip()!r}") from None
        out[i] = [values["x"], values["y"], values["z"]]
    return out


def _ply_binary(body: bytes, elements: list[_PlyElement], vertex: _PlyElement,
                order: str) -> np.ndarray:
    offset = 0
    for e in elements:
        if e is vertex:
            break
        offset = _skip_binary(body, offset, e, order)
    if all(p.list_count is None for p in vertex.props):
        dtype = np.dtype([(f"p{i}", order + p.dtype) for i, p in enumerate(vertex.props)])
        need = dtype.itemsize * vertex.count
        if len(body) - offset < need:
            have = (len(body) - offset) // max(dtype.itemsize, 1)
            raise _Bad(f"PLY header declares {vertex.count} vertices, the file ends after "
                       f"{have} (truncated?)")
        table = np.frombuffer(body, dtype=dtype, count=vertex.count, offset=offset)
        names = [p.name for p in vertex.props]
        return np.stack([table[f"p{names.index(c)}"].astype(np.float64) for c in "xyz"], 1)
    out = np.empty((vertex.count, 3))
    for i in range(vertex.count):
        values = {}
        for p in vertex.props:
            offset, v = _read_prop(body, offset, p, order, i)
            values[p.name] = v
        out[i] = [values["x"], values["y"], values["z"]]
    return out


def _read_prop(body: bytes, offset: int, p: _PlyProp, order: str, row: int):
    try:
        if p.list_count is None:
            v = np.frombuffer(body, order + p.dtype, 1, offset)[0]
            return offset + np.dtype(p.dtype).itemsize, float(v)
        n = int(np.frombuffer(body, order + p.list_count, 1, offset)[0])
        return offset + np.dtype(p.list_count).itemsize + n * np.dtype(p.dtype).itemsize, None
    except ValueError:
        raise _Bad(f"PLY data ends inside row {row} (truncated?)") from None


def _skip_binary(body: bytes, offset: int, e: _PlyElement, order: str) -> int:
    if all(p.list_count is None for p in e.props):
        return offset + e.count * sum(np.dtype(p.dtype).itemsize for p in e.props)
    for i in range(e.count):
        for p in e.props:
            offset, _ = _read_prop(body, offset, p, order, i)
    return offset


def write_ply(path: PathLike, points: np.ndarray) -> Path:
    """Write ``points (M, 3)`` as a binary little-endian PLY of float32 x, y, z."""
    pts = _as_cloud(points)
    header = ("ply\nformat binary_little_endian 1.0\ncomment written by igsf client.io\n"
              f"element vertex {len(pts)}\nproperty float x\nproperty float y\n"
              "property float z\nend_header\n")
    path = Path(path)
    path.write_bytes(header.encode("ascii") + pts.astype("<f4").tobytes())
    return path


# --------------------------------------------------------------------------- PCD
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT",
             "POINTS", "DATA")
PCD_COMPRESSED_HINT = (
    "DATA binary_compressed is not supported; convert the file to binary first, e.g. "
    "`pcl_convert_pcd_ascii_binary in.pcd out.pcd 1` (PCL) or, in Python with Open3D, "
    "o3d.io.write_point_cloud('out.pcd', o3d.io.read_point_cloud('in.pcd'), "
    "compressed=False)")


def _read_pcd(data: bytes):
    end = _header_end(data, rb"DATA")
    if end < 0:
        raise _Bad("PCD header has no 'DATA' line (is this a PCD file?)")
    head: dict[str, list[str]] = {}
    for raw in data[:end].decode("ascii", errors="replace").splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        key, *vals = line.split()
        if key.upper() not in _PCD_KEYS:
            raise _Bad(f"PCD header: unexpected line {raw.strip()!r}")
        head[key.upper()] = vals
    for key in ("FIELDS", "SIZE", "TYPE", "DATA"):
        if not head.get(key):
            raise _Bad(f"PCD header has no {key} line")
    fields, sizes, types = head["FIELDS"], head["SIZE"], [t.upper() for t in head["TYPE"]]
    counts = head.get("COUNT") or ["1"] * len(fields)
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise _Bad(f"PCD header: FIELDS ({len(fields)}), SIZE ({len(sizes)}), TYPE "
                   f"({len(types)}) and COUNT ({len(counts)}) disagree in length")
    try:
        sizes_i, counts_i = [int(s) for s in sizes], [int(c) for c in counts]
        if "POINTS" in head:
            n = int(head["POINTS"][0])
        else:
            n = int(head["WIDTH"][0]) * int(head.get("HEIGHT", ["1"])[0])
    except (ValueError, KeyError, IndexError):
        raise _Bad("PCD header: SIZE, COUNT, POINTS, WIDTH and HEIGHT must be integers") from None
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise _Bad(f"PCD file lacks field {', '.join(missing)} (fields: {', '.join(fields)})")
    mode = head["DATA"][0].lower()
    body = data[end:]
    if mode == "binary_compressed":
        raise _Bad(PCD_COMPRESSED_HINT)
    if mode == "ascii":
        width = sum(counts_i)
        tokens = body.decode("ascii", errors="replace").split()
        if len(tokens) < n * width:
            raise _Bad(f"PCD header declares {n} points of {width} values, the file has "
                       f"{len(tokens)} values (truncated?)")
        try:
            table = np.array(tokens[:n * width], dtype=np.float64).reshape(n, width)
        except ValueError as exc:
            raise _Bad(f"PCD ascii data is not numeric ({exc})") from None
        starts = np.cumsum([0] + counts_i)
        return table[:, [starts[fields.index(c)] for c in "xyz"]], "pcd/ascii"
    if mode != "binary":
        raise _Bad(f"PCD DATA {mode!r} is unknown; expected ascii or binary")
    dtype_fields = []
    columns = zip(fields, sizes_i, types, counts_i, strict=True)
    for i, (name, size, kind, count) in enumerate(columns):
        if kind not in "IUF" or size not in (1, 2, 4, 8) or (kind == "F" and size < 4):
            raise _Bad(f"PCD field {name!r}: unsupported TYPE {kind} SIZE {size}")
        code = "<" + kind.replace("I", "i").replace("U", "u").replace("F", "f") + str(size)
        # Several `_` padding fields are legal in PCD; numpy needs unique names.
        key = name if name in "xyz" else f"f{i}"
        dtype_fields.append((key, code) if count == 1 else (key, code, (count,)))
    dtype = np.dtype(dtype_fields)
    if len(body) < dtype.itemsize * n:
        raise _Bad(f"PCD header declares {n} points of {dtype.itemsize} bytes, the data has "
                   f"{len(body)} bytes (truncated?)")
    table = np.frombuffer(body, dtype=dtype, count=n)
    cols = [table[c].reshape(n, -1)[:, 0].astype(np.float64) for c in "xyz"]
    return np.stack(cols, 1), "pcd/binary"


def write_pcd(path: PathLike, points: np.ndarray, binary: bool = True) -> Path:
    """Write ``points (M, 3)`` as a PCD v0.7 file of float32 x, y, z (``DATA binary`` or
    ``DATA ascii``)."""
    pts = _as_cloud(points)
    header = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
              "SIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
              f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\n"
              f"DATA {'binary' if binary else 'ascii'}\n").encode("ascii")
    if binary:
        body = pts.astype("<f4").tobytes()
    else:
        # %.9g round-trips float32 exactly.
        body = "".join(f"{x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in pts.tolist()).encode()
    path = Path(path)
    path.write_bytes(header + body)
    return path


# --------------------------------------------------------------------------- NPY
def _read_npy(data: bytes):
    try:
        arr = np.load(_io.BytesIO(data), allow_pickle=False)
    except ValueError as exc:
        raise _Bad(f"cannot load as .npy ({exc})") from None
    if not isinstance(arr, np.ndarray):
        raise _Bad("not a single .npy array")
    if arr.dtype.names:
        missing = [c for c in "xyz" if c not in arr.dtype.names]
        if missing:
            raise _Bad(f"structured array lacks field {', '.join(missing)} "
                       f"(fields: {', '.join(arr.dtype.names)})")
        return np.stack([arr[c].reshape(-1).astype(np.float64) for c in "xyz"], 1), "npy"
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise _Bad(f"array has shape {arr.shape}, expected (M, 3) or (M, K >= 3)")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise _Bad(f"array has dtype {arr.dtype}, expected floats or integers")
    return arr[:, :3].astype(np.float64), "npy"


# --------------------------------------------------------------------------- text
def _read_text(data: bytes):
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise _Bad("not a text file (not UTF-8); use .ply, .pcd or .npy for binary clouds") \
            from None
    cols, rows, first = [0, 1, 2], [], True
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.replace(",", " ").replace(";", " ").split()
        if first:
            first = False
            if not _numeric(tokens[0]):
                # A header row: "x,y,z,intensity", "intensity x y z", "//X,Y,Z,R,G,B".
                names = [t.lower().lstrip("/") for t in tokens]
                if all(c in names for c in "xyz"):
                    cols = [names.index(c) for c in "xyz"]
                continue
            if len(tokens) == 1 and tokens[0].isdigit():
                continue  # a point count first line (Leica .pts)
        if len(tokens) <= max(cols):
            raise _Bad(f"line {lineno} has {len(tokens)} values, expected at least "
                       f"{max(cols) + 1} (x y z): {raw.strip()!r}")
        try:
            rows.append([float(tokens[c]) for c in cols])
        except ValueError:
            raise _Bad(f"line {lineno} is not numeric: {raw.strip()!r}") from None
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3), "text"


def _numeric(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def _as_cloud(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (M, 3), got {pts.shape}")
    return pts



@dataclass
class DepthCloud:
    """A cloud from a depth image (:func:`cloud_from_depth`).

    points : (M, 3) float32, camera optical frame (x right, y down, z forward), metres
    pixels : (M, 2) int64, the ``(row, col)`` of each point
    index : (H, W) int64, the point of each pixel, -1 where there is none (no depth,
        skipped by the stride)
    target : (T,) int64, the indices of the points in the target mask or pixel box, or
        None when neither was given: ``target.indices`` of a request
    """

    points: np.ndarray
    pixels: np.ndarray
    index: np.ndarray
    target: Optional[np.ndarray] = None

    def indices_in(self, mask: np.ndarray) -> np.ndarray:
        """The points whose pixels are set in the 2-D ``mask (H, W)``, ascending."""
        m = np.asarray(mask, dtype=bool)
        if m.shape != self.index.shape:
            raise ValueError(f"mask of shape {m.shape} for a depth image of "
                             f"{self.index.shape}")
        idx = self.index[m]
        return np.sort(idx[idx >= 0])


def cloud_from_depth(depth: np.ndarray, K: np.ndarray, *, depth_scale: float = 1.0,
                     mask: Optional[np.ndarray] = None,
                     box: Optional[tuple[int, int, int, int]] = None, stride: int = 1,
                     max_depth: Optional[float] = None) -> DepthCloud:
    """Back-project ``depth (H, W)`` with the pinhole intrinsics ``K (3, 3)``.

    ``depth * depth_scale`` is metres (``0.001`` for a uint16 image in millimetres); a
    pixel of 0, NaN or Inf depth (or beyond ``max_depth`` m) has no point. ``stride``
    keeps every ``stride``-th row and column. ``mask (H, W)`` (an instance mask) or
    ``box = (col0, row0, col1, row1)`` (pixels, the end exclusive) names the target, whose
    points' indices come back as :attr:`DepthCloud.target`.
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth must be an (H, W) image, got shape {d.shape}")
    k = np.asarray(K, dtype=np.float64)
    if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError("K must be a finite (3, 3) pinhole matrix with fx, fy > 0")
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise ValueError(f"depth_scale must be > 0, got {depth_scale}")
    if int(stride) < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if mask is not None and box is not None:
        raise ValueError("give a target mask or a pixel box, not both")
    h, w = d.shape
    z = d.astype(np.float64) * depth_scale
    valid = np.isfinite(z) & (z > 0)
    if max_depth is not None:
        valid &= z <= max_depth
    keep = np.zeros_like(valid)
    keep[::int(stride), ::int(stride)] = True
    valid &= keep
    rows, cols = np.nonzero(valid)  # row-major: the cloud's order
    zz = z[rows, cols]
    fx, fy, cx, cy, skew = k[0, 0], k[1, 1], k[0, 2], k[1, 2], k[0, 1]
    y = (rows - cy) / fy * zz
    x = ((cols - cx) - skew * (rows - cy) / fy) / fx * zz
    index = np.full((h, w), -1, dtype=np.int64)
    index[rows, cols] = np.arange(len(rows))
    out = DepthCloud(points=np.stack([x, y, zz], 1).astype(np.float32),
                     pixels=np.stack([rows, cols], 1).astype(np.int64), index=index)
    if mask is not None:
        out.target = out.indices_in(mask)
    elif box is not None:
        c0, r0, c1, r1 = (int(v) for v in box)
        m = np.zeros((h, w), dtype=bool)
        m[max(r0, 0):max(r1, 0), max(c0, 0):max(c1, 0)] = True
        out.target = out.indices_in(m)
    return out
