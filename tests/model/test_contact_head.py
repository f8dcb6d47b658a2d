"""The grasp field's contact stream (model/grasp_field.py ContactStream, the
``-contact`` configs): shapes, determinism, the finger order under the parallel-jaw flip,
teacher poses, ``contact_target_probability``, its loss, and that the shipped weights
(no stream) load and run exactly as before."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from model.config import CONTACT_SUFFIX, HELD_SUFFIX, config_names, get_config
from model.data.regions import NO_REGION, REGION_INDEX, REGIONS
from model.grasp_field import (
    CONTACT_CLASSES,
    NO_CONTACT,
    contact_target_probability,
    finger_points,
    quat_axes,
)
from model.igsf import IGSF, GraspPoses
from model.losses import contact_loss, contact_teacher_poses, flip_about_approach, igsf_loss

from .test_network import _warm_bn, cloud, tiny_config

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "model" / "weights" / "igsf_compact.safetensors"
REFERENCE = Path(__file__).with_name("shipped_forward_reference.npz")
#: A ``compact`` file without the stream: the ablation set's full model.
COMPACT = ROOT / "model" / "weights" / "igsf_compact_ablation.safetensors"


def contact_net(seed: int = 0) -> IGSF:
    torch.manual_seed(seed)
    return _warm_bn(IGSF(tiny_config(use_contact_head=True)), cloud(2, 128))


# ---- configs -------------------------------------------------------------------------
def test_contact_configs():
    assert get_config("compact").use_contact_head is False
    c = get_config("compact" + CONTACT_SUFFIX)
    assert c.use_contact_head and c.variant == "compact-contact"
    assert c.loss.contact_ce > 0
    ta = get_config("compact-task-agnostic-contact")
    assert ta.use_contact_head and not ta.use_affordance
    assert all(n + CONTACT_SUFFIX in config_names() for n in ("paper", "compact-no-attention"))
    assert not any(get_config(n).use_contact_head for n in config_names()
                   if not n.endswith((CONTACT_SUFFIX, HELD_SUFFIX)))
    with pytest.raises(ValueError, match="use_contact_head"):
        type(c)(use_contact_head="yes")


# ---- forward -------------------------------------------------------------------------
def test_contact_logits_shapes_and_determinism():
    net = contact_net()
    x = cloud(2, 128, seed=3)
    with torch.no_grad():
        a, b = net(x, num_queries=20), net(x, num_queries=20)
    assert a.contact_logits.shape == (2, 20, 2, CONTACT_CLASSES) == (2, 20, 2, len(REGIONS) + 1)
    assert a.contact_logits.dtype == torch.float32 and torch.isfinite(a.contact_logits).all()
    assert torch.equal(a.contact_logits, b.contact_logits)
    assert torch.allclose(a.contact_probs.sum(-1), torch.ones(2, 20, 2), atol=1e-5)
    assert a.point_feats.shape == (2, 128, 32)
    assert "contact_logits" in a.to_dict()
    # arbitrary query points and the single-stream variant carry the stream too
    with torch.no_grad():
        q = net(x, queries=torch.rand(2, 7, 3) * 0.1 - 0.05)
    assert q.contact_logits.shape == (2, 7, 2, CONTACT_CLASSES)
    torch.manual_seed(0)
    single = IGSF(tiny_config(use_contact_head=True, grasp_field=dataclass_replace(
        tiny_config().grasp_field, multi_stream=False))).eval()
    with torch.no_grad():
        assert single(x).contact_logits.shape == (2, 32, 2, CONTACT_CLASSES)


def dataclass_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_without_the_flag_there_is_no_stream():
    net = IGSF(tiny_config()).eval()
    assert net.grasp_field.contact is None
    assert not any(k.startswith("grasp_field.contact") for k in net.state_dict())
    with torch.no_grad():
        out = net(cloud(1, 128))
    assert out.contact_logits is None and out.point_feats is None and out.contact_probs is None
    assert "contact_logits" not in out.to_dict() and "point_feats" not in out.to_dict()
    with pytest.raises(ValueError, match="no contact stream"):
        net.score_contacts(cloud(1, 128), GraspPoses(torch.zeros(1, 1, 3),
                                                     torch.tensor([[[1.0, 0, 0, 0]]]),
                                                     torch.full((1, 1), 0.04)))


def test_pose_streams_draw_the_same_initial_weights_with_the_stream():
    torch.manual_seed(0)
    plain = IGSF(tiny_config()).state_dict()
    torch.manual_seed(0)
    with_stream = IGSF(tiny_config(use_contact_head=True)).state_dict()
    assert all(torch.equal(v, with_stream[k]) for k, v in plain.items()
               if not k.startswith("affordance"))  # the affordance module is built after


def test_fingers_swap_under_the_parallel_jaw_flip_and_score_contacts_matches():
    net = contact_net()
    x = cloud(2, 128, seed=4)
    with torch.no_grad():
        out = net(x, num_queries=16)
        poses = GraspPoses(out.grasp_centres, out.quats, out.widths)
        again = net.score_contacts(x, poses, output=out)
        encoded = net.score_contacts(x, poses)  # encodes the cloud again
        flipped = net.score_contacts(x, GraspPoses(out.grasp_centres,
                                                   flip_about_approach(out.quats), out.widths),
                                     output=out)
        negated = net.score_contacts(x, GraspPoses(out.grasp_centres, -out.quats, out.widths),
                                     output=out)
    assert torch.allclose(again, out.contact_logits, atol=1e-6)
    with torch.no_grad():
        later = net(x, num_queries=16, with_contacts=False)
        assert later.contact_logits is None and later.point_feats is not None
        assert torch.equal(net.score_contacts(x, poses, output=later), again)
    assert torch.allclose(encoded, out.contact_logits, atol=1e-5)
    assert torch.allclose(flipped, out.contact_logits.flip(2), atol=1e-5)
    assert torch.allclose(negated, out.contact_logits, atol=1e-5)


def test_finger_points_follow_the_closing_axis():
    # rotation of 90 deg about z: x -> +y
    q = torch.tensor([[np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]], dtype=torch.float32)
    ax, az = quat_axes(q)
    assert torch.allclose(ax, torch.tensor([[0.0, 1.0, 0.0]]), atol=1e-6)
    assert torch.allclose(az, torch.tensor([[0.0, 0.0, 1.0]]), atol=1e-6)
    f = finger_points(torch.tensor([[0.1, 0.0, 0.0]]), q, torch.tensor([0.04]))
    assert torch.allclose(f, torch.tensor([[[0.1, 0.02, 0.0], [0.1, -0.02, 0.0]]]), atol=1e-6)


def test_contact_poses_stand_in_where_masked():
    net = contact_net()
    x = cloud(1, 128, seed=5)
    idx = torch.arange(0, 128, 16).unsqueeze(0)  # 8 queries
    with torch.no_grad():
        base = net(x, query_idx=idx)
        centres = torch.zeros(1, 8, 3)
        quats = torch.tensor([1.0, 0, 0, 0]).expand(1, 8, 4)
        widths = torch.full((1, 8), 0.03)
        mask = torch.tensor([[True, False] * 4])
        mixed = net(x, query_idx=idx, contact_poses=GraspPoses(centres, quats, widths, mask))
        given = net.score_contacts(x, GraspPoses(centres, quats, widths))
    m = mask[0]
    assert torch.allclose(mixed.contact_logits[0, ~m], base.contact_logits[0, ~m], atol=1e-6)
    assert torch.allclose(mixed.contact_logits[0, m], given[0, m], atol=1e-6)
    # the pose outputs do not change
    assert torch.equal(mixed.quats, base.quats) and torch.equal(mixed.widths, base.widths)


def test_contact_loss_never_reaches_the_pose_streams():
    net = contact_net()
    net.train()
    out = net(cloud(2, 128, seed=6), num_queries=16)
    out.contact_logits.logsumexp(-1).mean().backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0
               for name in ("translation", "rotation", "stability")
               for p in getattr(net.grasp_field, name).parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0
               for p in net.grasp_field.contact.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.encoder.parameters())


# ---- contact_target_probability ------------------------------------------------------
def test_contact_target_probability_on_hand_made_logits():
    big = 30.0
    handle, rim, body = REGION_INDEX["handle"], REGION_INDEX["rim"], REGION_INDEX["body"]
    logits = torch.zeros(4, 2, CONTACT_CLASSES)
    logits[0, 0, handle] = logits[0, 1, handle] = big    # both fingers on the handle
    logits[1, 0, handle] = logits[1, 1, body] = big      # one on the handle, one on the body
    logits[2, 0, handle] = logits[2, 1, NO_CONTACT] = big  # one finger touches nothing
    # grasp 3: uniform -> each finger 1/6 per class
    p = contact_target_probability(logits, ["handle"])
    assert p.shape == (4,)
    np.testing.assert_allclose(p.numpy(), [1.0, 0.0, 0.0, 1 / 36], atol=1e-6)
    both = contact_target_probability(logits, ["handle", "body"])
    np.testing.assert_allclose(both.numpy(), [1.0, 1.0, 0.0, 4 / 36], atol=1e-6)
    # indices work as names do; NumPy in, NumPy (float64) out; batch dims pass through
    np.testing.assert_allclose(contact_target_probability(logits, [handle, body]).numpy(),
                               both.numpy())
    arr = contact_target_probability(logits.numpy(), ("handle", "body"))
    assert isinstance(arr, np.ndarray) and arr.dtype == np.float64
    np.testing.assert_allclose(arr, both.numpy(), atol=1e-6)
    assert contact_target_probability(logits.expand(3, 4, 2, CONTACT_CLASSES),
                                      ["rim"]).shape == (3, 4)
    assert (contact_target_probability(logits, []) == 0).all()
    # a finger split 50/50 between rim and body
    half = torch.full((1, 2, CONTACT_CLASSES), -big)
    half[0, :, rim] = half[0, :, body] = 0.0
    assert contact_target_probability(half, ["rim"]).item() == pytest.approx(0.25)
    with pytest.raises(ValueError, match="unknown region"):
        contact_target_probability(logits, ["lid"])
    with pytest.raises(ValueError, match="shape"):
        contact_target_probability(torch.zeros(4, 2, 5), ["rim"])


# ---- loss ----------------------------------------------------------------------------
def test_contact_loss_counts_none_and_skips_invalid():
    logits = torch.zeros(3, 2, CONTACT_CLASSES)
    logits[0, :, 1] = 10.0
    logits[1, :, NO_CONTACT] = 10.0
    touched = torch.tensor([[1, 1], [NO_REGION, NO_REGION], [0, 0]])
    good = contact_loss(logits, touched, torch.tensor([True, True, False]))
    assert good.item() < 1e-3
    bad = contact_loss(logits, touched, torch.tensor([False, False, True]))
    assert bad.item() == pytest.approx(np.log(CONTACT_CLASSES), rel=1e-5)
    none = contact_loss(logits.requires_grad_(), touched, torch.zeros(3, dtype=torch.bool))
    assert none.item() == 0.0


def _targets(b, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(b, n, generator=g) < 0.5
    return {
        "grasp_pos": pos.float(), "grasp_neg": (~pos).float(),
        "grasp_offset": torch.randn(b, n, 3, generator=g) * 0.01,
        "grasp_quat": torch.nn.functional.normalize(torch.randn(b, n, 4, generator=g), dim=-1),
        "grasp_width": torch.rand(b, n, generator=g) * 0.08,
        "regions": torch.randint(-1, 5, (b, n), generator=g),
        "grasp_touched": torch.randint(-1, 5, (b, n, 2), generator=g),
        "grasp_touched_valid": (pos & (torch.rand(b, n, generator=g) < 0.8)).float(),
    }


def test_igsf_loss_adds_the_contact_term_only_with_the_stream():
    b, n = 2, 128
    t = _targets(b, n)
    x = cloud(b, n, seed=7)
    idx = torch.randint(0, n, (b, 24), generator=torch.Generator().manual_seed(1))
    torch.manual_seed(0)
    plain = IGSF(tiny_config()).train()
    losses = igsf_loss(plain(x, query_idx=idx), t)
    assert "contact_ce" not in losses and list(losses)[-1] == "total"
    net = contact_net()
    net.train()
    teacher = contact_teacher_poses(t, x, idx)
    pos = torch.gather(t["grasp_pos"], 1, idx) > 0.5
    valid = torch.gather(t["grasp_touched_valid"], 1, idx) > 0.5
    assert torch.equal(teacher.mask, pos & valid)
    assert torch.allclose(teacher.centres, torch.gather(x, 1, idx[..., None].expand(b, 24, 3))
                          + torch.gather(t["grasp_offset"], 1, idx[..., None].expand(b, 24, 3)))
    out = net(x, query_idx=idx, contact_poses=teacher)
    losses = igsf_loss(out, t, net.cfg.loss)
    assert losses["contact_ce"] > 0
    others = sum(net.cfg.loss.__dict__[k] * losses[k] for k in
                 ("translation", "rotation", "width", "stability", "region_ce", "region_dice"))
    assert torch.allclose(losses["total"], others + net.cfg.loss.contact_ce * losses["contact_ce"])
    # without the contact targets (older label files) the term is 0
    old = {k: v for k, v in t.items() if not k.startswith("grasp_touched")}
    assert igsf_loss(out, old, net.cfg.loss)["contact_ce"].item() == 0.0
    assert contact_teacher_poses(old, x, idx).mask.sum() == 0


# ---- the shipped weights -------------------------------------------------------------
def _reference_cloud() -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    th = torch.rand(2, 1024, generator=g) * 6.283
    z = torch.rand(2, 1024, generator=g) * 0.12
    pts = torch.stack([0.04 * th.cos(), 0.04 * th.sin(), z], -1)
    pts = pts + 0.002 * torch.randn(2, 1024, 3, generator=g)
    return pts - pts.mean(1, keepdim=True)


@pytest.mark.skipif(not SHIPPED.is_file(), reason=f"no shipped weights at {SHIPPED}")
def test_shipped_weights_load_strictly_and_run_as_recorded():
    """The shipped file (a ``-contact`` or ``-held`` config) holds exactly the network's
    tensors, stream included, and its forward pass (contact logits and the held judgement
    too) equals the one recorded in ``shipped_forward_reference.npz`` when the file was
    made."""
    from safetensors.torch import load_file

    net = IGSF.load_weights(SHIPPED)  # strict
    assert net.cfg.use_contact_head and net.grasp_field.contact is not None
    assert set(load_file(str(SHIPPED))) == set(net.state_dict())
    ref = np.load(REFERENCE)
    with torch.no_grad():
        out = net(torch.from_numpy(_reference_cloud().numpy()), num_queries=64)
    np.testing.assert_array_equal(out.query_idx.numpy(), ref["query_idx"])
    for key in ("offsets", "quats", "stability_logits", "widths", "f_global", "contact_logits"):
        np.testing.assert_allclose(getattr(out, key).numpy(), ref[key], rtol=0, atol=1e-5,
                                   err_msg=key)
    if net.cfg.use_held_head:  # the held judgement of the predicted grasps
        with torch.no_grad():
            _, held = net.judge_grasps(_reference_cloud(), GraspPoses(
                out.grasp_centres, out.quats, out.widths), output=out)
        np.testing.assert_allclose(held.numpy(), ref["held_logits"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(out.region_logits[:, :128].numpy(), ref["region_logits"],
                               rtol=0, atol=1e-5)


@pytest.mark.skipif(not COMPACT.is_file(), reason=f"no compact weights at {COMPACT}")
def test_a_file_without_the_stream_loads_strictly_and_warm_starts_a_contact_network():
    """A ``compact`` file (the ablation set's full model) has no stream tensors and needs
    none; a ``compact-contact`` network initialised from it takes every tensor it has and
    leaves the stream as initialised."""
    from safetensors.torch import load_file

    from model.train import _init_weights

    plain = IGSF.load_weights(COMPACT)  # strict
    assert not plain.cfg.use_contact_head and plain.grasp_field.contact is None
    assert set(load_file(str(COMPACT))) == set(plain.state_dict())
    with torch.no_grad():
        assert plain(_reference_cloud(), num_queries=16).contact_logits is None
    torch.manual_seed(0)
    net = IGSF(get_config("compact-contact"))
    stream = {k: v.clone() for k, v in net.state_dict().items() if ".contact." in k}
    _init_weights(net, str(COMPACT), "cpu")
    state = net.state_dict()
    assert all(torch.equal(v, state[k]) for k, v in plain.state_dict().items())
    assert all(torch.equal(v, state[k]) for k, v in stream.items())
    with pytest.raises(ValueError, match="differs"):
        _init_weights(IGSF(get_config("compact-no-attention-contact")), str(COMPACT), "cpu")


# ---- training on a tiny generated set ------------------------------------------------
@pytest.mark.slow
def test_contact_loss_falls_on_a_tiny_generated_set(tiny_data):
    """Two procedurally generated objects labelled by the real pipeline (40 candidates
    each, ``tiny_data``): a few dozen Adam steps on their views lower the contact loss."""
    from model.data.dataset import GraspViewDataset
    from model.train import sample_queries

    ds = GraspViewDataset(tiny_data, 512, augment=False, progress=False)
    batch = torch.utils.data.default_collate([ds[i] for i in range(len(ds))])
    assert batch["grasp_touched_valid"].sum() >= 8, "too few labelled contacts to fit"
    torch.manual_seed(0)
    net = IGSF(tiny_config(use_contact_head=True)).train()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    qidx = sample_queries(batch["grasp_pos"], 32, 1.0, torch.Generator().manual_seed(0))
    history = []
    for _ in range(30):
        teacher = contact_teacher_poses(batch, batch["points"], qidx)
        losses = igsf_loss(net(batch["points"], query_idx=qidx, contact_poses=teacher),
                           batch, net.cfg.loss)
        opt.zero_grad()
        losses["total"].backward()
        opt.step()
        history.append(float(losses["contact_ce"].detach()))
    assert history[0] > 0.5 * np.log(CONTACT_CLASSES)
    assert np.mean(history[-5:]) < 0.5 * history[0], history
