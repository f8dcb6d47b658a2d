"""``igsf serve`` refuses bad settings before it starts anything; ``IGSF_NUM_QUERIES``,
``IGSF_LAM`` and ``IGSF_ANTIPODAL_WEIGHT`` reach every hosted planner."""
import pytest

from service.cli import main
from service.core import load_planners
from service.settings import DEFAULT_WEIGHTS, Settings


def test_num_queries_reaches_the_planners():
    planners = load_planners(Settings(random_init="compact", grpc_port=0, num_queries=512))
    assert [p.num_queries for p in planners.values()] == [512]
    default = load_planners(Settings(random_init="compact", grpc_port=0))
    assert [p.num_queries for p in default.values()] == [256]  # the config's training count



def test_ranking_weights_reach_the_planners(monkeypatch, capsys):
    from model.planner import ANTIPODAL_WEIGHT

    from model.planner import DEFAULT_LAM

    planners = load_planners(Settings(random_init="compact", grpc_port=0, antipodal_weight=0,
                                      lam=3.5))
    assert [(p.antipodal_weight, p.lam) for p in planners.values()] == [(0.0, 3.5)]
    default = load_planners(Settings(random_init="compact", grpc_port=0))
    assert [(p.antipodal_weight, p.lam) for p in default.values()] == [(ANTIPODAL_WEIGHT,
                                                                        DEFAULT_LAM)]
    for var in ("IGSF_ANTIPODAL_WEIGHT", "IGSF_LAM"):
        for bad in ("-0.1", "nan"):
            monkeypatch.setenv(var, bad)
            assert main(["serve", "--random-init", "compact", "--grpc-port", "0"]) == 2, var
            assert "bad setting" in capsys.readouterr().err
        monkeypatch.delenv(var)


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no shipped weights")
def test_serve_refuses_more_queries_than_points(monkeypatch, capsys):
    monkeypatch.setenv("IGSF_NUM_QUERIES", "5000")
    assert main(["serve", "--port", "0", "--grpc-port", "0"]) == 2
    assert "num_queries 5000 is more than model 'igsf' sees (1024 points" in \
        capsys.readouterr().err


def test_serve_refuses_a_bad_num_queries(monkeypatch, capsys):
    monkeypatch.setenv("IGSF_NUM_QUERIES", "0")
    assert main(["serve", "--random-init", "compact", "--grpc-port", "0"]) == 2
    assert "bad setting" in capsys.readouterr().err
