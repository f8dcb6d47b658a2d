"""Paired t-tests with Holm-Bonferroni, against a hand-computed example."""

from __future__ import annotations

import math

import pytest

from sim_harness.stats import format_p, paired_tests


def test_paired_t_test_matches_hand_computation():
    pairs = [("o1", "t"), ("o2", "t"), ("o3", "t"), ("o4", "t")]
    a = dict(zip(pairs, [1.0, 2.0, 3.0, 4.0], strict=True))
    b = dict(zip(pairs, [0.0, 1.0, 1.0, 2.0], strict=True))
    # d = [1, 1, 2, 2]: mean 1.5, sample sd sqrt(1/3), t = 1.5 / (sqrt(1/3) / 2) = 3 sqrt(3).
    (r,) = paired_tests({"a": a, "b": b}, "gsr", reference="a")
    assert r.n == 4 and r.mean_diff == pytest.approx(1.5)
    assert r.t == pytest.approx(3 * math.sqrt(3))
    # Two-sided p of Student's t with 3 dof: 2 * (1 - F(5.196)) = 0.013846...
    assert r.p == pytest.approx(0.013846, abs=2e-6)
    assert r.p_holm == pytest.approx(r.p)  # a family of one


def test_holm_correction_over_the_family():
    pairs = [(f"o{i}", "t") for i in range(6)]
    ref = dict(zip(pairs, [10.0, 11.0, 12.0, 13.0, 14.0, 15.0], strict=True))
    tables = {
        "ref": ref,
        "x": dict(zip(pairs, [9.0, 10.5, 10.0, 12.0, 13.5, 13.0], strict=True)),
        "y": dict(zip(pairs, [10.2, 10.0, 12.5, 12.0, 14.6, 14.0], strict=True)),
        "z": dict(zip(pairs, [0.0, 1.0, 3.0, 2.0, 5.0, 4.0], strict=True)),
    }
    rs = paired_tests(tables, "ta", reference="ref")
    assert [r.b for r in rs] == ["x", "y", "z"]
    p = [r.p for r in rs]
    # Holm by hand: sort ascending, multiply the k-th smallest by (m - k), keep monotone.
    order = sorted(range(3), key=lambda i: p[i])
    adj, running = [0.0] * 3, 0.0
    for k, i in enumerate(order):
        running = max(running, min(1.0, (3 - k) * p[i]))
        adj[i] = running
    assert [r.p_holm for r in rs] == pytest.approx(adj)
    assert rs[2].reject and rs[2].p_holm < 0.001


def test_missing_pairs_and_identical_methods():
    pairs = [("o1", "t"), ("o2", "t"), ("o3", "t")]
    a = dict(zip(pairs, [50.0, 60.0, float("nan")], strict=True))
    b = dict(zip(pairs, [50.0, 60.0, 70.0], strict=True))
    c = {pairs[0]: 1.0}
    rs = paired_tests({"a": a, "b": b, "c": c}, "gsr", reference="a")
    ab, ac = rs
    assert ab.n == 2 and ab.t == 0.0 and ab.p == 1.0  # NaN pair dropped; no difference
    assert ac.n == 1 and math.isnan(ac.p) and math.isnan(ac.p_holm)
    with pytest.raises(ValueError):
        paired_tests({"a": a}, "gsr")
    assert format_p(0.0001) == "< 0.001" and format_p(0.0421) == "0.042"


def test_network_ablations_compare_with_the_same_budget_reference():
    from sim_harness.report import _comparisons

    methods = ["random", "igsf", "igsf_ablation", "no_attention", "no_affordance", "no_refine",
               "single_stream"]
    assert _comparisons(methods, "igsf") == [
        ("igsf", "random"), ("igsf", "igsf_ablation"), ("igsf_ablation", "no_attention"),
        ("igsf_ablation", "no_affordance"), ("igsf", "no_refine"),
        ("igsf_ablation", "single_stream")]
    # Without the same-budget reference every method compares with the default.
    assert _comparisons(["igsf", "no_attention"], "igsf") == [("igsf", "no_attention")]


def test_failure_breakdown_separates_sagging_from_dropping():
    from sim_harness.report import failure_breakdown

    def row(success, touching, aligned=True):
        return {"status": "ok", "task": "lift", "top": {"valid": True},
                "plan": {"n_grasps": 3},
                "flags": {"success": success, "targets": ["body"], "task_aligned": aligned},
                "execution": {"touching_both": touching,
                              "closing": {"n_points": [2, 3], "touched": ["body", "rim"]}}}

    out = failure_breakdown([row(False, False), row(False, True), row(False, True),
                             row(True, True), row(True, True, aligned=False)])
    assert out["n"] == 5
    assert out["outcomes"] == {"dropped / slipped": 1, "held, sagged below 0.1 m": 2,
                               "held, wrong region": 1, "held, task-aligned": 1}
    assert out["wrong_regions"] == {"lift: body/rim": 1}
