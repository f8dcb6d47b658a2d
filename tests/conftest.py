"""Shared fixtures: a tiny labelled data set (two training objects, two views each),
generated once per test session with the real pipeline."""
import pytest


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    from model.data.cli import main

    out = tmp_path_factory.mktemp("tiny_data")
    assert main(["all", "--split", "train", "--count", "2", "--candidates", "40",
                 "--views", "2", "--out", str(out)]) == 0
    return out
