"""``sensor_msgs/PointCloud2`` messages from recordings, with ``rosbags`` (pure Python).

    from client.ros.bag import read_cloud
    cloud = read_cloud("run.bag", "/camera/depth/points", index=3)   # ROS 1
    cloud = read_cloud("run_0/", "/points", stamp_ns=1700000000_250000000)  # ROS 2 bag
    cloud.points, cloud.frame_id, cloud.stamp, cloud.index

What opens: a ROS 1 bag (``*.bag``), a ROS 2 bag folder (``metadata.yaml`` with sqlite3
or MCAP storage; the folder or its ``metadata.yaml``), a single ``*.db3`` or ``*.mcap``
file (a plain MCAP file with ROS 2 ``cdr`` messages, as Foxglove and ``ros2 bag`` write).
The message is picked by its position on the topic (``index``, 0-based, negative from
the end) or by the header stamp nearest ``stamp_ns``; the default is the first.
Message definitions come from the recording; bags that carry none are read with the
ROS 2 Humble definitions (``sensor_msgs/PointCloud2`` has not changed since).
"""
from __future__ import annotations

from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Optional, Union

from . import RosInputError, need
from .pointcloud2 import RosCloud, decode

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
RECORDING_SUFFIXES = (".bag", ".mcap", ".db3")


def is_recording(path: Union[str, Path]) -> bool:
    """Whether ``path`` looks like a recording this module reads (by name, or a folder)."""
    p = Path(path)
    return (p.suffix.lower() in RECORDING_SUFFIXES or p.name == "metadata.yaml"
            or (p.is_dir() and (p / "metadata.yaml").is_file()))


def parse_stamp(text: str) -> int:
    """``"1700000000.25"`` (seconds, exact decimal) -> nanoseconds; ValueError if not."""
    try:
        sec = Decimal(text.strip())
    except InvalidOperation:
        raise ValueError(f"{text!r} is not a time in seconds (e.g. 1700000000.25)") from None
    if not sec.is_finite() or sec < 0:
        raise ValueError(f"{text!r} is not a time in seconds >= 0")
    return int(sec * 1_000_000_000)


def _open(path: Path):
    highlevel = need("rosbags.highlevel", "reading ROS bags and MCAP files")
    typesys = need("rosbags.typesys", "reading ROS bags and MCAP files")
    if path.name == "metadata.yaml":
        path = path.parent
    if not path.exists():
        raise RosInputError(f"{path}: no such file or folder")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise RosInputError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
    if not path.is_dir() and path.suffix.lower() not in RECORDING_SUFFIXES:
        raise RosInputError(f"{path}: not a recording (.bag, .mcap, .db3 or a ROS 2 bag "
                            "folder)")
    try:
        reader = highlevel.AnyReader(
            [path], default_typestore=typesys.get_typestore(typesys.Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags' own errors, a corrupt or foreign file
        raise RosInputError(f"{path}: cannot open as a recording ({_one_line(exc)})") \
            from None
    return reader


def _one_line(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def topics(path: Union[str, Path]) -> dict[str, tuple[Optional[str], int]]:
    """Every topic of the recording: ``{topic: (message type, message count)}``."""
    reader = _open(Path(path))
    try:
        return {t: (info.msgtype, info.msgcount) for t, info in reader.topics.items()}
    finally:
        reader.close()


def _pick_topic(path: Path, all_topics: dict, topic: Optional[str]) -> str:
    clouds = sorted(t for t, (typ, _) in all_topics.items() if typ == POINTCLOUD2)
    listed = ", ".join(clouds) if clouds else "none"
    if topic is None:
        if len(clouds) == 1:
            return clouds[0]
        raise RosInputError(f"{path}: give --topic; PointCloud2 topics: {listed}")
    if topic not in all_topics:
        near = [t for t in all_topics if t.rstrip("/") == topic.rstrip("/")
                or t == "/" + topic.lstrip("/")]
        hint = f" (did you mean {near[0]}?)" if near else ""
        raise RosInputError(f"{path}: no topic {topic}{hint}; PointCloud2 topics: {listed}")
    typ = all_topics[topic][0]
    if typ != POINTCLOUD2:
        raise RosInputError(f"{path}: topic {topic} carries {typ}, not {POINTCLOUD2}; "
                            f"PointCloud2 topics: {listed}")
    return topic


def read_cloud(path: Union[str, Path], topic: Optional[str] = None, *,
               index: Optional[int] = None, stamp_ns: Optional[int] = None) -> RosCloud:
    """One ``PointCloud2`` of ``topic`` (None: the recording's only PointCloud2 topic),
    decoded (:func:`client.ros.pointcloud2.decode`). ``index``: its position on the
    topic, 0-based, negative from the end; ``stamp_ns``: the message whose header stamp
    is nearest. Raises :class:`client.ros.RosInputError` with a one-line reason."""
    if index is not None and stamp_ns is not None:
        raise RosInputError("give an index or a stamp, not both")
    path = Path(path)
    reader = _open(path)
    try:
        all_topics = {t: (info.msgtype, info.msgcount) for t, info in reader.topics.items()}
        topic = _pick_topic(path, all_topics, topic)
        conns = [c for c in reader.connections if c.topic == topic]
        n = sum(c.msgcount for c in conns)
        if n == 0:
            raise RosInputError(f"{path}: topic {topic} has no messages")
        kind = "ROS 1 bag" if not reader.is2 else (
            "MCAP" if path.suffix.lower() == ".mcap" else "ROS 2 bag")

        def deserialize(conn, raw):
            try:
                return reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                raise RosInputError(f"{path}: a message on {topic} does not deserialise "
                                    f"({_one_line(exc)})") from None

        if stamp_ns is None:
            want = 0 if index is None else index
            pos = want + n if want < 0 else want
            if not 0 <= pos < n:
                raise RosInputError(f"--index {want} is out of range: {topic} has {n} "
                                    f"message{'s' if n != 1 else ''} (0 to {n - 1}, or "
                                    f"-{n} to -1)")
            for i, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
                if i == pos:
                    msg = deserialize(conn, raw)
                    break
        else:
            best = None
            for i, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
                m = deserialize(conn, raw)
                s = m.header.stamp
                gap = abs(int(s.sec) * 1_000_000_000 + int(s.nanosec) - stamp_ns)
                if best is None or gap < best[0]:
                    best = (gap, i, m)
            _, pos, msg = best
        try:
            return decode(msg, topic=topic, position=pos, count=n,
                          source=f"{kind} {topic} message {pos} of {n}")
        except RosInputError as exc:
            raise RosInputError(f"{path}: {topic} message {pos}: {exc}") from None
    finally:
        reader.close()
