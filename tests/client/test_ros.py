"""ROS interop (issue 22): PointCloud2 from ROS 1 bags, ROS 2 bags (MCAP and sqlite3) and
MCAP files, written here with ``rosbags``; grasps as ROS message mappings; the MCAP
recording Foxglove opens; the one-line errors. No ROS installation anywhere."""
import functools
import json
import struct
from pathlib import Path
from types import SimpleNamespace

import httpx
import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("mcap")
pytest.importorskip("mcap_ros2")

from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from client import GraspClient, cli  # noqa: E402
from client.ros import RosInputError  # noqa: E402
from client.ros.bag import read_cloud, topics  # noqa: E402
from client.ros.pointcloud2 import decode, field_arrays  # noqa: E402
from client.ros.recording import TOPICS  # noqa: E402
from contract.schemas import GraspResponse  # noqa: E402

ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
PC2 = "sensor_msgs/msg/PointCloud2"
STAMP = (1_700_000_000, 250_000_000)

# PointField datatypes, written out here rather than taken from the code under test.
F32, F64, U16, I8 = 7, 8, 4, 1


def cylinder_grid(h=30, w=50, nan_every=7):
    """An organised (h, w) view of the front half of a 4 cm cylinder, 10 cm tall, with
    every ``nan_every``-th pixel invalid (NaN) and one Inf."""
    theta = np.linspace(-np.pi / 2, np.pi / 2, w)
    z = np.linspace(0.0, 0.10, h)
    tt, zz = np.meshgrid(theta, z)
    pts = np.stack([0.04 * np.cos(tt), 0.04 * np.sin(tt), zz], -1).reshape(-1, 3)
    pts += np.random.default_rng(0).normal(scale=5e-4, size=pts.shape)
    pts[::nan_every] = np.nan
    pts[min(3 * w + 1, len(pts) - 1), 1] = np.inf  # one Inf coordinate
    return pts.astype(np.float32)


def pack(values: dict, layout: list, point_step: int, width: int, height: int,
         row_step: int, big: bool) -> bytes:
    """Bytes of a PointCloud2 body, packed with ``struct`` point by point (independent
    of the numpy decoder under test). ``layout``: (name, offset, datatype)."""
    codes = {I8: "b", U16: "H", F32: "f", F64: "d"}
    order = ">" if big else "<"
    out = bytearray()
    for r in range(height):
        row = bytearray(row_step)
        for c in range(width):
            i = r * width + c
            for name, off, dt in layout:
                struct.pack_into(order + codes[dt], row, c * point_step + off,
                                 values[name][i])
        out += row
    return bytes(out)


LAYOUTS = {
    # x y z float32, a 4-byte pad, intensity; each row padded by 8 bytes; organised
    "padded": dict(layout=[("x", 0, F32), ("y", 4, F32), ("z", 8, F32),
                           ("intensity", 16, F32)], point_step=20, row_pad=8, big=False,
                   organised=True),
    # float64 coordinates, big-endian, a uint16 ring; unorganised
    "big_f64": dict(layout=[("ring", 0, U16), ("x", 8, F64), ("y", 16, F64),
                            ("z", 24, F64), ("intensity", 32, F32)], point_step=40,
                    row_pad=0, big=True, organised=False),
    # fields out of order, an int8 tag, float32; organised, little-endian, no padding
    "shuffled": dict(layout=[("intensity", 0, F32), ("z", 4, F32), ("tag", 8, I8),
                             ("x", 12, F32), ("y", 16, F32)], point_step=20, row_pad=0,
                     big=False, organised=True),
}


def cloud_message(store, pts, name="padded", frame="camera_depth_optical_frame",
                  stamp=STAMP, h=30, w=50, seq=None):
    spec = LAYOUTS[name]
    height, width = (h, w) if spec["organised"] else (1, h * w)
    n = height * width
    values = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2],
              "intensity": np.arange(n, dtype=np.float32) / 7.0,
              "ring": np.arange(n) % 16, "tag": (np.arange(n) % 200) - 100}
    step = spec["point_step"]
    row_step = width * step + spec["row_pad"]
    data = pack(values, spec["layout"], step, width, height, row_step, spec["big"])
    T = store.types
    fields = [T["sensor_msgs/msg/PointField"](name=nm, offset=off, datatype=dt, count=1)
              for nm, off, dt in spec["layout"]]
    time = T["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1])
    hdr = (T["std_msgs/msg/Header"](seq=seq or 0, stamp=time, frame_id=frame)
           if store is ROS1 else T["std_msgs/msg/Header"](stamp=time, frame_id=frame))
    msg = T[PC2](header=hdr, height=height, width=width, fields=fields,
                 is_bigendian=spec["big"], point_step=step, row_step=row_step,
                 data=np.frombuffer(data, dtype=np.uint8), is_dense=False)
    return msg, values


def string_message(store, text):
    return store.types["std_msgs/msg/String"](data=text)


def write_bag(path: Path, kind: str, messages):
    """A recording of ``messages``: [(topic, type, message, log time ns)]. ``kind``:
    ros1, ros2-mcap, ros2-sqlite3."""
    if kind == "ros1":
        writer, store, serialize = Writer1(path), ROS1, ROS1.serialize_ros1
    else:
        plugin = StoragePlugin.MCAP if kind == "ros2-mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
        store, serialize = ROS2, ROS2.serialize_cdr
    with writer as w:
        conns = {}
        for topic, typ, msg, t in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=store)
            w.write(conns[topic], t, serialize(msg, typ))
    return path


KINDS = {"ros1": "scan.bag", "ros2-mcap": "scan_mcap", "ros2-sqlite3": "scan_db3"}


def three_clouds_and_chatter(store, name):
    """Three clouds on /points (stamps 0.1 s apart, the middle one the cylinder) and a
    String topic."""
    pts = cylinder_grid()
    msgs = []
    for k in range(3):
        p = pts if k == 1 else pts + np.float32(0.5 * k)
        stamp = (STAMP[0], STAMP[1] + 100_000_000 * k)
        msg, _ = cloud_message(store, p, name, stamp=stamp, seq=k)
        msgs.append(("/points", PC2, msg, stamp[0] * 10**9 + stamp[1]))
    msgs.append(("/chatter", "std_msgs/msg/String", string_message(store, "hi"),
                 STAMP[0] * 10**9))
    return pts, msgs


@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_bag_round_trip(tmp_path, kind, layout):
    store = ROS1 if kind == "ros1" else ROS2
    pts, msgs = three_clouds_and_chatter(store, layout)
    path = write_bag(tmp_path / KINDS[kind], kind, msgs)
    assert topics(path)["/points"] == (PC2, 3)

    got = read_cloud(path, "/points", index=1)
    finite = np.isfinite(pts).all(1)
    np.testing.assert_array_equal(got.points, pts[finite])
    np.testing.assert_array_equal(got.index, np.flatnonzero(finite))
    np.testing.assert_array_equal(got.points, pts[got.index])
    assert got.dropped == (~finite).sum() and got.total == len(pts)
    assert got.frame_id == "camera_depth_optical_frame" and got.stamp == (STAMP[0], STAMP[1]
                                                                        + 100_000_000)
    assert (got.height, got.width) == ((30, 50) if LAYOUTS[layout]["organised"] else (1, 1500))
    assert (got.topic, got.position, got.count) == ("/points", 1, 3)
    # the other fields decode too, at their offsets and byte order
    msg, values = cloud_message(store, pts, layout)
    arrays = field_arrays(msg)
    np.testing.assert_array_equal(arrays["intensity"], values["intensity"])
    assert set(arrays) == {f for f, _, _ in LAYOUTS[layout]["layout"]}

    # picking by position from the end, and by the nearest header stamp
    last = read_cloud(path, "/points", index=-1)
    np.testing.assert_allclose(last.points, pts[finite] + 1.0)
    near = read_cloud(path, "/points", stamp_ns=STAMP[0] * 10**9 + STAMP[1] + 140_000_000)
    assert near.position == 1
    # one PointCloud2 topic: found without --topic
    assert read_cloud(path).position == 0


def test_plain_mcap_file_of_a_ros2_bag(tmp_path):
    pts, msgs = three_clouds_and_chatter(ROS2, "padded")
    bag = write_bag(tmp_path / "b", "ros2-mcap", msgs)
    (inner,) = bag.glob("*.mcap")
    got = read_cloud(inner, "/points", index=1)
    np.testing.assert_array_equal(got.points, pts[np.isfinite(pts).all(1)])
    assert "MCAP" in got.format
    assert read_cloud(bag / "metadata.yaml", "/points", index=1).count == 3


def test_an_organised_cloud_keeps_its_pixel_index():
    """Flat index = row * width + column; a kept point's pixel is the written one."""
    pts = cylinder_grid(h=4, w=5, nan_every=3)
    msg, _ = cloud_message(ROS2, pts, "padded", h=4, w=5)
    got = decode(msg)
    assert got.format.endswith("organised 4 x 5")
    r, c = np.divmod(got.index, 5)
    np.testing.assert_array_equal(got.points, pts.reshape(4, 5, 3)[r, c])
    # the CLI's target mapping: flat indices -> positions in the sent cloud
    keep = got.index[[0, 3, 5]]
    np.testing.assert_array_equal(got.indices_of_rows(keep), [0, 3, 5])
    with pytest.raises(ValueError, match="dropped"):
        got.indices_of_rows([0])  # pixel 0 was NaN


def test_layout_errors_are_one_line():
    pts = cylinder_grid(h=2, w=3)
    msg, _ = cloud_message(ROS2, pts, "padded", h=2, w=3)
    bad = SimpleNamespace(**{k: getattr(msg, k) for k in (
        "header", "height", "width", "fields", "is_bigendian", "point_step", "row_step",
        "data")})
    for change, text in ((dict(row_step=10), "row_step 10 is less than"),
                         (dict(data=msg.data[:-30]), "needs"),
                         (dict(point_step=10), "does not fit in point_step"),
                         (dict(height=0), "no points"),
                         (dict(fields=[SimpleNamespace(name="x", offset=0, datatype=9,
                                                       count=1)] + msg.fields[1:]),
                          "datatype 9")):
        m = SimpleNamespace(**{**vars(bad), **change})
        with pytest.raises(RosInputError, match=text) as err:
            decode(m)
        assert "\n" not in str(err.value)


def test_the_panda_numbers_are_the_models():
    from client.ros import panda
    from model import geometry, gripper

    assert panda.HAND_DEPTH == geometry.HAND_DEPTH
    assert panda.MAX_OPENING == geometry.MAX_OPENING
    assert panda.FINGER_JOINT_Z == gripper.FINGER_JOINT_Z
    hand = gripper.PandaHand()
    rng = np.random.default_rng(1)
    q = geometry.canonical_quat(rng.normal(size=(5, 4)))
    poses = np.c_[rng.normal(scale=0.1, size=(5, 3)), q]
    widths = rng.uniform(0, 0.08, 5)
    want = np.stack([hand.outline(geometry.pose_to_matrix(p), w)
                     for p, w in zip(poses, widths, strict=True)])
    np.testing.assert_allclose(panda.outline(poses, widths), want, atol=1e-6)
    # panda_hand = base transform turned -90 deg about z (the URDF hand link)
    link = geometry.pose_to_matrix(panda.hand_link_poses(poses))
    base = geometry.centre_to_base(geometry.pose_to_matrix(poses))
    np.testing.assert_allclose(link[:, :3, :3], base[:, :3, :3] @ gripper.R_GRASP_HAND,
                               atol=1e-9)
    np.testing.assert_allclose(link[:, :3, 3], base[:, :3, 3], atol=1e-9)


# ------------------------------------------------------------------ the CLI, live service
@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A live in-process service (random-init compact planner); the CLI talks to it
    through a transport that forwards each request to the app."""
    pytest.importorskip("fastapi")
    from fastapi.testclient import TestClient

    from model.planner import Planner
    from service.app import create_app
    from service.settings import Settings

    settings = Settings(random_init="compact", grpc_port=0, max_queue=8, max_batch=4,
                        batch_wait_ms=2.0, worker_mode="thread")
    app = create_app(settings, planners={"igsf": Planner.random_init("compact", seed=0)})
    with TestClient(app) as tc:
        def forward(request: httpx.Request) -> httpx.Response:
            r = tc.request(request.method, request.url.path, content=request.content,
                           headers={"content-type": "application/json"})
            return httpx.Response(r.status_code, content=r.content,
                                  headers={"content-type": r.headers.get("content-type",
                                                                         "")})
        yield httpx.MockTransport(forward)


@pytest.fixture
def run_cli(live, monkeypatch, capsys):
    monkeypatch.setattr(cli, "GraspClient", functools.partial(GraspClient, transport=live))
    monkeypatch.delenv("IGSF_SERVER", raising=False)

    def run(*argv):
        code = cli.main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return code, out, err
    return run


#: A random-init network finds no feasible grasp; the `random` baseline (seeded from the
#: cloud and the task) always answers, and any change to the cloud changes its answer.
RANDOM = ("--mode", "random")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """The cylinder (organised, NaNs) as a ROS 2 MCAP bag and a ROS 1 bag, on a table
    (a 20 x 20 cm plane below it) so that it is a scene, and the same finite points as an
    NPY in message order."""
    tmp = tmp_path_factory.mktemp("rec")
    obj = cylinder_grid(h=30, w=50)
    g = np.linspace(-0.1, 0.1, 50)
    table = np.stack(np.meshgrid(g, g[:10] * 2 + 0.06), -1).reshape(-1, 2)
    table = np.c_[table, np.full(len(table), -0.002)].astype(np.float32)
    pts = np.concatenate([obj, table])  # 40 rows of 50: 30 of cylinder, 10 of table
    out = {"points": pts, "npy": tmp / "scan.npy"}
    finite = np.isfinite(pts).all(1)
    np.save(out["npy"], pts[finite])
    for kind, store in (("ros2-mcap", ROS2), ("ros1", ROS1)):
        msg, _ = cloud_message(store, pts, "padded", h=40, w=50)
        msgs = [("/camera/points", PC2, msg, STAMP[0] * 10**9 + STAMP[1]),
                ("/chatter", "std_msgs/msg/String", string_message(store, "hi"), STAMP[0])]
        out[kind] = write_bag(tmp / KINDS[kind], kind, msgs)
    # the cylinder's pixels: flat message indices (some NaN pixels among them, dropped
    # by the CLI's mapping only if asked: give the finite ones) and their NPY rows
    flat = np.arange(30 * 50)
    flat = flat[finite[flat]]
    (tmp / "target_flat.txt").write_text(" ".join(map(str, flat)))
    rows = np.searchsorted(np.flatnonzero(finite), flat)
    (tmp / "target_rows.txt").write_text(" ".join(map(str, rows)))
    out["target_flat"], out["target_rows"] = tmp / "target_flat.txt", tmp / "target_rows.txt"
    return out


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["ros2-mcap", "ros1"])
def test_plan_on_a_bag_equals_plan_on_the_npy(run_cli, recordings, kind):
    code, want, _ = run_cli("plan", recordings["npy"], "--task", "handover", "-n", "4", *RANDOM,
                            "--json", "--no-affordance")
    assert code == 0
    code, got, err = run_cli("plan", recordings[kind], "--topic", "/camera/points",
                             "--task", "handover", "-n", "4", *RANDOM, "--json", "--no-affordance")
    assert code == 0, err
    assert "message 0 of 1" in err and "dropped" in err
    want, got = json.loads(want), json.loads(got)
    assert len(got["grasps"]) == 4
    assert [g["pose"] for g in got["grasps"]] == [g["pose"] for g in want["grasps"]]
    assert [g["score"] for g in got["grasps"]] == [g["score"] for g in want["grasps"]]


@pytest.mark.slow
def test_target_indices_on_a_bag_are_the_messages_flat_indices(run_cli, recordings):
    flags = ["--task", "pour", "-n", "3", *RANDOM, "--json", "--no-affordance", "--up", "0,0,1"]
    code, want, err = run_cli("plan", recordings["npy"], *flags,
                              "--target-indices", recordings["target_rows"])
    assert code == 0, err
    code, got, err = run_cli("plan", recordings["ros2-mcap"], *flags,
                             "--target-indices", recordings["target_flat"])
    assert code == 0, err
    got, want = json.loads(got), json.loads(want)
    assert len(got["grasps"]) == 3 and got["grasps"] == want["grasps"]
    assert got["frame"]["up_source"] == "given"


@pytest.mark.slow
def test_format_ros_and_the_mcap_recording(run_cli, recordings, tmp_path):
    yaml = pytest.importorskip("yaml")
    out_mcap = tmp_path / "plan.mcap"
    code, text, err = run_cli("plan", recordings["ros2-mcap"], "--task", "handover",
                              "-n", "3", *RANDOM, "--format", "ros", "--mcap-out", out_mcap)
    assert code == 0, err
    assert text.startswith("# moveit_msgs/Grasp") and "grasp centre" in text
    doc = yaml.safe_load(text)
    code, raw, _ = run_cli("plan", recordings["ros2-mcap"], "--task", "handover", "-n", "3",
                           *RANDOM, "--json")
    res = GraspResponse.model_validate_json(raw)
    assert doc == json.loads(run_cli("plan", recordings["ros2-mcap"], "--task", "handover",
                                     "-n", "3", *RANDOM, "--format", "ros-json")[1])
    frame = "camera_depth_optical_frame"
    assert doc["frame_id"] == frame and doc["stamp"] == {"sec": STAMP[0], "nanosec": STAMP[1]}
    assert doc["tcp"]["hand_base"]["from_grasp_pose"]["translation"] == [0.0, 0.0, -0.1034]
    assert len(doc["grasps"]) == len(doc["pose_array"]["poses"]) == len(res.grasps) == 3
    for g, want, pose in zip(doc["grasps"], res.grasps, doc["pose_array"]["poses"],
                             strict=True):
        gp = g["grasp_pose"]
        assert gp["header"]["frame_id"] == frame and gp["pose"] == pose
        x, y, z, qw, qx, qy, qz = want.pose
        np.testing.assert_allclose([gp["pose"]["position"][k] for k in "xyz"], [x, y, z],
                                   atol=1e-6)
        np.testing.assert_allclose([gp["pose"]["orientation"][k] for k in "xyzw"],
                                   [qx, qy, qz, qw], atol=1e-6)
        assert g["grasp_quality"] == pytest.approx(want.score, abs=1e-6)
        # approach = the grasp's +z; the hand base lies 0.1034 m back along it
        d = g["pre_grasp_approach"]["direction"]
        approach = np.array([d["vector"][k] for k in "xyz"])
        base = np.asarray(want.base_transform)
        np.testing.assert_allclose(base[:3, 2], approach, atol=1e-5)
        np.testing.assert_allclose(base[:3, 3], np.array([x, y, z]) - 0.1034 * approach,
                                   atol=1e-5)
        assert g["pre_grasp_approach"]["desired_distance"] > g["pre_grasp_approach"][
            "min_distance"] > 0
        pos = g["grasp_posture"]["points"][0]["positions"]
        assert pos == [pytest.approx(want.width / 2, abs=1e-6)] * 2
        pre = g["pre_grasp_posture"]["points"][0]["positions"]
        assert pre == [pytest.approx(want.opening / 2, abs=1e-6)] * 2 and pre[0] <= 0.04
        assert g["grasp_posture"]["joint_names"] == ["panda_finger_joint1",
                                                     "panda_finger_joint2"]

    # the recording: mcap's reader with the ROS 2 decoder
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(out_mcap, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        chans = {c.topic: (summary.schemas[c.schema_id], c)
                 for c in summary.channels.values()}
        assert set(chans) == set(TOPICS) - {"/igsf/outcome"}
        for topic, (schema, chan) in chans.items():
            assert schema.name == TOPICS[topic] and schema.encoding == "ros2msg"
            assert chan.message_encoding == "cdr"
        got = {ch.topic: m for _, ch, _, m in reader.iter_decoded_messages()}
    cloud = got["/igsf/cloud"]
    assert cloud.header.frame_id == frame
    assert (cloud.header.stamp.sec, cloud.header.stamp.nanosec) == STAMP
    sent = np.load(recordings["npy"])
    np.testing.assert_array_equal(
        np.frombuffer(bytes(cloud.data), "<f4").reshape(-1, 3), sent)
    aff = got["/igsf/affordance"]
    assert [f.name for f in aff.fields] == ["x", "y", "z", "affordance", "rgb"]
    table = np.frombuffer(bytes(aff.data), "<f4").reshape(aff.width, 5)
    np.testing.assert_allclose(table[:, :3], res.affordance.points, atol=1e-6)
    np.testing.assert_allclose(table[:, 3], res.affordance.task, atol=1e-6)
    assert (table[:, 4].view("<u4") >> 24 == 0).all()  # 0x00RRGGBB
    poses = got["/igsf/grasps"].poses
    assert len(poses) == 3 and poses[0].position.x == pytest.approx(res.grasps[0].pose[0])
    marks = got["/igsf/grippers"].markers
    assert [m.type for m in marks] == [5, 5, 5]  # LINE_LIST
    assert all(len(m.points) == 8 and m.header.frame_id == frame for m in marks)
    plan = json.loads(got["/igsf/plan"].data)
    assert plan["task"] == "handover" and "grasp centre" in plan["tcp"]["grasp_pose"]
    # and the recording is itself a recording the CLI reads
    back = read_cloud(out_mcap, "/igsf/cloud")
    np.testing.assert_array_equal(back.points, sent)


# ------------------------------------------------------------------ bad input
@pytest.fixture
def offline_cli(monkeypatch, capsys):
    """The CLI with a service that must never be asked (inputs fail first)."""
    def never(request):
        raise AssertionError("the service was called")
    monkeypatch.setattr(cli, "GraspClient", functools.partial(
        GraspClient, transport=httpx.MockTransport(never)))

    def run(*argv):
        code = cli.main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return code, out, err
    return run


def test_bad_inputs_give_one_line(offline_cli, tmp_path):
    pts, msgs = three_clouds_and_chatter(ROS2, "padded")
    noxyz, _ = cloud_message(ROS2, pts, "padded")
    for f in noxyz.fields:
        f.name = {"x": "u", "y": "v", "z": "w"}.get(f.name, f.name)
    msgs.append(("/depth_only", PC2, noxyz, STAMP[0] * 10**9))
    bag = write_bag(tmp_path / "b", "ros2-mcap", msgs)
    cases = [
        (["--topic", "/chatter"], "topic /chatter carries std_msgs/msg/String, not "
                                  "sensor_msgs/msg/PointCloud2"),
        (["--topic", "/nope"], "no topic /nope; PointCloud2 topics: /depth_only, /points"),
        (["--topic", "points"], "did you mean /points?"),
        (["--topic", "/depth_only"], "no x/y/z fields (its fields: u, v, w, intensity)"),
        (["--topic", "/points", "--index", "3"], "--index 3 is out of range: /points has 3 "
                                                 "messages"),
        (["--topic", "/points", "--index", "-4"], "--index -4 is out of range"),
        ([], "give --topic; PointCloud2 topics: /depth_only, /points"),
        (["--topic", "/points", "--stamp", "soon"], "--stamp: 'soon' is not a time"),
    ]
    for extra, text in cases:
        code, out, err = offline_cli("plan", bag, "--task", "pour", *extra)
        assert code == cli.EXIT_BAD_INPUT, (extra, err)
        assert err.count("\n") == 1 and err.startswith("igsf-client: error: "), err
        assert text in err, (text, err)
        assert "Traceback" not in err and out == ""
    # a recording that is not one, and recording flags on a cloud file
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    npy = tmp_path / "c.npy"
    np.save(npy, pts[np.isfinite(pts).all(1)])
    for argv, text in (([junk], "cannot open as a recording"),
                       ([tmp_path / "missing.mcap"], "no such file"),
                       ([npy, "--topic", "/points"], "--topic only apply to recordings"),
                       ([npy, "--gripper", "robotiq_2f85", "--format", "ros"],
                        "describe the Panda hand's links"),
                       ([npy, "--gripper", "robotiq_2f85", "--mcap-out", tmp_path / "o.mcap"],
                        "use --format json")):
        code, out, err = offline_cli("plan", *argv, "--task", "pour")
        assert code == cli.EXIT_BAD_INPUT and err.count("\n") == 1, err
        assert text in err and "Traceback" not in err, err


def test_the_ros_modules_import_their_libraries_only_when_used():
    import subprocess
    import sys

    code = ("import sys, client.cli, client.ros.bag, client.ros.messages, "
            "client.ros.recording; "
            "sys.exit(bool({'rosbags', 'mcap', 'mcap_ros2', 'torch'} & set(sys.modules)))")
    assert subprocess.run([sys.executable, "-c", code],
                          cwd=Path(__file__).resolve().parents[2]).returncode == 0
