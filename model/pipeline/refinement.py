"""Stage 5, refinement: the task-conditioned refinement of the ranked candidates
(:func:`model.refine.refine`, docs/design.md §5.4) and the constraint flags of every
candidate examined.

The candidates are taken best first, ``chunk`` at a time, until the chunks seen hold
``num_grasps`` feasible grasps that survive the feasibility stage's suppression of
near-duplicates, or every candidate has been seen. A usual request touches one or two
chunks, and an object whose best-scored grasps all collide (a bottle too wide for the
hand at its body) still gets the feasible ones further down the list. The refinement
checks the constraints itself (it backs a step off when the moved grasp breaks one), so
the flags come out of this stage either way; the feasibility stage applies them.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Optional

import numpy as np

from ..refine import (NO_REGION_REASON, Region, RefineParams, RefineResult, centre_on_axis,
                      refine, task_region)
from .feasibility import distinct
from .ranking import Scorer, best_first
from .types import Candidates, Checked, Scene


def refine_and_check(ranked: Candidates, scene: Scene, *, params: Optional[RefineParams],
                     score: Scorer, num_grasps: int, chunk: int) -> Checked:
    """Refine (with ``params``; None: no refinement) and flag the ``ranked`` candidates
    (best first) chunk by chunk until enough are feasible. A refined grasp is scored
    again with ``score``."""
    reason = ranked.reason
    region = None
    if params is not None:  # one clustering for every chunk; no region, nothing to refine
        region = task_region(scene.points, scene.task_map, params,
                             clusters=scene.clusters(params))
        if region is None:
            params = None
            reason = reason or NO_REGION_REASON
    step = max(1, chunk)
    parts: list[Checked] = []
    n_ok = 0
    for s0 in range(0, len(ranked), step):
        cands = ranked.take(slice(s0, s0 + step))
        part = (_refine_chunk(cands, scene, params, region, score) if params is not None
                else _check_chunk(cands, scene))
        parts.append(part)
        n_ok += int(part.feasible.sum())
        if n_ok >= num_grasps and _enough_distinct(parts, num_grasps):
            break
    if not parts:
        z = np.zeros(0, bool)
        return Checked(ranked, z, z, z, z, reason=reason)
    return Checked.concat(parts, reason)


def _check_chunk(cands: Candidates, scene: Scene) -> Checked:
    fl = scene.constraints.check(cands.poses, lazy=True)
    return Checked(cands, np.zeros(len(cands), bool), fl["collision_free"], fl["inside"],
                   fl["above_support"])


def _refine_chunk(cands: Candidates, scene: Scene, params: RefineParams, region: Region,
                  score: Scorer) -> Checked:
    w = cands.widths

    def affordance_of(poses, idx):
        return scene.affordance(poses, w[idx])

    r = refine(cands.poses, cands.stability, scene.points, scene.task_map, scene.constraints,
               params, affordance=affordance_of, current_affordance=cands.affordance,
               region=region)
    if scene.axis is not None and scene.centre_refused > 0:
        w = _centre_refused(r, w, scene)
    moved = r.refined
    aff, theta, ac = cands.affordance, cands.contact_angles, cands.contact_affordance
    pc = cands.contact_probability
    stab = cands.stability
    if moved.any():  # only the moved grasps have a new A(G) (and θ, A_c, P_c, if ranked)
        aff = aff.copy()
        new_aff, new_ac = scene.affordances(r.poses[moved], w[moved])
        aff[moved] = new_aff
        if theta is not None:
            theta = theta.copy()
            theta[moved] = scene.contact_angles(r.poses[moved])
        if ac is not None:  # measured only where the scene ranks contacts: new_ac is too
            ac = ac.copy()
            ac[moved] = new_ac
        if pc is not None or scene.judge_of is not None:
            field = (cands.field_stability if cands.field_stability is not None
                     else cands.stability)
            new_pc, new_s = scene.judged(r.poses[moved], w[moved], field[moved])
            if pc is not None:
                pc = pc.copy()
                pc[moved] = new_pc
            if scene.judge_of is not None:  # a moved grasp is judged again where it is now
                stab = stab.copy()
                stab[moved] = new_s
    out = replace(cands, poses=r.poses, widths=w, affordance=aff, contact_angles=theta,
                  contact_affordance=ac, contact_probability=pc, stability=stab)
    out = replace(out, scores=score(out))
    return Checked(out, moved, r.collision_free, r.inside, r.above_support)


#: How far (m) a centred grasp may back off along its approach to clear the object.
CENTRING_BACK_OFF = (0.0, 0.005, 0.01)


def _centre_refused(r: RefineResult, widths: np.ndarray, scene: Scene) -> np.ndarray:
    """Give each refused grasp of ``r`` a second chance, in place: moved along its closing
    axis to centre the object's vertical axis between its fingers
    (:func:`model.refine.centre_on_axis`), it is kept (as refined) at the first pose of
    :data:`CENTRING_BACK_OFF` that is feasible and clears the hidden estimate by the
    collision margin too (a centred grasp holds the body deep, its palm near the side
    the camera missed). A grasp the network put off-centre on a round body often has
    one finger in the body's far side; centred, both have the same room. Returns the
    widths: a centred grasp's spans what it spanned before, about its new centre (at
    most the hand's opening)."""
    refused = np.flatnonzero(~(r.collision_free & r.inside & r.above_support))
    if not len(refused):
        return widths
    poses, moved = centre_on_axis(r.poses[refused], scene.axis, scene.centre_refused)
    if not moved.any():
        return widths
    idx, centred = refused[moved], poses[moved]
    shift = np.einsum("kj,kj->k", centred[:, :3, 3] - r.poses[idx, :3, 3], centred[:, :3, 0])
    widths = np.array(widths, dtype=np.float64, copy=True)
    todo = np.ones(len(idx), dtype=bool)
    for back in CENTRING_BACK_OFF:  # as centred, then shallower along the approach
        if not todo.any():
            break
        tried = np.array(centred[todo], copy=True)
        tried[:, :3, 3] -= back * tried[:, :3, 2]
        ok = scene.constraints.check(tried, lazy=True)["collision_free"]  # all three hold
        if ok.any():
            ok[ok] = scene.constraints.clear_of_hidden(tried[ok])
        which = np.flatnonzero(todo)[ok]
        take = idx[which]
        r.poses[take] = tried[ok]
        for flags in (r.refined, r.collision_free, r.inside, r.above_support):
            flags[take] = True
        widths[take] = np.minimum(widths[take] + 2.0 * np.abs(shift[which]),
                                  scene.hand.max_opening)
        todo[which] = False
    return widths


def _enough_distinct(parts: list[Checked], num_grasps: int) -> bool:
    """Whether the feasible grasps of ``parts`` hold ``num_grasps`` distinct ones."""
    poses = np.concatenate([p.candidates.poses[p.feasible] for p in parts])
    scores = np.concatenate([p.candidates.scores[p.feasible] for p in parts])
    return len(distinct(poses, best_first(scores), num_grasps)) >= num_grasps
