"""Significance (docs/design.md §7): paired t-tests over object-task pairs, Holm-Bonferroni
corrected over the family of comparisons made for one metric.

Input is a per-pair table per method, ``{method: {(object, task): value}}`` (e.g.
``metrics.metric_values(metrics.pair_table(rows), "ta")``). A comparison uses the pairs
both methods have a finite value for. When every paired difference is zero the test is
undefined; it is reported with ``t = 0``, ``p = 1``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from itertools import combinations
from typing import Mapping, Optional, Sequence

import numpy as np


@dataclass
class PairedTest:
    a: str
    b: str
    metric: str
    n: int  # pairs in the comparison
    mean_a: float
    mean_b: float
    mean_diff: float  # mean of a - b
    t: float
    p: float  # two-sided, uncorrected
    p_holm: float  # Holm-Bonferroni over the family
    reject: bool  # p_holm < alpha

    def as_dict(self) -> dict:
        return asdict(self)


def paired_tests(
    tables: Mapping[str, Mapping[tuple, float]],
    metric: str = "",
    reference: Optional[str] = None,
    alpha: float = 0.05,
    comparisons: Optional[Sequence[tuple[str, str]]] = None,
) -> list[PairedTest]:
    """Paired t-tests (``scipy.stats.ttest_rel``) between methods, Holm-corrected
    (``statsmodels.stats.multitest.multipletests``) over all comparisons made.

    ``reference`` compares it against every other method; without it every pair of
    methods is compared; ``comparisons`` lists ``(a, b)`` explicitly. Tests with fewer
    than two common pairs have NaN p-values and stay out of the correction.
    """
    from scipy.stats import ttest_rel
    from statsmodels.stats.multitest import multipletests

    names = list(tables)
    if len(names) < 2:
        raise ValueError(f"paired tests need at least two methods, got {names}")
    if comparisons is None:
        if reference is not None:
            if reference not in tables:
                raise ValueError(f"reference {reference!r} is not among the methods {names}")
            comparisons = [(reference, m) for m in names if m != reference]
        else:
            comparisons = list(combinations(names, 2))
    out: list[PairedTest] = []
    for a, b in comparisons:
        ta, tb = tables[a], tables[b]
        keys = sorted(k for k in set(ta) & set(tb) if _finite(ta[k]) and _finite(tb[k]))
        xa = np.array([ta[k] for k in keys], dtype=np.float64)
        xb = np.array([tb[k] for k in keys], dtype=np.float64)
        n = len(keys)
        ma = float(xa.mean()) if n else math.nan
        mb = float(xb.mean()) if n else math.nan
        if n < 2:
            t, p = math.nan, math.nan
        elif np.allclose(xa - xb, 0.0):
            t, p = 0.0, 1.0
        else:
            res = ttest_rel(xa, xb)
            t, p = float(res.statistic), float(res.pvalue)
        out.append(
            PairedTest(a, b, metric, n, ma, mb, ma - mb if n else math.nan, t, p, math.nan, False)
        )
    valid = [i for i, r in enumerate(out) if _finite(r.p)]
    if valid:
        reject, p_holm, _, _ = multipletests([out[i].p for i in valid], alpha=alpha, method="holm")
        for i, rj, ph in zip(valid, reject, p_holm, strict=True):
            out[i].p_holm = float(ph)
            out[i].reject = bool(rj)
    return out


def _finite(v) -> bool:
    return (
        v is not None and isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v)
    )


def format_p(p: float) -> str:
    """``p < 0.001`` style for tables."""
    if not _finite(p):
        return "n/a"
    if p < 0.001:
        return "< 0.001"
    return f"{p:.3f}"
