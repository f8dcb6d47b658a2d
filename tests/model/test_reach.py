"""``reach`` (issue 21): the reachability model's inputs and training, and the planner
returning only grasps the arm reaches, in any frame."""
from pathlib import Path

import numpy as np
import pytest

from model.geometry import pose_to_matrix, random_rotations
from model.planner import Planner
from model.reach import (
    ReachModel,
    load_reach_model,
    reach_features,
    robot_model,
    train,
)

WEIGHTS = "model/weights/igsf_compact.safetensors"


def poses_at(points, rots):
    T = np.tile(np.eye(4), (len(points), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = rots, points
    return T


def test_features_do_not_depend_on_the_closing_axis_sign():
    rng = np.random.default_rng(0)
    T = poses_at(rng.uniform(0.3, 0.7, (50, 3)), random_rotations(50, rng))
    twin = T.copy()
    twin[:, :3, 0] *= -1  # the 180° turn about the approach
    twin[:, :3, 1] *= -1
    np.testing.assert_allclose(reach_features(T), reach_features(twin), atol=1e-6)
    assert reach_features(T).shape == (50, 12)


def _write_samples(folder, n, rng):
    """Chunks of a made-up arm that reaches every grasp within 0.6 m of its base whose
    approach points down."""
    folder.mkdir()
    T = poses_at(rng.uniform(-0.9, 0.9, (n, 3)) * [1, 1, 0.5], random_rotations(n, rng))
    reach = (np.linalg.norm(T[:, :3, 3], axis=1) < 0.6) & (T[:, 2, 2] < 0)
    for k in range(2):
        sl = slice(k * n // 2, (k + 1) * n // 2)
        np.savez(folder / f"chunk_{k:05d}.npz", poses=T[sl].astype(np.float32),
                 reachable=reach[sl], ok=reach[sl])
    return T, reach


def test_training_learns_a_reach_rule_and_saves_a_checked_model(tmp_path):
    rng = np.random.default_rng(1)
    _write_samples(tmp_path / "samples", 6000, rng)
    out = tmp_path / "reach_toy.safetensors"
    _write_samples(tmp_path / "more", 1000, np.random.default_rng(3))
    card = train([tmp_path / "samples", tmp_path / "more"], out, width=64, depth=2,
                 epochs=25, threads=1)
    assert card["samples"] == 7000 and card["losses"][-1] < card["losses"][0]
    assert card["data"] == [str(tmp_path / "samples"), str(tmp_path / "more")]
    assert card["holdout"]["accuracy"] >= 0.9
    model = load_reach_model(out)
    T, reach = _write_samples(tmp_path / "fresh", 2000, np.random.default_rng(2))
    assert (model.reachable(T) == reach).mean() >= 0.9
    p = model.probability(T[:5])
    assert p.shape == (5,) and ((p >= 0) & (p <= 1)).all()
    with pytest.raises(ValueError, match="'table' labels"):
        train(tmp_path / "samples", out, label="table")
    out.write_bytes(out.read_bytes()[:-4] + b"\0\0\0\0")
    with pytest.raises(ValueError, match="sha256"):
        load_reach_model(out)


def test_a_model_is_its_layers():
    w1, b1 = np.zeros((4, 12)), np.zeros(4)
    w2, b2 = np.zeros((1, 4)), np.array([2.0])
    m = ReachModel([(w1, b1), (w2, b2)])
    np.testing.assert_allclose(m.probability(np.tile(np.eye(4), (3, 1, 1))),
                               1 / (1 + np.exp(-2.0)), rtol=1e-6)


def test_the_shipped_panda_model_knows_near_from_far():
    """A top-down grasp 0.5 m in front of the base, 10 cm above it, is reached; the same
    grasp 1.2 m away, or approaching upward under the base, is not."""
    m = robot_model("panda")
    down = np.diag([1.0, -1.0, -1.0])  # approach -z
    near = poses_at(np.array([[0.5, 0.0, 0.1]]), down[None])
    far = poses_at(np.array([[1.2, 0.0, 0.1]]), down[None])
    assert m.reachable(near)[0] and not m.reachable(far)[0]
    assert m.card.get("holdout", {}).get("accuracy", 0) >= 0.9
    with pytest.raises(KeyError):
        robot_model("ur5")
    from contract.schemas import REACH_ROBOTS
    from model.reach import ROBOTS

    assert set(REACH_ROBOTS) == set(ROBOTS)  # the contract's names are the models shipped


@pytest.fixture(scope="module")
def planner():
    return Planner.from_weights(Path(__file__).resolve().parents[2] / WEIGHTS)


@pytest.fixture(scope="module")
def placed_mug():
    """A partial view of the first test mug standing 0.55 m in front of a robot's base
    (base frame: z up, the base at the table's height)."""
    from model.data.objects import build, split_specs
    from model.data.views import DEFAULT_INTRINSICS, random_camera, render_view

    obj = build(split_specs("test")[0])
    rng = np.random.default_rng(0)
    cam = random_camera(rng, target=(0.0, 0.0, 0.05))
    pts = render_view(obj, cam, DEFAULT_INTRINSICS, rng=rng).points.astype(np.float64)
    return (pts + [0.55, 0.0, 0.0]).astype(np.float32)


def test_only_grasps_the_arm_reaches_are_returned(planner, placed_mug):
    m = robot_model("panda")
    free = planner.plan(placed_mug, "handover", num_grasps=10)
    assert not m.reachable(pose_to_matrix(free.poses)).all()  # the test can fail
    out = planner.plan(placed_mug, "handover", num_grasps=10, reach=("panda", np.eye(4)))
    assert len(out) == 10
    assert m.reachable(pose_to_matrix(out.poses)).all()
    far = np.eye(4)
    far[:3, 3] = [-2.0, 0.0, 0.0]  # 2.5 m from the mug: nothing is reached
    nothing = planner.plan(placed_mug, "handover", reach=("panda", far))
    assert len(nothing) == 0 and "reach" in nothing.reason


def test_the_same_reach_in_any_frame_gets_the_same_grasps(planner, placed_mug):
    """The scene sent in a camera-like frame (any rotation and offset) with `up` and the
    base's pose in that frame: the same grasps, mapped back."""
    ref = planner.plan(placed_mug, "handover", num_grasps=4, up=np.array([0.0, 0.0, 1.0]),
                       reach=("panda", np.eye(4)))
    rot = random_rotations(1, np.random.default_rng(8))[0]
    shift = np.array([0.3, -0.2, 0.9])
    to_sent = np.eye(4)
    to_sent[:3, :3], to_sent[:3, 3] = rot, shift
    sent = (placed_mug.astype(np.float64) @ rot.T + shift).astype(np.float32)
    out = planner.plan(sent, "handover", num_grasps=4, up=rot[:, 2], reach=("panda", to_sent))
    assert len(out) == len(ref) > 0
    back = np.linalg.inv(to_sent)
    for a, b in zip(pose_to_matrix(out.poses), pose_to_matrix(ref.poses), strict=True):
        np.testing.assert_allclose(back @ a, b, atol=2e-3)


def test_direct_callers_get_readable_refusals(planner, placed_mug):
    with pytest.raises(ValueError, match="reach.robot"):
        planner.plan(placed_mug, "handover", reach=("ur5", np.eye(4)))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="reach.base"):
        planner.plan(placed_mug, "handover", reach=("panda", bad))
    with pytest.raises(ValueError, match="reach: the panda model knows the Panda hand"):
        planner.plan(placed_mug, "handover", gripper="robotiq_2f85", reach=("panda", np.eye(4)))


def test_a_card_may_name_its_own_reach_model(placed_mug, tmp_path):
    """``reach_models`` replaces a robot's shipped model: one that refuses every pose
    leaves nothing to return; a card names its file relative to the weights."""
    import json
    import shutil

    from safetensors.numpy import save_file

    from model.weights import write_card

    refuse = tmp_path / "reach_refuse.safetensors"
    save_file({"0.weight": np.zeros((1, 12), np.float32),
               "0.bias": np.array([-5.0], np.float32)}, str(refuse))
    write_card(refuse, {"name": "reach_refuse"})
    root = tmp_path / "weights"
    root.mkdir()
    src = Path(__file__).resolve().parents[2] / WEIGHTS
    for suffix in (".safetensors", ".json"):
        shutil.copy(src.with_suffix(suffix), root / f"igsf_compact{suffix}")
    for f in src.parent.glob("igsf_crop_judge*.*"):
        shutil.copy(f, root / f.name)
    shutil.copy(refuse, root / refuse.name)
    shutil.copy(refuse.with_suffix(".json"), root / "reach_refuse.json")
    card = json.loads((root / "igsf_compact.json").read_text())
    card["planner"]["reach_models"] = {"panda": "reach_refuse.safetensors"}
    (root / "igsf_compact.json").write_text(json.dumps(card))
    pl = Planner.from_weights(root / "igsf_compact.safetensors")
    assert len(pl.plan(placed_mug, "handover", reach=("panda", np.eye(4)))) == 0
    assert len(pl.plan(placed_mug, "handover")) > 0  # without reach, as before
    with pytest.raises(ValueError, match="reach_models: unknown robot 'ur5'"):
        Planner.from_weights(root / "igsf_compact.safetensors", reach_models={"ur5": refuse})
