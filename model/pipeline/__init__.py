"""The planner's stages, in the order they run (docs/design.md §5).

One module per stage; each takes the record the stage before it produced and returns
the one the next stage needs (:mod:`model.pipeline.types`):

1. :mod:`~model.pipeline.preprocess`: the raw cloud (finite rows, degeneracy check,
   FPS to the network's ``N`` points, centred) → :class:`Prepared`.
2. :mod:`~model.pipeline.network`: one forward pass for a batch of prepared clouds →
   :class:`NetworkOutput` per cloud.
3. :mod:`~model.pipeline.candidates`: the cloud's :class:`Scene` (task map, constraints)
   and the candidate grasps with their ``S(G)``, ``A(G)`` (and ``θ(G)`` when ranked) →
   :class:`Candidates`.
4. :mod:`~model.pipeline.ranking`: the ranking score ``S + λA − γθ`` → the candidates,
   scored and best first.
5. :mod:`~model.pipeline.refinement`: task-conditioned refinement and the constraint
   flags, best first, in chunks until enough are feasible → :class:`Checked`.
6. :mod:`~model.pipeline.feasibility`: the feasible, distinct grasps, best first →
   :class:`Selection`.
7. :mod:`~model.pipeline.response`: back to the input frame → ``PlanOutput``.

:class:`model.planner.Planner` runs them; the research baselines
(:mod:`model.baselines`) swap the candidates and ranking stages and skip refinement.
Everything here is NumPy except the network stage.
"""
from .types import Candidates, Checked, NetworkOutput, Prepared, Recipe, Scene, Selection

__all__ = ["Candidates", "Checked", "NetworkOutput", "Prepared", "Recipe", "Scene",
           "Selection"]
