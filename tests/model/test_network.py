"""The IGSF network and its configs (model/config.py, encoder, grasp field, affordance,
igsf.py)."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from model.config import (
    AffordanceConfig,
    EncoderConfig,
    GraspFieldConfig,
    IGSFConfig,
    config_names,
    get_config,
)
from model.data.regions import REGIONS
from model.encoder import LinearNormAct
from model.igsf import IGSF, read_weights_config
from model.losses import igsf_loss
from model.ops import farthest_point_sample, gather_points


def tiny_config(**overrides) -> IGSFConfig:
    """Same structure as the presets, a few thousand parameters, 128 points."""
    cfg = IGSFConfig(
        encoder=EncoderConfig(
            num_points=128, sa_centroids=(64, 32, 16, 8), sa_radii=(0.03, 0.06, 0.12, 0.24),
            sa_nsample=(8, 8, 8, 8),
            sa_mlps=((8, 8, 16), (16, 16, 32), (32, 32, 64), (64, 64, 64)),
            fp_mlps=((32,), (32,), (32,), (32, 32)),
        ),
        grasp_field=GraspFieldConfig(hidden=32, num_queries=32),
        affordance=AffordanceConfig(k=8, edge_widths=(16, 16), embed_dim=16, num_heads=2,
                                    head_hidden=16, attention_keys=32),
        variant="tiny",
    )
    for k, v in overrides.items():
        setattr(cfg, k, v)
    return cfg


def cloud(b: int, n: int, seed: int = 0) -> torch.Tensor:
    """A noisy cylinder-ish object, centred, metres."""
    g = torch.Generator().manual_seed(seed)
    th = torch.rand(b, n, generator=g) * 6.283
    z = torch.rand(b, n, generator=g) * 0.12
    pts = torch.stack([0.04 * th.cos(), 0.04 * th.sin(), z], -1)
    pts = pts + 0.002 * torch.randn(b, n, 3, generator=g)
    return pts - pts.mean(1, keepdim=True)


def _warm_bn(model: IGSF, x: torch.Tensor) -> IGSF:
    """One train-mode pass so batch-norm running stats are not the defaults."""
    model.train()
    with torch.no_grad():
        model(x)
    return model.eval()


# ---- configs -------------------------------------------------------------------------
def test_paper_preset_is_table_2():
    c = get_config("paper")
    e = c.encoder
    assert e.num_points == 2048
    assert e.sa_centroids == (512, 256, 128, 64)
    assert e.sa_radii == (0.1, 0.2, 0.4, 0.8)
    assert e.sa_mlps == ((64, 64, 128), (128, 128, 256), (256, 256, 512), (512, 512, 1024))
    assert e.global_dim == 1024 and e.point_dim == 512
    assert c.affordance.attention and c.affordance.attention_keys == 0 and c.affordance.k == 20


def test_compact_preset_same_structure_smaller():
    p, c = get_config("paper").encoder, get_config("compact").encoder
    assert c.num_layers == p.num_layers and c.num_points == 1024
    assert all(a <= b for a, b in zip(c.sa_centroids, p.sa_centroids, strict=True))
    assert c.global_dim < p.global_dim and c.point_dim < p.point_dim


def test_variant_presets():
    assert get_config("compact-no-attention").affordance.attention is False
    assert get_config("compact-single-stream").grasp_field.multi_stream is False
    ta = get_config("compact-task-agnostic")
    assert ta.use_affordance is False and ta.loss.region_ce == 0 and ta.loss.region_dice == 0
    assert get_config("compact-no-multitask").multitask is False
    assert {"paper", "compact", "compact-no-attention", "compact-single-stream",
            "compact-task-agnostic", "compact-no-multitask"} <= set(config_names())
    assert all(get_config(n).variant == n for n in config_names())


def test_unknown_config_lists_known_names():
    with pytest.raises(ValueError) as e:
        get_config("huge")
    assert "huge" in str(e.value) and "compact-no-attention" in str(e.value)


@pytest.mark.parametrize("name", config_names())
def test_config_json_round_trip(name):
    c = get_config(name)
    back = IGSFConfig.from_json(c.to_json())
    assert back == c and back.to_dict() == c.to_dict()


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: EncoderConfig(sa_radii=(0.1, -0.2, 0.4, 0.8)), "sa_radii"),
        (lambda: EncoderConfig(sa_centroids=(256, 512, 64, 32)), "sa_centroids"),
        (lambda: EncoderConfig(sa_nsample=(16, 16, 16)), "sa_nsample"),
        (lambda: EncoderConfig(norm="layer"), "norm"),
        (lambda: EncoderConfig(num_points=100), "sa_centroids"),
        (lambda: GraspFieldConfig(hidden=0), "hidden"),
        (lambda: GraspFieldConfig(multi_stream="yes"), "multi_stream"),
        (lambda: AffordanceConfig(embed_dim=64, num_heads=3), "num_heads"),
        (lambda: AffordanceConfig(num_regions=4), "num_regions"),
        (lambda: IGSFConfig(variant=""), "variant"),
        (lambda: IGSFConfig(grasp_field=GraspFieldConfig(num_queries=5000)), "num_queries"),
        (lambda: IGSFConfig(affordance=AffordanceConfig(attention_keys=4096)), "attention_keys"),
    ],
)
def test_config_validation_names_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_from_dict_rejects_unknown_fields():
    d = get_config("compact").to_dict()
    d["encoder"]["radius"] = 1.0
    with pytest.raises(ValueError, match="radius"):
        IGSFConfig.from_dict(d)


# ---- forward -------------------------------------------------------------------------
def _check_output(out, b, n, q, cfg):
    assert out.query_points.shape == (b, q, 3)
    assert out.query_idx.shape == (b, q) and out.query_idx.dtype == torch.long
    assert out.grasp_centres.shape == (b, q, 3) and out.offsets.shape == (b, q, 3)
    assert out.quats.shape == (b, q, 4)
    assert out.stability_logits.shape == (b, q) and out.widths.shape == (b, q)
    assert out.f_global.shape == (b, cfg.encoder.global_dim)
    if cfg.use_affordance:
        assert out.region_logits.shape == (b, n, len(REGIONS))
    for t in (out.grasp_centres, out.quats, out.stability_logits, out.widths, out.f_global):
        assert t.dtype == torch.float32 and torch.isfinite(t).all()
    assert torch.allclose(out.quats.norm(dim=-1), torch.ones(b, q), atol=1e-5)
    assert ((out.widths > 0) & (out.widths < 0.08)).all()
    assert torch.allclose(out.grasp_centres, out.query_points + out.offsets)


def test_compact_forward_shapes():
    cfg = get_config("compact")
    torch.manual_seed(0)
    model = _warm_bn(IGSF(cfg), cloud(2, cfg.encoder.num_points))
    with torch.no_grad():
        out = model(cloud(2, cfg.encoder.num_points, seed=1))
    _check_output(out, 2, cfg.encoder.num_points, cfg.grasp_field.num_queries, cfg)
    probs = out.region_probs
    assert torch.allclose(probs.sum(-1), torch.ones(2, cfg.encoder.num_points), atol=1e-5)


def test_paper_forward_shapes_batch_one():
    cfg = get_config("paper")
    torch.manual_seed(0)
    model = IGSF(cfg).eval()
    with torch.no_grad():
        out = model(cloud(1, cfg.encoder.num_points))
    _check_output(out, 1, 2048, cfg.grasp_field.num_queries, cfg)
    assert out.f_global.shape == (1, 1024)


def test_eval_is_deterministic_and_fps_ordered_is_equivalent():
    cfg = tiny_config()
    torch.manual_seed(0)
    model = _warm_bn(IGSF(cfg), cloud(2, 128))
    x = cloud(2, 128, seed=3)
    with torch.no_grad():
        a, b = model(x), model(x)
        for f in ("grasp_centres", "quats", "stability_logits", "widths", "region_logits"):
            assert torch.equal(getattr(a, f), getattr(b, f))
        ordered = gather_points(x, farthest_point_sample(x, 128))
        c, d = model(ordered), model(ordered, fps_ordered=True)
        assert torch.equal(c.query_idx, d.query_idx)
        assert torch.allclose(c.quats, d.quats) and torch.allclose(c.region_logits, d.region_logits)


def test_default_queries_are_the_fps_subset():
    cfg = tiny_config()
    model = IGSF(cfg).eval()
    x = cloud(1, 128)
    with torch.no_grad():
        out = model(x, num_queries=20)
        assert torch.equal(out.query_idx, farthest_point_sample(x, 20))
        more = model(x, num_queries=100)  # more than the first SA layer's 64 centroids
        assert torch.equal(more.query_idx, farthest_point_sample(x, 100))


def test_arbitrary_query_points():
    cfg = tiny_config()
    torch.manual_seed(0)
    model = _warm_bn(IGSF(cfg), cloud(2, 128))
    x = cloud(2, 128, seed=4)
    q = torch.rand(2, 7, 3) * 0.1 - 0.05
    with torch.no_grad():
        out = model(x, queries=q)
        assert out.query_idx is None and out.quats.shape == (2, 7, 4)
        assert torch.equal(out.query_points, q)
        # at the cloud's own points, interpolation reproduces the gathered features
        idx = torch.arange(0, 128, 9).expand(2, -1)
        at_pts = model(x, queries=gather_points(x, idx))
        by_idx = model(x, query_idx=idx)
        assert torch.allclose(at_pts.quats, by_idx.quats, atol=1e-4)
        assert torch.allclose(at_pts.grasp_centres, by_idx.grasp_centres, atol=1e-5)
    with pytest.raises(ValueError, match="either queries or query_idx"):
        model(x, queries=q, query_idx=idx)
    with pytest.raises(ValueError, match="points must have shape"):
        model(x[0])


def test_batch_norm_folding_matches_unfolded():
    layer = LinearNormAct(5, 7)
    layer.norm.running_mean.normal_()
    layer.norm.running_var.uniform_(0.5, 2.0)
    layer.norm.weight.data.normal_()
    layer.eval()
    x = torch.randn(11, 5)
    ref = torch.relu(layer.norm(layer.linear(x)))
    assert torch.allclose(layer(x), ref, atol=1e-5)


@pytest.mark.parametrize("name", ["compact-no-attention", "compact-single-stream",
                                  "compact-task-agnostic", "compact-no-multitask"])
def test_variants_build_and_run(name):
    cfg = get_config(name)
    torch.manual_seed(0)
    model = IGSF(cfg).eval()
    with torch.no_grad():
        out = model(cloud(1, cfg.encoder.num_points))
    _check_output(out, 1, cfg.encoder.num_points, cfg.grasp_field.num_queries, cfg)
    if name.endswith("task-agnostic"):
        assert out.region_logits is None and out.region_probs is None
        assert model.affordance is None and "affordance" not in model.parameter_counts()
    if name.endswith("no-attention"):
        assert model.affordance.attn is None
    if name.endswith("single-stream"):
        assert hasattr(model.grasp_field, "trunk")
        assert not hasattr(model.grasp_field, "rotation")


def test_no_multitask_decouples_the_gradients():
    def encoder_grad_from_region_loss(cfg):
        torch.manual_seed(0)
        model = IGSF(cfg).train()
        out = model(cloud(2, 128))
        out.region_logits.logsumexp(-1).mean().backward()
        return sum(p.grad.abs().sum() for p in model.encoder.parameters() if p.grad is not None)

    assert encoder_grad_from_region_loss(tiny_config()) > 0
    assert encoder_grad_from_region_loss(tiny_config(multitask=False)) == 0


def test_save_load_round_trip(tmp_path):
    cfg = tiny_config()
    torch.manual_seed(0)
    model = _warm_bn(IGSF(cfg), cloud(2, 128))
    path = tmp_path / "w" / "tiny.safetensors"
    model.save_weights(path, metadata={"note": "test"})
    assert read_weights_config(path) == cfg
    back = IGSF.load_weights(path, map_location="cpu")
    assert back.cfg == cfg and back.config is back.cfg and not back.training
    assert IGSF.from_weights(path).cfg == cfg
    x = cloud(2, 128, seed=5)
    with torch.no_grad():
        a, b = model(x), back(x)
    for f in ("grasp_centres", "quats", "stability_logits", "widths", "region_logits", "f_global"):
        assert torch.equal(getattr(a, f), getattr(b, f))
    other = IGSF(tiny_config(use_affordance=False))
    with pytest.raises(ValueError, match="differs"):
        other.load_weights(path)
    fresh = IGSF(cfg)
    assert fresh.load_weights(path) is fresh
    assert all(torch.equal(p, q) for p, q in zip(fresh.state_dict().values(),
                                                 model.state_dict().values(), strict=True))


def test_non_igsf_file_rejected(tmp_path):
    from safetensors.torch import save_file

    path = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(2)}, str(path))
    with pytest.raises(ValueError, match="not an IGSF weights file"):
        IGSF.load_weights(path)


def test_parameter_counts():
    model = IGSF(tiny_config())
    counts = model.parameter_counts()
    assert set(counts) == {"encoder", "grasp_field", "affordance", "total"}
    assert counts["total"] == sum(v for k, v in counts.items() if k != "total")
    assert counts["total"] == model.num_parameters() == model.num_parameters(trainable_only=True)


def test_single_training_step_updates_all_heads():
    cfg = tiny_config()
    torch.manual_seed(0)
    model = IGSF(cfg).train()
    b, n = 2, 128
    targets = {
        "grasp_pos": torch.rand(b, n) < 0.5, "grasp_neg": torch.rand(b, n) < 0.3,
        "grasp_offset": torch.randn(b, n, 3) * 0.01, "grasp_quat": torch.randn(b, n, 4),
        "grasp_width": torch.rand(b, n) * 0.08, "regions": torch.randint(-1, 5, (b, n)),
    }
    loss = igsf_loss(model(cloud(b, n)), targets, cfg.loss)["total"]
    loss.backward()
    for name in ("encoder", "grasp_field", "affordance"):
        grads = [p.grad for p in getattr(model, name).parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads), name
    assert dataclasses.asdict(cfg) == dataclasses.asdict(model.cfg)
