"""igsf-train end to end on a tiny generated set: outputs, resume, checked weights."""
import json

import numpy as np
import pytest
import torch

from model.planner import Planner
from model.train import TrainConfig, learning_rate, sample_queries, train
from model.weights import WeightsError, load_checked, read_card


def config(tiny_data, out, steps, **kw):
    return TrainConfig(config="compact", data=[str(tiny_data)], val=str(tiny_data), out=str(out),
                       name="tiny", steps=steps, batch_size=2, queries=32, log_every=1,
                       ckpt_every=1, eval_every=100, val_views=2, threads=1, workers=0, **kw)


def test_cosine_decay_runs_from_lr_to_lr_final():
    tc = TrainConfig(steps=100, lr=1e-4, lr_final=1e-5, lr_decay_from=60)
    rates = [learning_rate(tc, s) for s in range(101)]
    assert rates[:61] == [1e-4] * 61
    assert all(a >= b for a, b in zip(rates[60:-1], rates[61:], strict=True))  # never rises
    assert rates[80] == pytest.approx(5.5e-5) and rates[100] == pytest.approx(1e-5)
    assert learning_rate(TrainConfig(steps=100, lr=3e-4), 99) == 3e-4  # constant without it
    with pytest.raises(ValueError, match="lr_final"):
        TrainConfig(lr=1e-4, lr_final=2e-4)
    with pytest.raises(ValueError, match="lr_decay_from"):
        TrainConfig(steps=10, lr_final=1e-5, lr_decay_from=10)


def test_sample_queries_take_positives_first():
    pos = torch.zeros(2, 100)
    pos[0, :10] = 1
    q = sample_queries(pos, 16, 0.5, torch.Generator().manual_seed(0))
    assert q.shape == (2, 16) and q.dtype == torch.long
    assert set(q[0, :8].tolist()) <= set(range(10))  # half the queries are positives
    assert (q >= 0).all() and (q < 100).all()


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(ValueError, match="known"):
        TrainConfig(config="huge")
    with pytest.raises(ValueError, match="held_colliding"):
        TrainConfig(held_colliding=33)
    with pytest.raises(ValueError, match="held_planned"):
        TrainConfig(held_planned=65)
    with pytest.raises(ValueError, match="held_planned"):  # no room for the colliding rows
        TrainConfig(held_colliding=16, held_planned=40)
    TrainConfig(held_colliding=16, held_planned=32)


def test_the_card_records_colliding_rows_only_when_asked():
    from model.train import _cli_args, build_parser

    a = build_parser().parse_args(["--held-colliding", "16"])
    assert a.held_colliding == 16
    assert "--held-colliding" not in _cli_args(TrainConfig())
    args = _cli_args(TrainConfig(config="compact-held", held_colliding=16))
    assert args[args.index("--held-colliding") + 1] == "16"
    assert build_parser().parse_args(["--held-planned", "8"]).held_planned == 8
    assert "--held-planned" not in _cli_args(TrainConfig())
    args = _cli_args(TrainConfig(config="compact-held", held_planned=8))
    assert args[args.index("--held-planned") + 1] == "8"


@pytest.mark.slow
def test_train_resume_and_checked_weights(tiny_data, tmp_path):
    out = tmp_path / "run"
    report = train(config(tiny_data, out, steps=3))
    assert report["step"] == 3 and 0.0 <= report["region_miou"] <= 1.0
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "train_total" in r] == [1, 2, 3]
    # Resume: a longer run continues from the checkpoint instead of starting over.
    train(config(tiny_data, out, steps=5))
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "train_total" in r] == [1, 2, 3, 4, 5]
    assert torch.load(out / "checkpoint.pt", weights_only=True)["step"] == 5
    # A resumed run takes the new rate and schedule, not the rate saved with the optimiser.
    train(config(tiny_data, out, steps=7, lr=5e-5, lr_final=1e-5, lr_decay_from=5))
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    lrs = {r["step"]: r["lr"] for r in rows if "train_total" in r}
    assert lrs[5] == 1e-4 and lrs[6] == pytest.approx(5e-5) and lrs[7] == pytest.approx(3e-5)
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert state["step"] == 7 and state["optim"]["param_groups"][0]["lr"] == pytest.approx(3e-5)

    weights = out / "tiny.safetensors"
    card = read_card(weights)
    assert card["steps"] == 7 and "--lr-final 1e-05" in card["train_command"]
    assert card["config_name"] == "compact" and len(card["sha256"]) == 64
    assert (out / "tiny.md").read_text().startswith("# Model card: tiny")
    planner = Planner.from_weights(weights)
    assert planner.info["sha256"] == card["sha256"]
    cloud = np.random.default_rng(0).normal(size=(500, 3)).astype(np.float32) * 0.03
    assert planner.plan(cloud, "lift", mode="random").poses.shape == (10, 7)

    # A new run initialised from those weights starts at step 0 from them, with the
    # rotation stream in its own, faster parameter group.
    ft = tmp_path / "ft"
    start = {k: v.detach().clone() for k, v in planner.net.named_parameters()}  # no BN stats
    train(config(tiny_data, ft, steps=1, init_from=str(weights), rotation_lr_scale=10.0,
                 lr=1e-9))
    state = torch.load(ft / "checkpoint.pt", weights_only=True)
    assert state["step"] == 1
    assert all(torch.allclose(state["model"][k], v, atol=1e-6) for k, v in start.items())
    groups = state["optim"]["param_groups"]
    assert [g.get("lr_scale", 1.0) for g in groups] == [1.0, 10.0]
    assert groups[1]["lr"] == pytest.approx(1e-8)
    with pytest.raises(ValueError, match="init_from"):
        TrainConfig(init_from=str(tmp_path / "missing.pt"))

    data = bytearray(weights.read_bytes())
    data[-1] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(WeightsError, match="sha256 mismatch"):
        load_checked(weights)


def test_cli_refuses_missing_or_unlabelled_data_before_training(tiny_data, tmp_path, capsys):
    from model.train import main

    empty = tmp_path / "empty"
    empty.mkdir()
    unlabelled = tmp_path / "unlabelled"
    first = sorted(p for p in tiny_data.iterdir() if p.is_dir())[0]
    (unlabelled / first.name).mkdir(parents=True)
    for f in first.iterdir():  # the object without its grasps.h5
        if f.is_file() and f.name != "grasps.h5":
            (unlabelled / first.name / f.name).write_bytes(f.read_bytes())
    base = ["--config", "compact", "--out", str(tmp_path / "run"), "--steps", "1"]
    cases = [
        (["--data", str(tmp_path / "missing")], "is neither an object folder"),
        (["--data", str(empty)], "holds no object folders"),
        (["--data", str(unlabelled)], "igsf-data labels --root"),
        (["--data", str(tiny_data), "--val", str(empty)], "holds no object folders"),
    ]
    for args, msg in cases:
        assert main(base + args) == 2, args
        assert msg in capsys.readouterr().out, args
    assert not (tmp_path / "run").exists()  # refused before anything was written


@pytest.mark.slow
def test_a_contact_config_trains_its_stream_and_exports_it(tiny_data, tmp_path):
    from model.igsf import IGSF

    out = tmp_path / "contact"
    tc = TrainConfig(config="compact-contact", data=[str(tiny_data)], val=str(tiny_data),
                     out=str(out), name="tiny_contact", steps=2, batch_size=2, queries=32,
                     log_every=1, ckpt_every=10, eval_every=100, val_views=2, threads=1,
                     workers=0)
    report = train(tc)
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    train_rows = [r for r in rows if "train_total" in r]
    assert len(train_rows) == 2 and all(r["train_contact_ce"] > 0 for r in train_rows)
    assert "contact_pair_accuracy" in report
    net = IGSF.load_weights(out / "tiny_contact.safetensors")
    assert net.cfg.use_contact_head and net.grasp_field.contact is not None
    assert read_card(out / "tiny_contact.safetensors")["config_name"] == "compact-contact"
    # the planner serves it (its ranking does not read the stream yet)
    planner = Planner.from_weights(out / "tiny_contact.safetensors")
    cloud = np.random.default_rng(0).normal(size=(500, 3)).astype(np.float32) * 0.03
    assert planner.plan(cloud, "lift", mode="random").poses.shape == (10, 7)
