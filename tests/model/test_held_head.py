"""The contact stream's held judgement (the ``-held`` configs): configs, the exact
parallel-jaw symmetry, the dataset's labelled grasps per view, the loss, the warm start
from a ``-contact`` file, and the planner's ``held_weight`` blend."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from model.config import HELD_SUFFIX, IGSFConfig, config_names, get_config
from model.igsf import IGSF, GraspPoses
from model.losses import flip_about_approach, held_loss, held_poses, igsf_loss

from .test_network import _warm_bn, cloud, tiny_config

def held_net(seed: int = 0) -> IGSF:
    torch.manual_seed(seed)
    return _warm_bn(IGSF(tiny_config(use_contact_head=True, use_held_head=True)),
                    cloud(2, 128))


def _poses(b: int, k: int, seed: int = 0) -> GraspPoses:
    g = torch.Generator().manual_seed(seed)
    q = torch.nn.functional.normalize(torch.randn(b, k, 4, generator=g), dim=-1)
    return GraspPoses(0.03 * torch.randn(b, k, 3, generator=g), q,
                      0.02 + 0.05 * torch.rand(b, k, generator=g))


def test_held_configs():
    c = get_config("compact" + HELD_SUFFIX)
    assert c.use_contact_head and c.use_held_head and c.variant == "compact-held"
    assert not get_config("compact-contact").use_held_head
    assert "compact-task-agnostic-held" in config_names()
    with pytest.raises(ValueError, match="use_contact_head"):
        IGSFConfig(use_held_head=True)


def test_judge_shapes_determinism_and_the_parallel_jaw_flip():
    """``judge_grasps``: contact logits as ``score_contacts`` gives them, one held logit
    per grasp, the same twice, and exactly the same for the grasp turned 180° about its
    approach (the same grasp for a parallel jaw)."""
    net = held_net().eval()
    pts = cloud(2, 128, seed=3)
    poses = _poses(2, 7)
    with torch.no_grad():
        out = net(pts, num_queries=16)
        contact, held = net.judge_grasps(pts, poses, output=out)
        again = net.judge_grasps(pts, poses)  # encodes the cloud itself
        flipped = net.judge_grasps(pts, GraspPoses(poses.centres,
                                                   flip_about_approach(poses.quats),
                                                   poses.widths), output=out)
        alone = net.score_contacts(pts, poses, output=out)
    assert contact.shape == (2, 7, 2, alone.shape[-1]) and held.shape == (2, 7)
    torch.testing.assert_close(contact, alone)
    torch.testing.assert_close(held, again[1], rtol=0, atol=1e-5)
    torch.testing.assert_close(held, flipped[1], rtol=0, atol=1e-5)
    torch.testing.assert_close(contact, flipped[0].flip(2), rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="held judgement"):
        IGSF(tiny_config(use_contact_head=True)).judge_grasps(pts, poses)


def test_held_loss_counts_only_valid_rows():
    logits = torch.tensor([[4.0, -4.0, 9.0]], requires_grad=True)
    label = torch.tensor([[1.0, 0.0, 0.0]])
    valid = torch.tensor([[True, True, False]])
    loss = held_loss(logits, label, valid)
    assert float(loss.detach()) == pytest.approx(float(np.log1p(np.exp(-4.0))), rel=1e-5)
    loss.backward()
    assert logits.grad[0, 2] == 0
    none = held_loss(logits, label, torch.zeros_like(valid))
    assert float(none.detach()) == 0.0


def test_a_contact_file_warm_starts_the_held_judgement_from_its_stream(tmp_path):
    """A ``-held`` network initialised from a ``-contact`` file takes every tensor the
    file has; the judgement's hidden layers start as copies of the stream's region MLP,
    its output layer as initialised."""
    from safetensors.torch import load_file

    from model.train import _init_weights

    path = tmp_path / "contact.safetensors"
    torch.manual_seed(1)
    IGSF(tiny_config(use_contact_head=True)).save_weights(path)
    stored = load_file(str(path))
    torch.manual_seed(0)
    net = IGSF(tiny_config(use_contact_head=True, use_held_head=True))
    out0 = net.grasp_field.contact.held.out.weight.clone()
    _init_weights(net, str(path), "cpu")
    state = net.state_dict()
    assert all(torch.equal(v, state[k]) for k, v in stored.items())
    stream = net.grasp_field.contact
    for k, v in stream.held.state_dict().items():
        if not k.startswith("out."):
            assert torch.equal(v, stream.mlp.state_dict()[k]), k
    assert torch.equal(stream.held.out.weight, out0)


# ---- the dataset's labelled grasps ----------------------------------------------------
@pytest.mark.slow
def test_views_carry_labelled_grasps_in_the_item_frame(tiny_data):
    """``held_grasps = E``: E rows per item, half stable and half failed where the view
    has both, every valid row a labelled grasp of the object (moved into the item's
    frame: undoing the centroid and rotation gives the label's centre back) whose contact
    the view saw."""
    from model.data.acronym import read_acronym_h5
    from model.data.dataset import HELD_VISIBLE_RADIUS, GraspViewDataset

    ds = GraspViewDataset(tiny_data, 256, augment=True, progress=False, held_grasps=16)
    plain = GraspViewDataset(tiny_data, 256, augment=True, progress=False)
    assert "held_label" not in plain[0]
    seen_both = False
    for i in range(len(ds)):
        item = ds[i]
        assert item["held_centre"].shape == (16, 3) and item["held_quat"].shape == (16, 4)
        assert item["held_touched"].dtype == torch.int64
        torch.testing.assert_close(item["points"], plain[i]["points"])  # same draw
        valid = item["held_valid"].numpy() > 0.5
        if not valid.any():
            continue
        lab = item["held_label"].numpy()[valid]
        if 0 < lab.mean() < 1 and valid.all():
            seen_both = True
            assert lab.sum() in (8,) or min(lab.sum(), (1 - lab).sum()) < 8
        k, _ = ds.items[i]
        gs = read_acronym_h5(ds.folders[k] / "grasps.h5")
        rot, c0 = item["rotation"].numpy(), item["centroid"].numpy()
        back = item["held_centre"].numpy()[valid] @ rot + c0  # object frame
        d = np.linalg.norm(back[:, None] - gs.centres[None, :, :3, 3], axis=-1)
        assert d.min(1).max() < 1e-5
        j = d.argmin(1)
        np.testing.assert_array_equal(gs.success[j], lab > 0.5)
        # a contact of each within the visibility radius of the item's (noisy) points
        obj_pts = item["points"].numpy() @ rot + c0
        contacts = gs.contacts[j]
        near = np.linalg.norm(contacts[:, :, None] - obj_pts[None, None], axis=-1)
        near = np.nan_to_num(near, nan=1.0).min(-1).min(-1)
        assert near.max() < HELD_VISIBLE_RADIUS + 0.02  # the point noise and dropout
    assert seen_both


def test_colliding_rows_run_into_the_true_mesh_and_clear_the_view(tiny_data):
    """``held_colliding = C``: up to C of the failed rows are labelled grasps pushed deeper
    along their approach, where the open hand meets the object's true mesh (those that
    clear the item's points by the planner's margin first); they are not held, and the
    contact loss skips them (``held_contact_valid`` 0)."""
    from model.data.dataset import COLLIDING_PUSH, GraspViewDataset
    from model.data.mesh import LabelledObject
    from model.geometry import MAX_OPENING, quat_to_matrix
    from model.gripper import PandaHand
    from model.refine import COLLISION_MARGIN

    with pytest.raises(ValueError, match="held_colliding"):
        GraspViewDataset(tiny_data, 256, progress=False, held_grasps=16, held_colliding=9)
    ds = GraspViewDataset(tiny_data, 256, augment=True, progress=False, held_grasps=16,
                          held_colliding=4)
    base = GraspViewDataset(tiny_data, 256, augment=True, progress=False, held_grasps=16)
    hand = PandaHand()
    crashes = blind = 0
    for i in range(len(ds)):
        item, ref = ds[i], base[i]
        torch.testing.assert_close(item["points"], ref["points"])
        valid = item["held_valid"].numpy() > 0.5
        cv = item["held_contact_valid"].numpy() > 0.5
        crash = valid & ~cv
        assert not (cv & ~valid).any() and crash.sum() <= 4
        # the stable half keeps its share
        stable = item["held_label"].numpy()[valid].sum()
        assert stable >= min(8, ref["held_label"].numpy()[ref["held_valid"].numpy() > 0.5].sum())
        if not crash.any():
            continue
        crashes += int(crash.sum())
        assert (item["held_label"].numpy()[crash] == 0).all()
        assert (item["held_touched"].numpy()[crash] == -1).all()
        rot, c0 = item["rotation"].numpy().astype(np.float64), item["centroid"].numpy()
        poses = np.tile(np.eye(4), (int(crash.sum()), 1, 1))
        poses[:, :3, :3] = rot.T @ quat_to_matrix(item["held_quat"].numpy()[crash])
        poses[:, :3, 3] = item["held_centre"].numpy()[crash] @ rot + c0  # object frame
        mesh = LabelledObject.load(ds.folders[ds.items[i][0]]).mesh
        assert hand.collides_with_mesh(poses, mesh, width=MAX_OPENING).all()
        view = item["points"].numpy() @ rot + c0
        clear = ~hand.collides_with_points(poses, view, width=MAX_OPENING,
                                           margin=COLLISION_MARGIN)
        assert not (clear[1:] & ~clear[:-1]).any()  # the ones the view hides come first
        blind += int(clear.sum())
    assert crashes > 0 and crashes > blind
    assert COLLIDING_PUSH[0] > 0


def test_the_contact_loss_skips_colliding_rows_and_the_held_loss_counts_them(tiny_data):
    from model.data.dataset import GraspViewDataset
    from model.train import sample_queries

    ds = GraspViewDataset(tiny_data, 256, augment=False, progress=False, held_grasps=16,
                          held_colliding=8)
    batch = torch.utils.data.default_collate([ds[i] for i in range(len(ds))])
    crash = (batch["held_valid"] > 0.5) & (batch["held_contact_valid"] < 0.5)
    assert crash.any()
    torch.manual_seed(0)
    net = IGSF(tiny_config(use_contact_head=True, use_held_head=True)).eval()
    qidx = sample_queries(batch["grasp_pos"], 16, 1.0, torch.Generator().manual_seed(0))
    with torch.no_grad():
        out = net(batch["points"], query_idx=qidx)
        judged = net.judge_grasps(batch["points"], held_poses(batch), output=out)
        ours = igsf_loss(out, batch, net.cfg.loss, judged)
        masked = {**batch, "held_valid": batch["held_valid"] * batch["held_contact_valid"]}
        del masked["held_contact_valid"]
        ref = igsf_loss(out, masked, net.cfg.loss, judged)
        unmasked = {k: v for k, v in batch.items() if k != "held_contact_valid"}
        everything = igsf_loss(out, unmasked, net.cfg.loss, judged)
    torch.testing.assert_close(ours["contact_ce"], ref["contact_ce"])
    assert not torch.isclose(ours["contact_ce"], everything["contact_ce"])
    torch.testing.assert_close(ours["held_bce"], everything["held_bce"])
    assert not torch.isclose(ours["held_bce"], ref["held_bce"])


@pytest.mark.slow
def test_held_loss_falls_on_a_tiny_generated_set(tiny_data):
    """A few dozen Adam steps on the tiny set's views lower the held judgement's loss
    well below chance."""
    from model.data.dataset import GraspViewDataset
    from model.train import sample_queries

    ds = GraspViewDataset(tiny_data, 512, augment=False, progress=False, held_grasps=16)
    batch = torch.utils.data.default_collate([ds[i] for i in range(len(ds))])
    assert batch["held_valid"].sum() >= 16
    torch.manual_seed(0)
    net = IGSF(tiny_config(use_contact_head=True, use_held_head=True)).train()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    qidx = sample_queries(batch["grasp_pos"], 32, 1.0, torch.Generator().manual_seed(0))
    history = []
    for _ in range(40):
        out = net(batch["points"], query_idx=qidx)
        judged = net.judge_grasps(batch["points"], held_poses(batch), output=out)
        losses = igsf_loss(out, batch, net.cfg.loss, judged)
        opt.zero_grad()
        losses["total"].backward()
        opt.step()
        history.append(float(losses["held_bce"].detach()))
    assert history[0] > 0.6
    assert np.mean(history[-5:]) < 0.5 * history[0], history


# ---- the planner -----------------------------------------------------------------------
def _planner(**kw):
    """The shipped weights in a ``compact-held`` network (a random-init network proposes
    no feasible grasp on the example mug); the judgement as shipped, or as initialised."""
    from model.planner import Planner
    from model.train import _init_weights
    from service.settings import DEFAULT_WEIGHTS

    torch.manual_seed(0)
    net = IGSF(get_config("compact-held"))
    _init_weights(net, str(DEFAULT_WEIGHTS), "cpu")
    return Planner(net, **kw)


def test_planner_blends_the_held_judgement_into_stability():
    """``held_weight = 1``: every returned grasp's stability is the network's held
    judgement of that very pose; 0: the grasp field's ``S`` as before; the paper's
    ranking never reads it."""
    from model.pipeline.network import run_network
    from model.pipeline.preprocess import prepare

    from client.io import read_cloud
    from service.settings import DEFAULT_WEIGHTS

    pts = np.asarray(read_cloud(DEFAULT_WEIGHTS.parents[2] / "examples" / "mug.ply"),
                     np.float32)
    full = _planner(held_weight=1.0)
    out = full.plan(pts, "grasp", num_grasps=4)
    assert len(out.poses) > 0
    prep = prepare(pts, full.num_points, 0.0)
    net = run_network(full.net, [prep], device=full.device, num_queries=full.num_queries,
                      with_contacts=True)[0]
    from model.geometry import quat_to_matrix

    centred = np.tile(np.eye(4), (len(out.poses), 1, 1))
    centred[:, :3, :3] = quat_to_matrix(out.poses[:, 3:])
    centred[:, :3, 3] = out.poses[:, :3] - prep.centroid
    _, h = net.judge(centred, out.widths)
    np.testing.assert_allclose(out.stability, h, atol=1e-5)
    off = _planner(held_weight=0.0).plan(pts, "grasp", num_grasps=4)
    paper = _planner(held_weight=1.0).plan(pts, "grasp", num_grasps=4, mode="igsf_paper")
    np.testing.assert_allclose(paper.stability, _planner().plan(
        pts, "grasp", num_grasps=4, mode="igsf_paper").stability)
    assert not np.allclose(off.stability[:1], out.stability[:1])


def test_held_weight_is_checked():
    from model.planner import Planner

    with pytest.raises(ValueError, match="needs a network with the held judgement"):
        Planner.random_init("compact-contact", held_weight=0.5)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        _planner(held_weight=1.5)


def test_cards_may_set_held_weight():
    from service.hosted import planner_settings

    assert planner_settings({"planner": {"held_weight": 0.5}}) == {"held_weight": 0.5}


def test_auc_on_hand_made_scores():
    from model.evaluate import _auc

    assert _auc(np.array([0.9, 0.8, 0.1, 0.2]), np.array([1, 1, 0, 0])) == 1.0
    assert _auc(np.array([0.1, 0.2, 0.9, 0.8]), np.array([1, 1, 0, 0])) == 0.0
    assert _auc(np.array([0.5, 0.5]), np.array([1, 0])) == 0.5
    assert np.isnan(_auc(np.array([0.5, 0.4]), np.array([1, 1])))


@pytest.mark.slow
def test_evaluation_scores_the_held_judgement(tiny_data):
    from model.data.dataset import GraspViewDataset
    from model.evaluate import evaluate_network

    ds = GraspViewDataset(tiny_data, 256, augment=False, progress=False, held_grasps=16)
    rep = evaluate_network(held_net(), ds, max_views=len(ds), batch_size=2)  # every view
    assert 0.0 <= rep["held_auc"] <= 1.0 and 0.0 <= rep["held_ap"] <= 1.0
    assert rep["held_grasps"] == int(sum(float(ds[i]["held_valid"].sum())
                                         for i in range(len(ds))))


def test_joint_ranking_orders_by_the_chance_of_both():
    """Additive: a grasp sure of the region but likely to slip (S 0.3, task terms 1)
    ties with a steady one that is mostly on it (S 0.9, task terms 0.8); the joint form
    ranks the steady one first (0.72 against 0.3), and with no task term it is S."""
    from model.pipeline.ranking import best_first, ranking_score
    from model.pipeline.types import Candidates

    c = Candidates(np.tile(np.eye(4), (2, 1, 1)), np.full(2, 0.04), np.array([0.3, 0.9]),
                   np.array([1.0, 0.8]), contact_affordance=np.array([1.0, 0.8]),
                   contact_probability=np.array([1.0, 0.8]))
    add = ranking_score(c, lam=1.0, gamma=0.0, mu=1.0, nu=1.0)
    np.testing.assert_allclose(add, [3.3, 3.3])
    joint = ranking_score(c, lam=1.0, gamma=0.0, mu=1.0, nu=1.0, joint=True)
    np.testing.assert_allclose(joint, [0.3, 0.72])
    assert best_first(joint)[0] == 1
    np.testing.assert_allclose(ranking_score(c, lam=0.0, gamma=0.0, mu=0.0, nu=0.0,
                                             joint=True), [0.3, 0.9])


def test_joint_ranking_is_checked_and_read_from_cards():
    from service.hosted import planner_settings

    with pytest.raises(ValueError, match="joint_ranking"):
        _planner(joint_ranking="yes")
    assert planner_settings({"planner": {"joint_ranking": True}}) == {"joint_ranking": True}


# ---- judging only the best candidates ----------------------------------------------------
def test_judge_best_judges_only_the_top_k_and_ranks_the_rest_behind():
    """``judge_best``: the ``k`` candidates the other terms rank best get exactly the
    stream's ``P_c`` and ``S'`` that judging all of them gives; the others count as
    unjudged (``H = 0``, ``P_c = 0``), so none of them outranks a judged candidate of
    equal or better ``S + λA + μA_c``."""
    from model.pipeline.candidates import judge_best, make_scene, network_candidates
    from model.pipeline.network import run_network
    from model.pipeline.preprocess import prepare
    from model.pipeline.ranking import full_scorer

    from client.io import read_cloud
    from service.settings import DEFAULT_WEIGHTS

    pts = np.asarray(read_cloud(DEFAULT_WEIGHTS.parents[2] / "examples" / "mug.ply"),
                     np.float32)
    pl = _planner(held_weight=0.5, contact_head_weight=1.0)
    prep = prepare(pts, pl.num_points, 0.0)
    net = run_network(pl.net, [prep], device=pl.device, num_queries=64,
                      with_contacts=True)[0]
    scene = make_scene(prep, net, "handover", ontology=pl.ontology, hand=pl.hand,
                       rank_contact_stream=True, held_weight=0.5)
    score = full_scorer(1.0, 0.0, 0.0, 1.0)
    every = network_candidates(scene, net)
    lazy = network_candidates(scene, net, judge=False)
    np.testing.assert_allclose(lazy.stability, net.stability)
    assert lazy.contact_probability is None
    k = 16
    best = np.argsort(-score(lazy), kind="stable")[:k]
    judged = judge_best(lazy, scene, score, k)
    np.testing.assert_allclose(judged.stability[best], every.stability[best], atol=1e-6)
    np.testing.assert_allclose(judged.contact_probability[best],
                               every.contact_probability[best], atol=1e-6)
    rest = np.setdiff1d(np.arange(len(lazy)), best)
    np.testing.assert_allclose(judged.stability[rest], 0.5 * net.stability[rest])
    assert (judged.contact_probability[rest] == 0).all()
    assert judge_best(lazy, scene, score, 10_000).stability == pytest.approx(every.stability)


def test_planner_judge_top_k_is_checked_read_from_cards_and_plans():
    from service.hosted import planner_settings

    from client.io import read_cloud
    from service.settings import DEFAULT_WEIGHTS

    for bad in (0, -3, 2.5, True, "64"):
        with pytest.raises(ValueError, match="judge_top_k"):
            _planner(held_weight=0.5, judge_top_k=bad)
    assert planner_settings({"planner": {"judge_top_k": 64}}) == {"judge_top_k": 64}
    pts = np.asarray(read_cloud(DEFAULT_WEIGHTS.parents[2] / "examples" / "mug.ply"),
                     np.float32)
    all_of = _planner(held_weight=0.5, contact_head_weight=1.0)
    every = all_of.plan(pts, "drink", num_grasps=4)
    top = _planner(held_weight=0.5, contact_head_weight=1.0,
                   judge_top_k=all_of.num_queries).plan(pts, "drink", num_grasps=4)
    np.testing.assert_allclose(top.poses, every.poses, atol=1e-6)  # k = all: the same
    few = _planner(held_weight=0.5, contact_head_weight=1.0, judge_top_k=8).plan(
        pts, "drink", num_grasps=4)
    assert 0 < len(few.poses) <= 4 and np.isfinite(few.stability).all()

