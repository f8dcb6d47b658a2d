"""The planner with a small random-init network: shapes, frames, modes, batching,
determinism, degenerate input."""
import numpy as np
import pytest

from model.geometry import pose_to_matrix
from model.planner import MODES, PlanItem, Planner


@pytest.fixture(scope="module")
def planner():
    return Planner.random_init("compact", seed=0)


@pytest.fixture(scope="module")
def cloud():
    from client.io import read_cloud
    from service.settings import DEFAULT_WEIGHTS

    return read_cloud(DEFAULT_WEIGHTS.parents[2] / "examples" / "mug.ply")


@pytest.mark.parametrize("mode", MODES)
def test_every_mode_returns_consistent_arrays(planner, cloud, mode):
    out = planner.plan(cloud, "handover", num_grasps=6, mode=mode)
    k = len(out)
    assert k <= 6 and out.poses.shape == (k, 7) and out.base_transforms.shape == (k, 4, 4)
    for name in ("widths", "openings", "stability", "affordance", "scores", "contact_angles",
                 "refined", "collision_free", "inside"):
        assert getattr(out, name).shape == (k,), name
    assert ((out.openings > 0) & (out.openings <= 0.08 + 1e-12)).all()
    assert ((out.contact_angles >= 0) & (out.contact_angles <= 90)).all()
    if k:
        np.testing.assert_allclose(np.linalg.norm(out.poses[:, 3:], axis=1), 1, atol=1e-9)
        assert (out.poses[:, 3] >= 0).all()
        t = pose_to_matrix(out.poses)
        np.testing.assert_allclose(out.base_transforms[:, :3, 3],
                                   t[:, :3, 3] - 0.1034 * t[:, :3, 2], atol=1e-9)
    assert out.points.shape == (planner.num_points, 3)
    assert out.task_map.shape == (planner.num_points,)
    assert out.region_probs.shape == (planner.num_points, 5)


def test_random_mode_is_uniform_in_the_bounding_box_and_repeatable(planner, cloud):
    a = planner.plan(cloud, "lift", num_grasps=50, mode="random")
    b = planner.plan(cloud, "lift", num_grasps=50, mode="random")
    np.testing.assert_array_equal(a.poses, b.poses)
    lo, hi = cloud.min(0), cloud.max(0)
    assert ((a.poses[:, :3] >= lo - 1e-6) & (a.poses[:, :3] <= hi + 1e-6)).all()


def test_outputs_follow_the_cloud_frame(planner, cloud):
    """Translating the input translates every grasp by the same vector."""
    shift = np.array([0.5, -0.2, 0.3], np.float32)
    a = planner.plan(cloud, "drink", mode="stability_only")
    b = planner.plan(cloud + shift, "drink", mode="stability_only")
    assert len(a) == len(b)
    if len(a):
        np.testing.assert_allclose(b.poses[:, :3] - a.poses[:, :3], np.tile(shift, (len(a), 1)),
                                   atol=2e-5)
        np.testing.assert_allclose(b.poses[:, 3:], a.poses[:, 3:], atol=1e-5)


def test_batch_equals_one_by_one(planner, cloud):
    rng = np.random.default_rng(0)
    clouds = [cloud, cloud[rng.permutation(len(cloud))[:1500]] + 0.01, cloud * 1.1]
    items = [PlanItem(points=c, task=t, mode="stability_only")
             for c, t in zip(clouds, ["pour", "lift", "grasp"], strict=True)]
    batched = planner.plan_batch(items)
    for item, res in zip(items, batched, strict=True):
        single = planner.plan(item.points, item.task, mode="stability_only")
        np.testing.assert_allclose(res.poses, single.poses, atol=1e-5)
        np.testing.assert_allclose(res.stability, single.stability, atol=1e-5)


def test_batch_reports_bad_items_without_failing_the_rest(planner, cloud):
    out = planner.plan_batch([PlanItem(points=cloud, task="fly"),
                              PlanItem(points=cloud, task="lift", mode="random")])
    assert isinstance(out[0], ValueError) and "known tasks" in str(out[0])
    assert len(out[1]) == 10


def test_large_raw_cloud_and_short_cloud(planner, cloud):
    big = np.repeat(cloud, 7, axis=0) + np.random.default_rng(1).normal(
        scale=5e-4, size=(7 * len(cloud), 3)).astype(np.float32)
    assert planner.plan(big, "lift", mode="random").points.shape == (planner.num_points, 3)
    short = cloud[:300]
    out = planner.plan(short, "lift", mode="random")
    assert out.points.shape == (planner.num_points, 3)  # padded by repetition


@pytest.mark.parametrize("pts, reason", [
    (np.zeros((200, 3), np.float32), "no extent"),
    (np.c_[np.linspace(0, 1, 200), np.zeros(200), np.zeros(200)].astype(np.float32), "line"),
])
def test_degenerate_clouds_give_no_grasps_and_a_reason(planner, pts, reason):
    out = planner.plan(pts, "lift")
    assert len(out) == 0 and reason in out.reason



def test_more_queries_give_more_candidates_and_every_grasp_stays_feasible(cloud):
    import torch

    from model.pipeline.preprocess import downsample
    from model.planner import Planner

    seen = {}
    for q in (256, 1024):
        pl = Planner.random_init("compact", seed=0, num_queries=q)
        with torch.no_grad():
            sub = downsample(cloud, pl.num_points)
            seen[q] = pl.net(torch.from_numpy(sub - sub.mean(0))[None], fps_ordered=True,
                             num_queries=pl.num_queries).grasp_centres.shape[1]
        out = pl.plan(cloud, "grasp", mode="stability_only", refine=False, num_grasps=5)
        assert np.all(out.collision_free & out.inside)
        assert pl.describe()["num_queries"] == q
    assert seen == {256: 256, 1024: 1024}
    # 256 is an FPS prefix of 1024: the first 256 candidates are the same grasps.
    a, b = (Planner.random_init("compact", seed=0, num_queries=q) for q in (256, 1024))
    with torch.no_grad():
        pts = downsample(cloud, a.num_points)
        sub = torch.from_numpy(pts - pts.mean(0))[None]
        ca = a.net(sub, fps_ordered=True, num_queries=256).grasp_centres
        cb = b.net(sub, fps_ordered=True, num_queries=1024).grasp_centres[:, :256]
    assert torch.allclose(ca, cb, atol=1e-5)
    with pytest.raises(ValueError, match="num_queries must lie in 1..1024"):
        Planner.random_init("compact", num_queries=2048)


def test_from_weights_takes_the_query_count_from_the_card(tmp_path):
    import json

    import torch

    from model.config import get_config
    from model.igsf import IGSF
    from model.weights import read_card, write_card

    torch.manual_seed(0)
    path = tmp_path / "tiny.safetensors"
    IGSF(get_config("compact")).save_weights(path)
    write_card(path, {"name": "tiny", "version": "1", "config_name": "compact"})
    assert Planner.from_weights(path).num_queries == 256  # the config's training count
    write_card(path, {**read_card(path), "planner": {"num_queries": 768}})
    assert json.loads(path.with_suffix(".json").read_text())["planner"]["num_queries"] == 768
    assert "planner" in path.with_suffix(".md").read_text()
    assert Planner.from_weights(path).num_queries == 768
    assert Planner.from_weights(path, num_queries=512).num_queries == 512  # caller wins



def test_the_contact_weight_is_off_by_default_and_must_be_finite_and_not_negative(planner):
    assert planner.antipodal_weight == 0.0 and planner.lam == 1.0  # the paper's S + λA
    assert Planner(planner.net, antipodal_weight=0.02).antipodal_weight == 0.02
    for bad in (-0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="antipodal_weight"):
            Planner(planner.net, antipodal_weight=bad)


def test_the_modes_and_limits_are_the_contracts(planner, cloud):
    """One definition of the mode names and request limits (``contract.limits``): every
    mode the contract names has a recipe here, and a direct caller past a limit gets a
    readable error."""
    from contract import limits
    from model.planner import RECIPES

    assert MODES == limits.MODES
    assert tuple(n for n, r in RECIPES.items() if r.needs_affordance) == limits.AFFORDANCE_MODES
    assert planner.modes == limits.modes_for(planner.has_affordance)
    with pytest.raises(ValueError, match=f"num_grasps must lie in 1..{limits.MAX_GRASPS}"):
        planner.plan(cloud, "lift", num_grasps=limits.MAX_GRASPS + 1)
    out = planner.plan(cloud[: limits.MIN_POINTS - 1], "lift")
    assert len(out) == 0 and f"at least {limits.MIN_POINTS}" in out.reason


def test_a_wider_collision_margin_keeps_every_grasp_that_far_from_the_cloud(cloud):
    """``collision_margin``: every grasp returned with 8 mm passes the 8 mm collision test
    against the cloud the network saw, which the default 2 mm answer does not; bad values
    are refused by name."""
    from model.gripper import PandaHand
    from model.pipeline.preprocess import downsample
    from model.refine import Constraints
    from service.settings import DEFAULT_WEIGHTS

    wide = Planner.from_weights(DEFAULT_WEIGHTS, collision_margin=0.008)
    plain = Planner.from_weights(DEFAULT_WEIGHTS)
    pts = downsample(np.asarray(cloud, np.float32), plain.num_points).astype(np.float64)
    check = Constraints(pts, PandaHand(), margin=0.008)
    clear = {}
    for name, pl in (("wide", wide), ("plain", plain)):
        out = pl.plan(cloud, "lift", num_grasps=8)
        assert len(out.poses) > 0
        poses = np.stack([pose_to_matrix(p) for p in out.poses])
        clear[name] = check.collision_free(poses)
    assert clear["wide"].all() and not clear["plain"].all()
    for bad in (-0.001, 0.05, float("nan"), True):
        with pytest.raises(ValueError, match="collision_margin"):
            Planner.random_init("compact", collision_margin=bad)


def test_every_grasp_opened_to_its_opening_clears_the_cloud_on_the_way_in(cloud):
    """``openings`` (the shipped weights): below the largest opening, the fingers at it
    miss the cloud the network saw by the 1 cm clearance at the grasp and backed off
    along the approach."""
    from model.gripper import PREGRASP_BACKOFFS, PREGRASP_CLEARANCE, PandaHand
    from model.pipeline.preprocess import downsample
    from service.settings import DEFAULT_WEIGHTS

    planner = Planner.from_weights(DEFAULT_WEIGHTS)
    hand = PandaHand()
    pts = downsample(np.asarray(cloud, np.float32), planner.num_points).astype(np.float64)
    seen = 0
    for task in ("drink", "handover", "lift"):
        out = planner.plan(cloud, task, num_grasps=10)
        poses = pose_to_matrix(out.poses)
        for t, w in zip(poses, out.openings, strict=True):
            if w >= hand.max_opening:
                continue
            seen += 1
            for back in (0.0, *PREGRASP_BACKOFFS):
                moved = t.copy()
                moved[:3, 3] -= back * moved[:3, 2]
                assert not hand.collides_with_points(moved, pts, width=w,
                                                     margin=PREGRASP_CLEARANCE - 1e-6,
                                                     parts=(1, 2))[0]
    assert seen > 0  # the mug's grasps are not all opened fully


def test_inside_margin_keeps_every_answer_that_far_inside_the_cloud(cloud):
    """``inside_margin`` (the shipped weights): every drink grasp on the mug's rim has its
    centre at least that far inside the hull of the cloud the network saw; the setting
    refuses values outside [0, 0.02] m."""
    from scipy.spatial import ConvexHull

    from model.pipeline.preprocess import downsample
    from service.settings import DEFAULT_WEIGHTS

    pl = Planner.from_weights(DEFAULT_WEIGHTS, inside_margin=0.003)
    pts = downsample(np.asarray(cloud, np.float32), pl.num_points).astype(np.float64)
    planes = ConvexHull(pts).equations
    out = pl.plan(cloud, "drink", num_grasps=10)
    assert len(out.poses) > 0
    depth = (pose_to_matrix(out.poses)[:, :3, 3] @ planes[:, :3].T + planes[:, 3]).max(1)
    assert (depth <= -0.003 + 1e-9).all()
    for bad in (-0.001, 0.05, float("nan"), True):
        with pytest.raises(ValueError, match="inside_margin"):
            Planner.random_init("compact", inside_margin=bad)


def test_rim_seat_moves_rim_answers_onto_the_wall_and_leaves_the_rest(cloud):
    """``rim_seat`` (the shipped weights): every drink answer on the mug's rim ends at
    least that far below the highest cloud point around its centre (within 1 cm across
    and 2 cm along the vertical), counts as refined and stays feasible; handover answers
    on the handle and body, far below any top, are the same as without it."""
    from model.pipeline.feasibility import SEAT_HEIGHT, SEAT_RADIUS
    from service.settings import DEFAULT_WEIGHTS

    plain = Planner.from_weights(DEFAULT_WEIGHTS)
    seated = Planner.from_weights(DEFAULT_WEIGHTS, rim_seat=0.003)
    before = plain.plan(cloud, "drink", num_grasps=10)
    out = seated.plan(cloud, "drink", num_grasps=10)
    assert len(out.poses) == len(before.poses) > 0

    def gap(o):
        rel = o.points[None].astype(np.float64) - o.poses[:, None, :3]
        near = (np.hypot(rel[..., 0], rel[..., 1]) < SEAT_RADIUS) & (
            np.abs(rel[..., 2]) < SEAT_HEIGHT)
        return np.where(near, rel[..., 2], -np.inf).max(1)

    assert (gap(before) < 0.003).any()
    assert (gap(out) >= 0.003 - 1e-9).all()
    assert out.refined.all() and out.collision_free.all() and out.inside.all()
    hand_plain = plain.plan(cloud, "handover", num_grasps=10)
    hand_seated = seated.plan(cloud, "handover", num_grasps=10)
    np.testing.assert_array_equal(hand_plain.poses, hand_seated.poses)
    for bad in (-0.001, 0.05, float("nan"), True):
        with pytest.raises(ValueError, match="rim_seat"):
            Planner.random_init("compact", rim_seat=bad)


def test_slip_weight_puts_answers_on_upward_facing_walls_last(cloud):
    """``slip_weight`` (the shipped weights, the mug's handover answers, some on walls that
    face up): with a weight no score outweighs, every answer whose pads touch a wall
    facing up by more than ``slip_floor`` comes after every answer that does not; the
    same answers are returned. A plan whose targets are not all ``slip_targets`` is left
    as it was; ``slip_pool`` widens the pool such plans re-rank."""
    from model.contacts import contact_slope
    from model.geometry import quat_to_matrix
    from model.pipeline.feasibility import SLIP_FLOOR
    from service.settings import DEFAULT_WEIGHTS

    def slopes(p, o):
        poses = np.tile(np.eye(4), (len(o.poses), 1, 1))
        poses[:, :3, :3] = quat_to_matrix(o.poses[:, 3:])
        poses[:, :3, 3] = o.poses[:, :3]
        return contact_slope(p.hand, poses, o.points, None, o.up)

    plain = Planner.from_weights(DEFAULT_WEIGHTS, slip_weight=0.0)
    slip = Planner.from_weights(DEFAULT_WEIGHTS, slip_weight=1000.0, slip_targets=None,
                                slip_pool=None)
    before = plain.plan(cloud, "handover", num_grasps=10)
    out = slip.plan(cloud, "handover", num_grasps=10)
    def steep_before_gentle(s):  # some steep answer precedes one at most the floor
        steep, gentle = np.flatnonzero(s > SLIP_FLOOR + 0.02), np.flatnonzero(s <= SLIP_FLOOR)
        return len(steep) > 0 and len(gentle) > 0 and steep[0] < gentle[-1]

    assert steep_before_gentle(slopes(plain, before))
    assert not steep_before_gentle(slopes(slip, out))
    assert sorted(map(tuple, out.poses.round(9))) == sorted(map(tuple, before.poses.round(9)))
    body = Planner.from_weights(DEFAULT_WEIGHTS, slip_weight=1000.0, slip_targets=["body"])
    assert body.slip_pool == 20  # the card's; the mug's handover targets its handle
    np.testing.assert_array_equal(body.plan(cloud, "handover", num_grasps=10).poses,
                                  before.poses)
    # a wider pool for those plans: still num_grasps answers, with or without the crop
    # judgement after it, none steep before a gentle one
    for crop in (None, 0.0):
        kw = {} if crop is None else {"crop_weight": crop}
        wide = Planner.from_weights(DEFAULT_WEIGHTS, slip_weight=1000.0, slip_targets=None,
                                    slip_pool=20, **kw)
        o = wide.plan(cloud, "handover", num_grasps=10)
        assert len(o.poses) == 10 and o.collision_free.all() and o.inside.all()
        assert not steep_before_gentle(slopes(wide, o))
    for key, bad in (("slip_pool", 0), ("slip_pool", 2.5), ("slip_pool", True),
                     ("slip_weight", -1.0), ("slip_weight", float("nan")),
                     ("slip_floor", 1.5), ("slip_targets", ["lid"]),
                     ("slip_targets", [])):
        with pytest.raises(ValueError, match=key):
            Planner.random_init("compact", **{key: bad})
