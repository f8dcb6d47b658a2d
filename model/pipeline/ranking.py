"""Stage 4, ranking: one score per candidate, and the candidates best first.

The full model's score is :func:`ranking_score`,
``S(G) + λ·A(G) + μ·A_c(G) + ν·P_c(G) − γ·θ(G)``: paper eq. 5, the contact affordance
``A_c`` (the task affordance where each finger pad touches first, the worse of the two,
so that a grasp straddling the target region and another scores low) and the antipodal
term θ, both of :mod:`model.contacts`, and ``P_c``, the learned contact stream's
probability that both fingers touch the task's target regions. The
refinement stage scores the grasps it moves again with the same function, after it has
measured their ``A(G)`` (and ``θ(G)``, ``A_c(G)``) anew, so every term here must be a
function of the :class:`Candidates` record.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from .types import Candidates

#: λ, the weight of the task affordance A in the full model's ranking.
DEFAULT_LAM = 1.0

#: μ, the weight of the contact affordance ``A_c`` (:func:`model.contacts.contact_affordance`:
#: the task affordance where each pad touches first, the worse finger) in the full
#: model's ranking. 0 here is the paper's ranking; the shipped card sets its own
#: (``planner.contact_weight``).
CONTACT_WEIGHT = 0.0

#: γ, per degree of contact angle θ, in the full model's ranking. 0 by default (the
#: paper's ``S + λA``); set per planner (``Planner(antipodal_weight=...)``). Its measured
#: effect: docs/results.md.
ANTIPODAL_WEIGHT = 0.0

Scorer = Callable[[Candidates], np.ndarray]


#: ν, the weight of ``P_c`` (the contact stream's probability that both fingers touch
#: the task's target regions, :func:`model.grasp_field.contact_target_probability`);
#: 0 here, set per card (``planner.contact_head_weight``) for weights with the stream.
CONTACT_HEAD_WEIGHT = 0.0

#: ξ, how much of the full model's stability is the contact stream's held judgement ``H``
#: (``S' = (1 - ξ) S + ξ H``, ``S`` the grasp field's): 0 here, set per card
#: (``planner.held_weight``) for weights with it (the ``-held`` configs).
HELD_WEIGHT = 0.0


def ranking_score(c: Candidates, *, lam: float, gamma: float, mu: float = 0.0,
                  nu: float = 0.0, joint: bool = False) -> np.ndarray:
    """``S + λ·A + μ·A_c + ν·P_c − γ·θ`` of each candidate ``(K,)``, float64. ``A_c``,
    ``P_c`` and ``θ`` count only when the candidates carry them (the planner measures
    them only for ``μ > 0``, ``ν > 0`` and ``γ > 0``).

    ``joint``: ``S · T − γ·θ`` instead, ``T = (λ·A + μ·A_c + ν·P_c) / (λ + μ + ν)`` over
    the terms present (``T = 1`` when all their weights are 0): with ``S`` a probability of
    holding and ``T`` one of serving the task, the ranking orders by (an estimate of) the
    chance of both, so a likely slip is not bought back by a sure region."""
    terms = [(lam, c.affordance)]
    if c.contact_affordance is not None:
        terms.append((mu, c.contact_affordance))
    if c.contact_probability is not None:
        terms.append((nu, c.contact_probability))
    if joint:
        total = sum(w for w, _ in terms)
        task = (sum(w * np.asarray(v, np.float64) for w, v in terms) / total if total > 0
                else 1.0)
        score = np.asarray(c.stability, np.float64) * task
    else:
        score = c.stability + sum(w * v for w, v in terms)
    if c.contact_angles is not None:
        score = score - gamma * c.contact_angles
    return np.asarray(score, np.float64)


def full_scorer(lam: float, gamma: float, mu: float = 0.0, nu: float = 0.0,
                joint: bool = False) -> Scorer:
    """The full model's scorer with weights ``λ``, ``γ``, ``μ`` and ``ν`` (``joint``: the
    product form of :func:`ranking_score`)."""
    def score(c: Candidates) -> np.ndarray:
        return ranking_score(c, lam=lam, gamma=gamma, mu=mu, nu=nu, joint=joint)

    return score


def best_first(scores: np.ndarray) -> np.ndarray:
    """Indices of ``scores`` from the highest down; ties keep their order."""
    return np.argsort(-scores, kind="stable")


def rank(c: Candidates, score: Scorer) -> Candidates:
    """The candidates scored by ``score`` and sorted best first."""
    s = score(c)
    return replace(c, scores=s).take(best_first(s))
