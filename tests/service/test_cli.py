"""``igsf serve`` refuses bad settings before it starts anything; each hosted model's
planner settings (``num_queries``, ``lam``, ``antipodal_weight``) come from the
``"planner"`` section of its weights card, and the old server-wide variables
(``IGSF_NUM_QUERIES``, ``IGSF_LAM``, ``IGSF_ANTIPODAL_WEIGHT``) are refused."""
import json

import pytest

from service.cli import main
from service.hosted import load_planners
from service.settings import DEFAULT_WEIGHTS, Settings


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """Random-init compact weights with a card (no planner section)."""
    import torch

    from model.config import get_config
    from model.igsf import IGSF
    from model.weights import write_card

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "tiny.safetensors"
    IGSF(get_config("compact")).save_weights(path)
    write_card(path, {"name": "tiny", "version": "1", "config_name": "compact",
                      "config": {"encoder": {"num_points": 1024}}})
    return path


def with_planner(weights, tmp_path, planner: dict):
    """A copy of ``weights`` whose card has this ``"planner"`` section."""
    import shutil

    from model.weights import read_card

    path = tmp_path / weights.name
    shutil.copy(weights, path)
    card = {**read_card(weights), "planner": planner}
    path.with_suffix(".json").write_text(json.dumps(card))
    return path


def test_num_queries_reaches_the_planners(weights, tmp_path):
    path = with_planner(weights, tmp_path, {"num_queries": 512})
    planners = load_planners(Settings(weights=path, grpc_port=0, device="cpu"))
    assert [p.num_queries for p in planners.values()] == [512]
    default = load_planners(Settings(random_init="compact", grpc_port=0))
    assert [p.num_queries for p in default.values()] == [256]  # the config's training count


def test_ranking_weights_reach_the_planners(weights, tmp_path, monkeypatch, capsys):
    from model.planner import ANTIPODAL_WEIGHT, DEFAULT_LAM

    path = with_planner(weights, tmp_path, {"antipodal_weight": 0, "lam": 3.5})
    planners = load_planners(Settings(weights=path, grpc_port=0, device="cpu"))
    assert [(p.antipodal_weight, p.lam) for p in planners.values()] == [(0.0, 3.5)]
    default = load_planners(Settings(random_init="compact", grpc_port=0))
    assert [(p.antipodal_weight, p.lam) for p in default.values()] == [(ANTIPODAL_WEIGHT,
                                                                        DEFAULT_LAM)]
    for var in ("IGSF_ANTIPODAL_WEIGHT", "IGSF_LAM"):
        for value in ("-0.1", "nan", "1.5"):  # any value: the setting is gone
            monkeypatch.setenv(var, value)
            assert main(["serve", "--random-init", "compact", "--grpc-port", "0"]) == 2, var
            err = capsys.readouterr().err
            assert "bad setting" in err and "weights card" in err
        monkeypatch.delenv(var)


def test_each_model_reads_its_own_card(weights, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = with_planner(weights, tmp_path / "a", {"lam": 2.0})
    b = with_planner(weights, tmp_path / "b", {"antipodal_weight": 0.01, "num_queries": 128})
    planners = load_planners(Settings(weights=a, models={"contact": b}, grpc_port=0,
                                      device="cpu"))
    assert (planners["igsf"].lam, planners["igsf"].antipodal_weight) == (2.0, 0.0)
    assert planners["igsf"].num_queries == 256
    assert (planners["contact"].lam, planners["contact"].antipodal_weight) == (1.0, 0.01)
    assert planners["contact"].num_queries == 128


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no shipped weights")
def test_the_shipped_card_plans_with_the_planner_defaults():
    from model.planner import ANTIPODAL_WEIGHT, DEFAULT_LAM
    from model.weights import read_card
    from service.hosted import planner_settings

    kw = planner_settings(read_card(DEFAULT_WEIGHTS))
    assert kw.get("lam", DEFAULT_LAM) == DEFAULT_LAM
    assert kw.get("antipodal_weight", ANTIPODAL_WEIGHT) == ANTIPODAL_WEIGHT


def test_serve_refuses_more_queries_than_points(weights, tmp_path, capsys):
    path = with_planner(weights, tmp_path, {"num_queries": 5000})
    assert main(["serve", "--weights", str(path), "--port", "0", "--grpc-port", "0"]) == 2
    assert "num_queries 5000 is more than model 'igsf' sees (1024 points" in \
        capsys.readouterr().err


def test_serve_refuses_an_unknown_planner_setting(weights, tmp_path, capsys):
    from service.hosted import PLANNER_SETTINGS

    path = with_planner(weights, tmp_path, {"lambda": 2.0})
    assert main(["serve", "--weights", str(path), "--port", "0", "--grpc-port", "0"]) == 2
    assert f"unknown key(s) lambda; allowed: {', '.join(PLANNER_SETTINGS)}" in \
        capsys.readouterr().err


def test_serve_refuses_a_bad_num_queries(monkeypatch, capsys):
    monkeypatch.setenv("IGSF_NUM_QUERIES", "0")
    assert main(["serve", "--random-init", "compact", "--grpc-port", "0"]) == 2
    assert "bad setting" in capsys.readouterr().err
