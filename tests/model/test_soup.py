"""Weight interpolation of a network and its fine-tune (model/soup.py, ``igsf-soup``)."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from model.igsf import IGSF
from model.soup import interpolate_state, main, write_soup
from model.weights import WeightsError, load_checked, read_card, write_card
from tests.model.test_network import cloud, tiny_config


def _pair(tmp_path, seed_b: int = 1):
    """A tiny base network and a "fine-tune" of it (its weights moved by a seeded step),
    each saved with a card."""
    torch.manual_seed(0)
    base = IGSF(tiny_config()).eval()
    tuned = IGSF(tiny_config()).eval()
    tuned.load_state_dict(base.state_dict())
    g = torch.Generator().manual_seed(seed_b)
    with torch.no_grad():
        for p in tuned.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
        for name, buf in tuned.named_buffers():
            if buf.is_floating_point() and "running_var" in name:
                buf.mul_(1.5)
    paths = []
    for name, net in (("base", base), ("tuned", tuned)):
        path = tmp_path / name / "igsf_tiny.safetensors"
        net.save_weights(path)
        write_card(path, {"name": "igsf_tiny", "version": name, "config_name": "tiny",
                          "metrics": {"top1_precision": 0.5}})
        paths.append(path)
    return base, tuned, paths


def test_interpolation_is_exact_at_the_ends_and_linear_between():
    a = {"w": torch.tensor([0.0, 2.0]), "n": torch.tensor(3)}
    b = {"w": torch.tensor([4.0, -2.0]), "n": torch.tensor(7)}
    assert torch.equal(interpolate_state(a, b, 0.0)["w"], a["w"])
    assert torch.equal(interpolate_state(a, b, 1.0)["w"], b["w"])
    mid = interpolate_state(a, b, 0.25)
    assert torch.allclose(mid["w"], torch.tensor([1.0, 1.0]))
    assert int(mid["n"]) == 7  # integer buffers (BN step counters) come from the tuned
    assert mid["w"].dtype == torch.float32


@pytest.mark.parametrize("alpha", [-0.1, 1.5, float("nan")])
def test_alpha_outside_the_unit_interval_is_refused(alpha):
    a = {"w": torch.zeros(2)}
    with pytest.raises(ValueError, match="alpha must lie in"):
        interpolate_state(a, a, alpha)


def test_mismatched_tensors_are_refused():
    with pytest.raises(ValueError, match="different tensors"):
        interpolate_state({"w": torch.zeros(2)}, {"v": torch.zeros(2)}, 0.5)
    with pytest.raises(ValueError, match="'w'"):
        interpolate_state({"w": torch.zeros(2)}, {"w": torch.zeros(3)}, 0.5)


def test_soup_file_loads_checked_and_sits_between_its_parents(tmp_path):
    base, tuned, (pb, pt) = _pair(tmp_path)
    out = tmp_path / "soup" / "igsf_tiny.safetensors"
    card = write_soup(pb, pt, 0.75, out)
    net, loaded = load_checked(out)  # the card's sha256 matches the file
    assert loaded["sha256"] == card["sha256"]
    assert card["soup"]["alpha"] == 0.75 and "metrics" not in card
    sb, st, ss = base.state_dict(), tuned.state_dict(), net.state_dict()
    for k, v in ss.items():
        if v.is_floating_point():
            torch.testing.assert_close(v, 0.25 * sb[k] + 0.75 * st[k], rtol=1e-5, atol=1e-6)
    # the soup's outputs differ from both parents' and are deterministic
    x = cloud(1, 128)
    with torch.no_grad():
        o1, o2 = net(x).stability_logits, net(x).stability_logits
        assert torch.equal(o1, o2)
        assert not torch.allclose(o1, base(x).stability_logits)
        assert not torch.allclose(o1, tuned(x).stability_logits)


def test_alpha_zero_reproduces_the_base_network(tmp_path):
    base, _, (pb, pt) = _pair(tmp_path)
    out = tmp_path / "soup0" / "igsf_tiny.safetensors"
    write_soup(pb, pt, 0.0, out)
    net, _ = load_checked(out)
    x = cloud(1, 128, seed=3)
    with torch.no_grad():
        assert torch.allclose(net(x).quats, base(x).quats, atol=1e-6)


def test_different_configs_and_tampered_files_are_refused(tmp_path):
    _, _, (pb, pt) = _pair(tmp_path)
    other = tmp_path / "other" / "igsf_tiny.safetensors"
    cfg = dataclasses.replace(tiny_config(), variant="tiny_other")
    IGSF(cfg).save_weights(other)
    write_card(other, {"name": "other"})
    with pytest.raises(WeightsError, match="different configs"):
        write_soup(pb, other, 0.5, tmp_path / "x" / "s.safetensors")
    with pytest.raises(WeightsError, match="overwrite an input"):
        write_soup(pb, pt, 0.5, pt)
    pt.write_bytes(pt.read_bytes()[:-8] + b"\0" * 8)
    with pytest.raises(WeightsError, match="sha256 mismatch"):
        write_soup(pb, pt, 0.5, tmp_path / "y" / "s.safetensors")


def test_cli_writes_a_card_and_explains_bad_input(tmp_path, capsys):
    _, _, (pb, pt) = _pair(tmp_path)
    out = tmp_path / "cli" / "igsf_tiny.safetensors"
    assert main(["--base", str(pb), "--tuned", str(pt), "--alpha", "0.5", "--out", str(out),
                 "--name", "igsf_tiny_soup"]) == 0
    assert read_card(out)["name"] == "igsf_tiny_soup"
    assert "wrote" in capsys.readouterr().out
    assert main(["--base", str(pb), "--tuned", str(pt), "--alpha", "2", "--out",
                 str(tmp_path / "bad.safetensors")]) == 2
    assert "alpha must lie in [0, 1]" in capsys.readouterr().out
    assert main(["--base", str(tmp_path / "missing.safetensors"), "--tuned", str(pt),
                 "--alpha", "0.5", "--out", str(tmp_path / "m.safetensors")]) == 2
    assert "not found" in capsys.readouterr().out
