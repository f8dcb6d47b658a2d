"""The contact affordance A_c (the task affordance where each pad touches first, the
worse finger) and the ranking that weighs it: a grasp straddling the target region and
another scores low even where A(G) counts it half; the paper's ranking stays a mode."""
import numpy as np
import pytest

from model.contacts import contact_affordance
from model.geometry import grasp_frame
from model.gripper import PandaHand
from model.planner import MODES, PlanItem, Planner


def _slab(x0, x1, n=12):
    """Points of a 2 cm x 2 cm patch between x = x0 and x = x1 (a thin wall)."""
    g = np.linspace(-0.01, 0.01, n)
    xs = np.linspace(x0, x1, 3)
    return np.array([[x, y, z] for x in xs for y in g for z in g])


def _grasp(cx=0.0):
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]))
    t[0, 3] = cx
    return t


@pytest.fixture(scope="module")
def hand():
    return PandaHand()


def test_a_straddling_grasp_scores_its_worse_finger(hand):
    # Two walls 4 cm apart: the +x one is the target region (A_T = 1), the -x one not.
    target, other = _slab(0.018, 0.022), _slab(-0.022, -0.018)
    pts = np.concatenate([target, other])
    tmap = np.r_[np.ones(len(target)), np.zeros(len(other))]
    ac = contact_affordance(hand, _grasp(), pts, tmap)
    assert ac.shape == (1,) and ac[0] == pytest.approx(0.0)
    # Both walls on the target: 1; the mean over the points between the pads would be 0.5
    # in the first case and 1 here.
    assert contact_affordance(hand, _grasp(), pts, np.ones(len(pts)))[0] == pytest.approx(1.0)
    # Only the target wall between the fingers (the view shows one side): that side counts.
    only = contact_affordance(hand, _grasp(0.02), target, np.ones(len(target)))
    assert only[0] == pytest.approx(1.0)
    # Nothing between the fingers: 0; a batch gives each grasp its own value.
    far = contact_affordance(hand, np.stack([_grasp(), _grasp(0.5)]), pts, tmap)
    assert far.tolist() == pytest.approx([0.0, 0.0])


def _wall(half_thickness, z0, z1, n=10):
    """Both faces of a wall across the closing axis, ``|x| = half_thickness``, from ``z0``
    to ``z1`` (up: :func:`_grasp` approaches along ``-z``), ``|y| <= 8 mm``."""
    g = np.linspace(-0.008, 0.008, 5)
    zs = np.linspace(z0, z1, n)
    return np.array([[s * half_thickness, y, z] for s in (-1, 1) for y in g for z in zs])


def test_the_first_touch_is_sought_along_the_whole_finger(hand):
    """A wall pinched from above whose lip (toward the palm) lies above the pads. The
    Panda's finger face recedes toward the palm, so on a straight wall the pads' end
    touches first; the more the lip flares out, the more of the first touch is the
    finger above the pads meeting the lip, which the pads' own box (A(G)'s) never sees."""
    lo, hi = hand.finger_z_range
    assert lo < -hand.pad_half_length and hi > 0.0
    recess = hand.finger_recess(np.array([lo, -0.02, 0.0, hi - 0.002]))
    assert recess[0] > 0.002 and 0.0 <= recess[2] < 2e-4 and recess[1] > recess[2]
    body = _wall(0.002, -0.008, 0.025)
    tmap = np.r_[np.ones(len(body)), np.zeros(len(_wall(0.002, 0.027, 0.032, n=3)))]
    ac = [contact_affordance(hand, _grasp(), np.concatenate([body, _wall(h, 0.027, 0.032, n=3)]),
                             tmap, span="finger")[0]
          for h in (0.002, 0.003, 0.005, 0.006)]
    assert ac[0] > 0.9 and ac[2] < 0.5 and ac[3] < 0.2
    assert np.all(np.diff(ac) < 0)
    # The pads' band, like A(G), sees only the points between the pads: not the lip
    flared = np.concatenate([body, _wall(0.006, 0.027, 0.032, n=3)])
    inside = hand.points_between_fingers(_grasp(), flared)
    assert inside.any() and (tmap[inside] == 1.0).all()
    assert contact_affordance(hand, _grasp(), flared, tmap)[0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="softness"):
        contact_affordance(hand, _grasp(), flared, tmap, span="finger", softness=0.0)
    with pytest.raises(ValueError, match="span"):
        contact_affordance(hand, _grasp(), flared, tmap, span="palm")


def test_a_flat_box_finger_has_no_recess():
    from contract.gripper import GripperDescription
    from model.gripper import build_gripper

    box = build_gripper(GripperDescription(name="box", max_opening=0.1, finger_length=0.05,
                                           finger_width=0.02, finger_thickness=0.01,
                                           palm=[0.1, 0.03, 0.05], base_to_centre=0.08))
    lo, hi = box.finger_z_range
    assert hi - lo == pytest.approx(0.05)
    np.testing.assert_allclose(box.finger_recess(np.linspace(lo, hi, 9)), 0.0, atol=1e-12)


def test_contact_affordance_refuses_a_map_of_the_wrong_length(hand):
    with pytest.raises(ValueError, match="task_map"):
        contact_affordance(hand, _grasp(), _slab(0.0, 0.01), np.ones(3))


@pytest.fixture(scope="module")
def cloud():
    from client.io import read_cloud
    from service.settings import DEFAULT_WEIGHTS

    return read_cloud(DEFAULT_WEIGHTS.parents[2] / "examples" / "mug.ply")


def test_the_paper_ranking_is_a_mode_and_the_contact_weight_changes_the_ranking(cloud):
    from service.settings import DEFAULT_WEIGHTS

    assert "igsf_paper" in MODES
    # The shipped weights (a random-init network finds no feasible grasp on the mug).
    # Both with the card's feasibility settings; they differ in the contact weight only.
    off = dict(contact_head_weight=0.0, held_weight=0.0, crop_weight=0.0)
    plain = Planner.from_weights(DEFAULT_WEIGHTS, contact_weight=0.0, **off)
    weighted = Planner.from_weights(DEFAULT_WEIGHTS, contact_weight=1.0, **off)
    item = dict(points=cloud, task="handover", num_grasps=5)
    paper = weighted.plan_batch([PlanItem(mode="igsf_paper", **item)])[0]
    base = plain.plan_batch([PlanItem(**item)])[0]
    # The paper mode of a contact-weighted planner ranks as a planner without the term.
    np.testing.assert_array_equal(paper.poses, base.poses)
    np.testing.assert_array_equal(paper.scores, base.scores)
    ours = weighted.plan_batch([PlanItem(**item)])[0]
    # The contact term adds mu * A_c in [0, mu] to each score, and is deterministic.
    assert len(ours.poses) and np.all(ours.scores >= ours.stability + ours.affordance - 1e-9)
    assert np.all(ours.scores <= ours.stability + ours.affordance + 1.0 + 1e-9)
    assert np.any(ours.scores > ours.stability + ours.affordance + 1e-3)  # A_c > 0 counted
    again = weighted.plan_batch([PlanItem(**item)])[0]
    np.testing.assert_array_equal(ours.poses, again.poses)


def test_the_contact_span_is_a_planner_setting(cloud):
    """``contact_span="finger"`` measures A_c over the fingers' whole faces: the ranked
    answer changes and stays deterministic; anything else is refused, naming the key."""
    from service.settings import DEFAULT_WEIGHTS

    off = dict(contact_head_weight=0.0, held_weight=0.0, crop_weight=0.0, contact_weight=1.0)
    item = dict(points=cloud, task="handover", num_grasps=5)
    pads = Planner.from_weights(DEFAULT_WEIGHTS, **off).plan_batch([PlanItem(**item)])[0]
    finger = Planner.from_weights(DEFAULT_WEIGHTS, contact_span="finger", **off)
    a = finger.plan_batch([PlanItem(**item)])[0]
    b = finger.plan_batch([PlanItem(**item)])[0]
    np.testing.assert_array_equal(a.scores, b.scores)
    assert len(a.poses) and not np.array_equal(a.scores, pads.scores)
    net = Planner.random_init("compact", seed=0).net
    assert Planner(net).contact_span == "pads"
    with pytest.raises(ValueError, match="contact_span"):
        Planner(net, contact_span="palm")


def test_the_contact_weight_must_be_finite_and_not_negative():
    net = Planner.random_init("compact", seed=0).net
    assert Planner(net).contact_weight == 0.0
    for bad in (-0.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="contact_weight"):
            Planner(net, contact_weight=bad)


def _contact_planner(weight, seed=0):
    import torch

    from model.config import get_config
    from model.igsf import IGSF

    torch.manual_seed(seed)
    return Planner(IGSF(get_config("compact-contact")), contact_head_weight=weight)


def test_the_contact_stream_term_is_measured_for_every_candidate_and_ranks(cloud):
    """With ν > 0 every candidate and every refined grasp carries P_c, the stream's
    probability for exactly the poses ranked; ν changes the order, ν = 0 leaves it."""
    from model.grasp_field import contact_target_probability
    from model.pipeline.candidates import make_scene, network_candidates
    from model.pipeline.network import run_network
    from model.pipeline.preprocess import prepare

    pl = _contact_planner(5.0)
    prep = prepare(np.asarray(cloud, np.float32), pl.num_points, 0.0)
    net = run_network(pl.net, [prep], device=pl.device, num_queries=64, with_contacts=True)[0]
    assert net.contact_logits is not None
    scene = make_scene(prep, net, "handover", ontology=pl.ontology, hand=pl.hand,
                       rank_contact_stream=True)
    cands = network_candidates(scene, net)
    assert cands.contact_probability.shape == (64,)
    assert np.all((cands.contact_probability >= 0) & (cands.contact_probability <= 1))
    # P_c of the first grasps, scored one by one: the same as in the batch
    one = scene.contact_probability_of(cands.poses[:1], cands.widths[:1])
    np.testing.assert_allclose(one, cands.contact_probability[:1], rtol=1e-5, atol=1e-6)
    targets = pl.ontology.select_targets("handover", pl.ontology.present_regions(net.region_probs))
    direct = contact_target_probability(net.contact_logits(cands.poses, cands.widths), targets)
    np.testing.assert_allclose(direct, cands.contact_probability, rtol=1e-6)
    # ν reorders the candidates; without P_c measured the term is absent
    from dataclasses import replace

    from model.pipeline.ranking import best_first, ranking_score

    plain = ranking_score(cands, lam=1.0, gamma=0.0, nu=0.0)
    heavy = ranking_score(cands, lam=1.0, gamma=0.0, nu=50.0)
    np.testing.assert_allclose(heavy - plain, 50.0 * cands.contact_probability)
    assert not np.array_equal(best_first(plain), best_first(heavy))
    unmeasured = replace(cands, contact_probability=None)
    np.testing.assert_array_equal(ranking_score(unmeasured, lam=1.0, gamma=0.0, nu=50.0), plain)
    # the planner end to end: the answer is the same shape with or without the term
    on = _contact_planner(5.0).plan(cloud, "handover", num_grasps=10)
    off = _contact_planner(0.0).plan(cloud, "handover", num_grasps=10)
    assert on.poses.shape[1:] == off.poses.shape[1:] == (7,)
    # a network without the stream refuses ν > 0
    import torch

    from model.config import get_config
    from model.igsf import IGSF

    with pytest.raises(ValueError, match="contact stream"):
        Planner(IGSF(get_config("compact")), contact_head_weight=1.0)
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="contact_head_weight"):
            Planner(IGSF(get_config("compact-contact")), contact_head_weight=bad)
    torch.manual_seed(0)


def test_pooling_the_affordance_candidates_adds_them_measured_like_the_fields(cloud, monkeypatch):
    """``pool_affordance``: the full model's candidates are the grasp field's followed by
    the affordance-only baseline's, each with ``A``, ``A_c`` and, as stability, the held
    judgement ``H`` (the baseline's unsure grasps on a broad part only with ``broad``);
    the planner answers from the pool, deterministically."""
    from dataclasses import replace

    from model.baselines import affordance_candidates, pool_affordance_candidates
    from model.pipeline.candidates import make_scene, network_candidates
    from model.pipeline.network import run_network
    from model.pipeline.preprocess import prepare
    from service.settings import DEFAULT_WEIGHTS

    pl = Planner.from_weights(DEFAULT_WEIGHTS)
    item = PlanItem(points=cloud, task="handover", num_grasps=10)
    prep = prepare(np.asarray(cloud, np.float32), pl.num_points, 0.0)
    net = run_network(pl.net, [prep], device=pl.device, num_queries=pl.num_queries,
                      with_contacts=True)[0]
    scene = make_scene(prep, net, "handover", ontology=pl.ontology, hand=pl.hand,
                       rank_contacts=True, held_weight=pl.held_weight)
    field = network_candidates(scene, net, judge=False)
    extra = affordance_candidates(scene, item)
    # the example mug lies about its frame's origin, so every grasp suits the arm; on
    # the handle the baseline is sure of every grasp
    assert len(extra) > 0 and (extra.tier == 0).all()
    pool = pool_affordance_candidates(field, scene)
    assert len(pool) == len(field) + len(extra)
    tail = slice(len(field), None)
    np.testing.assert_array_equal(pool.poses[tail], extra.poses)
    held = scene.judge_of(extra.poses, extra.widths)[1]
    np.testing.assert_allclose(pool.stability[tail], held)
    np.testing.assert_allclose(pool.affordance[tail], extra.affordance)
    assert np.all((pool.contact_affordance >= 0) & (pool.contact_affordance <= 1))
    pooled = Planner.from_weights(DEFAULT_WEIGHTS, pool_affordance=True)
    a, b = pooled.plan_batch([item])[0], pooled.plan_batch([item])[0]
    np.testing.assert_array_equal(a.poses, b.poses)
    assert len(a.poses) == 10
    # on the body (lift) it is unsure of them: they are pooled only with ``broad``
    lift = make_scene(prep, net, "lift", ontology=pl.ontology, hand=pl.hand,
                      rank_contacts=True, held_weight=pl.held_weight)
    body = affordance_candidates(lift, replace(item, task="lift"))
    assert len(body) > 0 and (body.tier == 1).any()
    sure = pool_affordance_candidates(field, lift)
    assert len(sure) == len(field) + int((body.tier == 0).sum())
    np.testing.assert_array_equal(sure.poses[len(field):], body.poses[body.tier == 0])
    broad = pool_affordance_candidates(field, lift, broad=True)
    np.testing.assert_array_equal(broad.poses[len(field):], body.poses)
    # with broad_tilt, the unsure ones only where the wall between the fingers is steep
    from model.baselines import wall_tilt

    steep = pool_affordance_candidates(field, lift, broad=True, broad_tilt=12.0)
    want = (body.tier == 0) | (wall_tilt(lift, body.poses) < 12.0)
    np.testing.assert_array_equal(steep.poses[len(field):], body.poses[want])
    # pool_tasks: only those tasks' candidates are pooled
    import model.baselines

    only = Planner.from_weights(DEFAULT_WEIGHTS, pool_affordance=True, pool_tasks=["handover"])
    assert only.pool_tasks == {"handover"}
    asked = []

    def counted(cands, scene, **kw):
        asked.append(scene.task)
        return pool_affordance_candidates(cands, scene, **kw)

    monkeypatch.setattr(model.baselines, "pool_affordance_candidates", counted)
    np.testing.assert_array_equal(only.plan_batch([item])[0].poses, a.poses)
    only.plan_batch([replace(item, task="drink"), replace(item, task="lift")])
    assert asked == ["handover"]
    for bad, why in ((["stir"], "unknown task 'stir'"), ("pour", "a list"), ([1], "a list")):
        with pytest.raises(ValueError, match=f"pool_tasks.*{why}"):
            Planner(pl.net, pool_tasks=bad)
    with pytest.raises(ValueError, match="pool_affordance"):
        Planner(pl.net, pool_affordance="yes")
    with pytest.raises(ValueError, match="pool_broad"):
        Planner(pl.net, pool_broad=1)
    for bad in (-0.01, 0.6, float("nan"), True, "0.05"):
        with pytest.raises(ValueError, match="arm_clearance"):
            Planner(pl.net, arm_clearance=bad)


def test_pooled_side_grasps_travel_away_from_the_frames_origin(cloud):
    """Without ``reach`` a pooled grasp from the side must approach away from the cloud
    frame's origin (where the arm stands), one from above may come from anywhere; with a
    reach model every grasp stays (the model judges the arm), and so does every grasp of
    a cloud about the origin."""
    from dataclasses import replace

    from model.baselines import POOL_SIDE_DEG, from_origin_side
    from model.pipeline.candidates import make_scene
    from model.pipeline.network import run_network
    from model.pipeline.preprocess import prepare
    from service.settings import DEFAULT_WEIGHTS

    pl = Planner.from_weights(DEFAULT_WEIGHTS)
    far = np.asarray(cloud, np.float32) + np.array([0.6, 0.0, 0.0], np.float32)  # along +x
    prep = prepare(far, pl.num_points, 0.0)
    net = run_network(pl.net, [prep], device=pl.device, num_queries=pl.num_queries,
                      with_contacts=True)[0]
    scene = make_scene(prep, net, "handover", ontology=pl.ontology, hand=pl.hand)

    def pose(approach):
        t = np.eye(4)
        a = np.asarray(approach, float) / np.linalg.norm(approach)
        helper = np.array([0.0, 1.0, 0.0]) if abs(a[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        t[:3, :3] = grasp_frame(a, np.cross(a, helper))
        return t

    steep = np.radians(POOL_SIDE_DEG - 5)  # from above, 5° inside the cone
    poses = np.stack([pose([1, 0, 0]), pose([-1, 0, 0]), pose([0, 1, 0]),
                      pose([-np.sin(steep), 0, -np.cos(steep)]), pose([0, 0, -1]),
                      pose([-1, 0, -0.5])])
    keep = from_origin_side(poses, scene)
    # away, toward, across (neither: kept), toward but steep, straight down, toward and low
    assert keep.tolist() == [True, False, True, True, True, False]
    reached = replace(scene, constraints=_with_reach(scene.constraints))
    assert from_origin_side(poses, reached).all()
    prep0 = prepare(np.asarray(cloud, np.float32) - np.asarray(cloud, np.float32).mean(0),
                    pl.num_points, 0.0)
    scene0 = make_scene(prep0, net, "handover", ontology=pl.ontology, hand=pl.hand)
    assert from_origin_side(poses, scene0).all()


def _with_reach(cons):
    import copy

    out = copy.copy(cons)
    out.reach = (object(), np.eye(4))
    return out


def test_wall_tilt_reads_the_surface_between_the_fingers():
    """``wall_tilt``: a grasp closing across a vertical cylinder's wall reads about 0°, the
    same across a cone whose wall leans 30° reads about 30°, and a grasp with nothing
    between its fingers reads 90°; ``pool_broad_tilt`` is checked like the other keys."""
    from types import SimpleNamespace

    from model.baselines import wall_tilt
    from model.contacts import CloudNormals
    from service.settings import DEFAULT_WEIGHTS

    hand = PandaHand()
    a = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    h = np.linspace(0.0, 0.1, 40)
    aa, hh = np.meshgrid(a, h)

    def scene_of(radius):
        r = radius(hh.ravel())
        pts = np.c_[r * np.cos(aa.ravel()), r * np.sin(aa.ravel()), hh.ravel()]
        cons = SimpleNamespace(up=np.array([0.0, 0.0, 1.0]))
        pts = pts.astype(np.float32)
        return SimpleNamespace(points=pts, constraints=cons, hand=hand,
                               normals_at=CloudNormals(pts).at)

    def across(z):  # from the side (+y toward the axis), closing along x, at height z
        t = np.eye(4)
        t[:3, :3] = grasp_frame(np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
        t[:3, 3] = [0.0, 0.0, z]
        return t

    cylinder = scene_of(lambda z: np.full_like(z, 0.03))
    cone = scene_of(lambda z: 0.04 - np.tan(np.radians(30.0)) * z)
    away = across(0.05)
    away[:3, 3] = [0.0, 0.0, 0.5]
    got = wall_tilt(cylinder, np.stack([across(0.05), away]))
    assert got[0] < 5.0 and got[1] == 90.0
    assert abs(wall_tilt(cone, across(0.03)[None])[0] - 30.0) < 6.0
    net = Planner.from_weights(DEFAULT_WEIGHTS).net
    for bad in (0, -5, 95, True, "12"):
        with pytest.raises(ValueError, match="pool_broad_tilt"):
            Planner(net, pool_broad_tilt=bad)


def test_wall_tilt_s_group_quantile_and_median_are_numpy_s():
    """The grouped helpers of ``wall_tilt`` give NumPy's numbers exactly, per group
    (groups of 3 to 51 values, one label missing)."""
    from model.baselines import _group_median, _group_quantile

    rng = np.random.default_rng(5)
    for _ in range(20):
        sizes = {0: 3, 1: 4, 3: 7, 4: 50, 5: 51}
        parts = {k: np.round(rng.normal(size=n), 2 if n > 7 else 6)  # ties too
                 for k, n in sizes.items()}
        groups = np.concatenate([np.full(n, k) for k, n in sizes.items()])
        xs = np.concatenate([np.sort(parts[k]) for k in sizes])
        for q in (0.2, 0.5, 0.8):
            got = _group_quantile(xs, groups, q)
            for k, x in parts.items():
                assert got[k] == np.quantile(x, q)
        got = _group_median(xs, groups)
        for k, x in parts.items():
            assert got[k] == np.median(x)


def test_task_scale_weighs_one_task_s_terms_against_the_stability(cloud):
    """``task_scale``: a task's factor on ``λ``, ``μ`` and ``ν``; that task plans as a
    planner with the three weights scaled, every other task as without the key."""
    from service.settings import DEFAULT_WEIGHTS

    plain = Planner.from_weights(DEFAULT_WEIGHTS)
    scaled = Planner.from_weights(DEFAULT_WEIGHTS, task_scale={"pour": 0.25})
    assert scaled.task_scale == {"pour": 0.25}
    by_hand = Planner.from_weights(DEFAULT_WEIGHTS, lam=0.25 * plain.lam,
                                   contact_weight=0.25 * plain.contact_weight,
                                   contact_head_weight=0.25 * plain.contact_head_weight)
    pour = scaled.plan(cloud, "pour", num_grasps=10)
    np.testing.assert_array_equal(pour.poses, by_hand.plan(cloud, "pour", num_grasps=10).poses)
    assert not np.array_equal(pour.scores, plain.plan(cloud, "pour", num_grasps=10).scores)
    np.testing.assert_array_equal(scaled.plan(cloud, "drink", num_grasps=10).poses,
                                  plain.plan(cloud, "drink", num_grasps=10).poses)
    for bad, why in (({"stir": 1.0}, "unknown task 'stir'"), ({"pour": -0.5}, "'pour'"),
                     ({"pour": True}, "'pour'"), ([0.5], "an object")):
        with pytest.raises(ValueError, match=f"task_scale.*{why}"):
            Planner(plain.net, task_scale=bad)
