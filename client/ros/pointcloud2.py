"""``sensor_msgs/PointCloud2`` in numpy: the message's own layout decoded, and simple
clouds encoded. No ROS, no rosbags: a message is anything with the message's attributes
(a ``rosbags`` message, an ``mcap_ros2`` decoded one, a ``SimpleNamespace``).

The layout a message states and what is read of it:

- ``fields``: ``name``, ``offset`` (bytes into a point), ``datatype`` (1-8: INT8, UINT8,
  INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64) and ``count``; fields may leave gaps
  (padding) and come in any order. Only ``x``, ``y``, ``z`` are needed, of any datatype
  (integers are taken as metres, as they are).
- ``point_step`` bytes a point, ``row_step`` bytes a row (``>= width * point_step``: a
  row may end in padding), ``height`` rows of ``width`` points; ``height > 1`` is an
  organised cloud (an image's pixels, row-major), ``height == 1`` an unorganised one.
- ``is_bigendian``: the byte order of every field.

Points with a NaN or Inf coordinate (the invalid pixels of an organised cloud) are
dropped; :class:`RosCloud` keeps, for each kept point, its flat index in the message
(``row * width + column``), so that indices written against the message (a target's
pixels) still find their points.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Optional, Sequence

import numpy as np

from ..io import CloudFile
from . import RosInputError

#: PointField datatype -> (numpy code, ROS name).
DATATYPES: dict[int, tuple[str, str]] = {
    1: ("i1", "INT8"), 2: ("u1", "UINT8"), 3: ("i2", "INT16"), 4: ("u2", "UINT16"),
    5: ("i4", "INT32"), 6: ("u4", "UINT32"), 7: ("f4", "FLOAT32"), 8: ("f8", "FLOAT64"),
}
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)


@dataclass(frozen=True)
class Field:
    """One ``sensor_msgs/PointField``."""

    name: str
    offset: int
    datatype: int
    count: int = 1

    @property
    def size(self) -> int:
        """Bytes of the field in a point (0 for an unknown datatype)."""
        code = DATATYPES.get(self.datatype)
        return 0 if code is None else np.dtype(code[0]).itemsize * max(self.count, 1)


@dataclass
class RosCloud(CloudFile):
    """A cloud decoded from one ``PointCloud2`` message.

    Attributes (beyond :class:`client.io.CloudFile`'s)
    ----------
    points : (M, 3) float32, the message's ``frame_id``, finite points only
    rows : (M,) int64, the flat index in the message (``row * width + column``) of each
        point (None: every point kept, in order); :attr:`index` is never None
    frame_id : the message's ``header.frame_id``
    stamp : ``(sec, nanosec)`` of ``header.stamp``
    height, width : the message's grid (``height == 1``: unorganised)
    fields : the names of the message's fields, in its order
    topic, position, count : where it came from: the topic, which of its messages
        (0-based) and how many it has (None when decoded from a bare message)
    """

    frame_id: str = ""
    stamp: tuple[int, int] = (0, 0)
    height: int = 1
    width: int = 0
    fields: tuple[str, ...] = ()
    topic: Optional[str] = None
    position: Optional[int] = None
    count: Optional[int] = None

    @property
    def index(self) -> np.ndarray:
        """``(M,) int64``: the message's flat index of each point of :attr:`points`."""
        return np.arange(len(self.points), dtype=np.int64) if self.rows is None else self.rows

    @property
    def stamp_ns(self) -> int:
        return int(self.stamp[0]) * 1_000_000_000 + int(self.stamp[1])


def fields_of(msg: Any) -> list[Field]:
    """The message's fields as :class:`Field` records, in the message's order."""
    return [Field(str(f.name), int(f.offset), int(f.datatype), int(f.count))
            for f in msg.fields]


def _layout(msg: Any) -> tuple[int, int, int, int, bytes]:
    h, w = int(msg.height), int(msg.width)
    step, row = int(msg.point_step), int(msg.row_step)
    data = msg.data
    data = data.tobytes() if isinstance(data, np.ndarray) else bytes(data)
    if h < 0 or w < 0:
        raise RosInputError(f"the message's grid is {h} x {w}")
    if h * w == 0:
        raise RosInputError(f"the message holds no points (height {h}, width {w})")
    if step <= 0:
        raise RosInputError(f"point_step is {step}; it must be > 0")
    if row < w * step:
        raise RosInputError(f"row_step {row} is less than width x point_step "
                            f"({w} x {step} = {w * step})")
    need = (h - 1) * row + w * step
    if len(data) < need:
        raise RosInputError(f"data holds {len(data)} bytes; the layout (height {h}, "
                            f"row_step {row}, width {w}, point_step {step}) needs {need}")
    return h, w, step, row, data


def field_arrays(msg: Any, names: Optional[Iterable[str]] = None) -> dict[str, np.ndarray]:
    """The named fields (default: all) of every point, row-major over the grid.

    Shapes: ``(height * width,)`` for a field of count 1, ``(height * width, count)``
    otherwise; native byte order, the field's own datatype.
    """
    h, w, step, row, data = _layout(msg)
    by_name = {f.name: f for f in fields_of(msg)}
    wanted = list(by_name) if names is None else list(names)
    missing = [n for n in wanted if n not in by_name]
    if missing:
        raise RosInputError(f"the message has no {'/'.join(missing)} field"
                            f"{'s' if len(missing) > 1 else ''} (its fields: "
                            f"{', '.join(by_name) or 'none'})")
    order = ">" if bool(msg.is_bigendian) else "<"
    formats, offsets = [], []
    for n in wanted:
        f = by_name[n]
        if f.datatype not in DATATYPES:
            raise RosInputError(f"field {n!r} has datatype {f.datatype}, not one of 1-8 "
                                "(INT8 .. FLOAT64)")
        if f.count < 1:
            raise RosInputError(f"field {n!r} has count {f.count}; it must be >= 1")
        if f.offset < 0 or f.offset + f.size > step:
            raise RosInputError(f"field {n!r} (offset {f.offset}, {f.size} bytes) does not "
                                f"fit in point_step {step}")
        code = order + DATATYPES[f.datatype][0]
        formats.append(code if f.count == 1 else (code, (f.count,)))
        offsets.append(f.offset)
    dtype = np.dtype({"names": wanted, "formats": formats, "offsets": offsets,
                      "itemsize": step})
    raw = np.frombuffer(data, dtype=np.uint8)
    if row == w * step:
        flat = raw[:h * row]
    else:  # each row ends in padding: keep each row's points only
        flat = np.lib.stride_tricks.as_strided(raw, shape=(h, w * step),
                                               strides=(row, 1), writeable=False)
        flat = np.ascontiguousarray(flat).reshape(-1)
    pts = flat.view(dtype)
    return {n: pts[n].astype(pts[n].dtype.newbyteorder("=")) for n in wanted}


def decode(msg: Any, *, topic: Optional[str] = None, position: Optional[int] = None,
           count: Optional[int] = None, source: str = "PointCloud2") -> RosCloud:
    """The message as a :class:`RosCloud`: finite points, the index map, frame and stamp.
    Raises :class:`client.ros.RosInputError` (one line) for a layout it cannot read."""
    cols = field_arrays(msg, ("x", "y", "z"))
    xyz = np.stack([np.asarray(cols[n], dtype=np.float64).reshape(len(cols[n]), -1)[:, 0]
                    for n in ("x", "y", "z")], axis=1)
    finite = np.isfinite(xyz).all(axis=1)
    points = np.ascontiguousarray(xyz[finite], dtype=np.float32)
    if not np.isfinite(points).all():
        raise RosInputError("coordinates overflow float32 (|value| > 3.4e38); is this "
                            "really a cloud in metres?")
    dropped = int((~finite).sum())
    h, w = int(msg.height), int(msg.width)
    stamp = msg.header.stamp
    grid = f"organised {h} x {w}" if h > 1 else f"{w} points"
    return RosCloud(points=points, format=f"{source}, {grid}", total=h * w, dropped=dropped,
                    rows=np.nonzero(finite)[0].astype(np.int64) if dropped else None,
                    frame_id=str(msg.header.frame_id),
                    stamp=(int(stamp.sec), int(getattr(stamp, "nanosec", 0))),
                    height=h, width=w, fields=tuple(f.name for f in fields_of(msg)),
                    topic=topic, position=position, count=count)


def encode(points: np.ndarray, *, frame_id: str, stamp: tuple[int, int] = (0, 0),
           extra: Optional[Mapping[str, np.ndarray]] = None,
           rgb: Optional[np.ndarray] = None) -> dict:
    """An unorganised ``sensor_msgs/msg/PointCloud2`` as a plain mapping (what
    ``mcap_ros2``'s writer serialises): float32 ``x``, ``y``, ``z``, then each ``extra``
    field as float32, then ``rgb`` (``(M, 3)`` in [0, 1]) packed the PCL way, a
    float32 whose bytes are the uint32 ``0x00RRGGBB``; little-endian, dense.

    Shapes: points (M, 3), each extra (M,), rgb (M, 3); the cloud's frame.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    m = len(pts)
    names: list[str] = ["x", "y", "z"]
    cols: list[np.ndarray] = [pts[:, 0], pts[:, 1], pts[:, 2]]
    for name, values in (extra or {}).items():
        names.append(name)
        cols.append(np.asarray(values, dtype=np.float32).reshape(m))
    if rgb is not None:
        c = np.clip(np.round(np.asarray(rgb, dtype=np.float64).reshape(m, 3) * 255), 0, 255)
        c = c.astype(np.uint32)
        names.append("rgb")
        cols.append(((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).view(np.float32))
    table = np.stack(cols, axis=1).astype("<f4")
    step = 4 * len(names)
    return {
        "header": header(frame_id, stamp),
        "height": 1, "width": m,
        "fields": [{"name": n, "offset": 4 * i, "datatype": FLOAT32, "count": 1}
                   for i, n in enumerate(names)],
        "is_bigendian": False, "point_step": step, "row_step": step * m,
        "data": table.tobytes(), "is_dense": True,
    }


def header(frame_id: str, stamp: Sequence[int]) -> dict:
    """A ``std_msgs/msg/Header`` mapping (ROS 2: no ``seq``)."""
    return {"stamp": {"sec": int(stamp[0]), "nanosec": int(stamp[1])},
            "frame_id": str(frame_id)}
