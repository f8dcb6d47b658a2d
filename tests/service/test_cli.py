"""``igsf serve`` refuses bad settings before it starts anything; ``IGSF_NUM_QUERIES``
reaches every hosted planner."""
import pytest

from service.cli import main
from service.core import load_planners
from service.settings import DEFAULT_WEIGHTS, Settings


def test_num_queries_reaches_the_planners():
    planners = load_planners(Settings(random_init="compact", grpc_port=0, num_queries=512))
    assert [p.num_queries for p in planners.values()] == [512]
    default = load_planners(Settings(random_init="compact", grpc_port=0))
    assert [p.num_queries for p in default.values()] == [256]  # the config's training count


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
