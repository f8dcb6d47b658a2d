"""The training loss, eq. 17 (model/losses.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from model import geometry
from model.config import AffordanceConfig, EncoderConfig, GraspFieldConfig, IGSFConfig
from model.data.regions import NO_REGION
from model.igsf import IGSF
from model.losses import dice_loss, flip_about_approach, igsf_loss, quat_multiply, rotation_loss


def _rand_quats(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return F.normalize(torch.randn(n, 4, generator=g, dtype=torch.float64), dim=-1)


def _axis_angle(axis, angle: float) -> torch.Tensor:
    a = torch.as_tensor(axis, dtype=torch.float64)
    a = a / a.norm()
    return torch.cat([torch.tensor([math.cos(angle / 2)], dtype=torch.float64),
                      a * math.sin(angle / 2)])


def test_quat_multiply_is_matrix_product():
    a, b = _rand_quats(20, 1), _rand_quats(20, 2)
    ab = quat_multiply(a, b)
    ra, rb, rab = (geometry.quat_to_matrix(q.numpy()) for q in (a, b, ab))
    np.testing.assert_allclose(ra @ rb, rab, atol=1e-12)


def test_flip_is_180_degrees_about_approach_axis():
    q = _rand_quats(20, 3)
    flipped = geometry.quat_to_matrix(flip_about_approach(q).numpy())
    np.testing.assert_allclose(flipped, geometry.flip_about_approach(geometry.quat_to_matrix(
        q.numpy())), atol=1e-12)
    # the approach axis (third column) is unchanged, the closing axis reversed
    r = geometry.quat_to_matrix(q.numpy())
    np.testing.assert_allclose(flipped[..., 2], r[..., 2], atol=1e-12)
    np.testing.assert_allclose(flipped[..., 0], -r[..., 0], atol=1e-12)


def test_rotation_loss_invariances():
    q, t = _rand_quats(50, 4), _rand_quats(50, 5)
    base = rotation_loss(q, t)
    assert torch.allclose(rotation_loss(q, -t), base)
    assert torch.allclose(rotation_loss(-q, t), base)
    assert torch.allclose(rotation_loss(q, flip_about_approach(t)), base)
    assert torch.allclose(rotation_loss(q, -flip_about_approach(t)), base)
    assert torch.allclose(rotation_loss(t, t), torch.zeros(50, dtype=t.dtype), atol=1e-7)
    assert torch.allclose(rotation_loss(flip_about_approach(t), t),
                          torch.zeros(50, dtype=t.dtype), atol=1e-7)
    # unnormalised targets are fine
    assert torch.allclose(rotation_loss(q, 3.0 * t), base)


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0)])
def test_rotation_loss_positive_for_90_degree_error(axis):
    t = _rand_quats(10, 6)
    q = quat_multiply(t, _axis_angle(axis, math.pi / 2))
    loss = rotation_loss(q, t)
    assert (loss > 0.1).all()
    # equals 1 - cos(θ/2) for the geodesic angle (min over the flip)
    r1, r2 = (geometry.quat_to_matrix(x.numpy()) for x in (q, t))
    theta = geometry.rotation_angle_between(r1, r2, symmetric=True)
    np.testing.assert_allclose(loss.numpy(), 1 - np.cos(theta / 2), atol=1e-9)


def test_dice_plus_ce_decreases_toward_perfect_prediction():
    g = torch.Generator().manual_seed(0)
    labels = torch.randint(0, 5, (2, 50), generator=g)
    labels[0, :5] = NO_REGION
    valid = labels != NO_REGION
    noise = torch.randn(2, 50, 5, generator=g)
    perfect = F.one_hot(labels.clamp_min(0), 5).float() * 8.0
    losses = []
    for alpha in np.linspace(0, 1, 6):
        logits = (1 - alpha) * noise + alpha * perfect
        ce = F.cross_entropy(logits.reshape(-1, 5), labels.reshape(-1), ignore_index=NO_REGION)
        losses.append(float(ce + dice_loss(logits.softmax(-1), labels, valid)))
    assert all(b < a for a, b in zip(losses, losses[1:], strict=False))
    assert losses[-1] < 0.05


def _tiny() -> IGSFConfig:
    return IGSFConfig(
        encoder=EncoderConfig(num_points=96, sa_centroids=(48, 24, 12, 6),
                              sa_radii=(0.03, 0.06, 0.12, 0.24), sa_nsample=(8, 8, 8, 6),
                              sa_mlps=((16, 16), (32, 32), (32, 64), (64, 64)),
                              fp_mlps=((32,), (32,), (32,), (32,))),
        grasp_field=GraspFieldConfig(hidden=32, num_queries=48),
        affordance=AffordanceConfig(k=8, edge_widths=(16, 16), embed_dim=16, num_heads=2,
                                    head_hidden=16),
        variant="tiny",
    )


def _batch(b: int = 2, n: int = 96, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    th = torch.rand(b, n, generator=g) * 6.283
    z = torch.rand(b, n, generator=g) * 0.1
    pts = torch.stack([0.04 * th.cos(), 0.04 * th.sin(), z], -1)
    pts = pts - pts.mean(1, keepdim=True)
    pos = pts[..., 2] > 0.0  # the upper half is graspable
    regions = torch.where(pts[..., 2] > 0.03, 1, 3)  # rim above, body below
    regions[:, :4] = NO_REGION
    targets = {
        "grasp_pos": pos,
        "grasp_neg": ~pos,
        "grasp_offset": -0.5 * pts * torch.tensor([1.0, 1.0, 0.0]),  # towards the axis
        "grasp_quat": _axis_angle((0, 1, 0), math.pi / 2).float().expand(b, n, 4).clone(),
        "grasp_width": torch.full((b, n), 0.05),
        "regions": regions,
    }
    return pts, targets


def test_loss_components_and_masks():
    cfg = _tiny()
    torch.manual_seed(0)
    model = IGSF(cfg).eval()
    pts, tg = _batch()
    with torch.no_grad():
        out = model(pts)
    comps = igsf_loss(out, tg, cfg.loss)
    assert set(comps) == {"translation", "rotation", "width", "stability", "region_ce",
                          "region_dice", "total"}
    assert all(torch.isfinite(v) and v.dim() == 0 for v in comps.values())
    w = cfg.loss
    total = (w.translation * comps["translation"] + w.rotation * comps["rotation"]
             + w.width * comps["width"] + w.stability * comps["stability"]
             + w.region_ce * comps["region_ce"] + w.region_dice * comps["region_dice"])
    assert torch.allclose(comps["total"], total)

    # NaN placeholders in the pose targets of non-positive points do not leak
    nan_tg = dict(tg)
    for k in ("grasp_offset", "grasp_quat", "grasp_width"):
        v = tg[k].clone()
        v[~tg["grasp_pos"]] = float("nan")
        nan_tg[k] = v
    c_nan = igsf_loss(out, nan_tg, cfg.loss)
    assert all(torch.allclose(c_nan[k], comps[k]) for k in comps)
    model.train()
    pred = model(pts)
    igsf_loss(pred, nan_tg, cfg.loss)["total"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    model.eval()

    no_pos = dict(tg, grasp_pos=torch.zeros_like(tg["grasp_pos"]))
    c2 = igsf_loss(out, no_pos, cfg.loss)
    assert c2["translation"] == 0 and c2["rotation"] == 0 and c2["width"] == 0

    # unlabelled queries do not enter the stability loss
    unl = dict(tg, grasp_neg=torch.zeros_like(tg["grasp_neg"]))
    base = igsf_loss(out, unl, cfg.loss)["stability"]
    out.stability_logits[~torch.gather(tg["grasp_pos"], 1, out.query_idx)] += 5.0
    assert torch.allclose(igsf_loss(out, unl, cfg.loss)["stability"], base)


def test_grasp_set_scores_the_member_nearest_the_prediction():
    # Two stable grasps touch every point: approach from the left and from the right.
    # The single-target loss pulls the prediction to their mean (from above); the set
    # loss is zero at either mode and follows that member's offset and width.
    cfg = _tiny()
    torch.manual_seed(0)
    model = IGSF(cfg).eval()
    pts, tg = _batch()
    b, n = tg["grasp_pos"].shape
    left = _axis_angle((0, 1, 0), math.pi / 2).float()
    right = _axis_angle((0, 1, 0), -math.pi / 2).float()
    with torch.no_grad():
        out = model(pts)
    q = out.query_idx.shape[1]
    out.quats = right.expand(b, q, 4).clone()
    out.offsets = torch.full((b, q, 3), 0.01)
    out.widths = torch.full((b, q), 0.03)
    single = dict(tg, grasp_quat=left.expand(b, n, 4).clone())
    with_set = dict(single,
                    grasp_set_valid=tg["grasp_pos"].float()[..., None].expand(b, n, 2).clone(),
                    grasp_set_quat=torch.stack([left.expand(b, n, 4), right.expand(b, n, 4)], 2),
                    grasp_set_offset=torch.stack([torch.zeros(b, n, 3),
                                                  torch.full((b, n, 3), 0.01)], 2),
                    grasp_set_width=torch.stack([torch.full((b, n), 0.05),
                                                 torch.full((b, n), 0.03)], 2))
    c1, c2 = igsf_loss(out, single, cfg.loss), igsf_loss(out, with_set, cfg.loss)
    assert c1["rotation"] > 0.25  # the left grasp is 180° from the right one
    assert c2["rotation"] < 1e-6 and c2["translation"] < 1e-6 and c2["width"] < 1e-6
    # a member that is not valid is never picked
    masked = dict(with_set, grasp_set_valid=with_set["grasp_set_valid"] * torch.tensor([1., 0.]))
    c3 = igsf_loss(out, masked, cfg.loss)
    assert torch.allclose(c3["rotation"], c1["rotation"])
    # a point with no valid member keeps its single target
    none = dict(with_set, grasp_set_valid=torch.zeros(b, n, 2))
    assert torch.allclose(igsf_loss(out, none, cfg.loss)["rotation"], c1["rotation"])


def test_loss_input_errors():
    cfg = _tiny()
    model = IGSF(cfg).eval()
    pts, tg = _batch()
    with torch.no_grad():
        out = model(pts)
        arbitrary = model(pts, queries=pts[:, :5] + 0.001)
    with pytest.raises(ValueError, match="grasp_width"):
        igsf_loss(out, {k: v for k, v in tg.items() if k != "grasp_width"})
    with pytest.raises(ValueError, match="query_idx"):
        igsf_loss(arbitrary, tg)


def test_task_agnostic_has_no_region_loss():
    cfg = _tiny()
    cfg.use_affordance = False
    model = IGSF(cfg).eval()
    pts, tg = _batch()
    with torch.no_grad():
        comps = igsf_loss(model(pts), tg, cfg.loss)
    assert comps["region_ce"] == 0 and comps["region_dice"] == 0


def test_a_few_adam_steps_lower_the_loss():
    cfg = _tiny()
    torch.manual_seed(0)
    model = IGSF(cfg).train()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    pts, tg = _batch(b=4)
    history = []
    for _ in range(12):
        comps = igsf_loss(model(pts), tg, cfg.loss)
        opt.zero_grad()
        comps["total"].backward()
        opt.step()
        history.append({k: float(v.detach()) for k, v in comps.items()})
    assert history[-1]["total"] < 0.8 * history[0]["total"]
    for k in ("translation", "rotation", "stability", "region_ce"):
        assert history[-1][k] < history[0][k], k
