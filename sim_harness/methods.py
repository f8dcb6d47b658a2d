"""Methods of the paper's tables and what each sends to the service (docs/design.md §7, §9).

A method is a ``(model, mode, refine)`` triple for the request: ``model`` a hosted model
name (None = the service's default model), ``mode`` a planner mode. Any other method
name is taken as the name of a hosted model, planned in mode ``igsf`` (so a user can
benchmark a variant the service hosts without editing this table).

The ablation names assume the service hosts the variants under these model names
(``IGSF_MODELS='{"task_agnostic": "...", "no_attention": "...", ...}'``). The variants
are trained with a shorter budget than the shipped default, so Table 6 compares the
network ablations with ``igsf_ablation``: the full model trained with that same budget
(hosted as ``ablation_full``). ``no_refine`` is the shipped default without refinement
and ``igsf_paper_ranking`` the shipped default ranked by the paper's ``S + λA`` (no
contact affordance); both compare with ``igsf``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from .clutter import CLUTTER_TAG


@dataclass(frozen=True)
class Method:
    name: str
    model: Optional[str]
    mode: Optional[str]
    refine: bool = True
    label: str = ""
    table: str = "ablation"  # "main" (Table 3) or "ablation" (Table 6)
    #: How the planner makes this method's grasps (the report's method table).
    recipe: str = ""


_M = Method
_FULL = ("grasp field candidates ranked by S' + λA + μA_c + νP_c − γθ (the model card's "
         "weights; A_c: the task affordance where each finger pad touches first, the worse "
         "finger; P_c: the contact stream's probability that both fingers touch targets; "
         "S' = (1 − ξ)S + ξH, H the stream's held judgement), refined toward the task "
         "region, feasibility-filtered")
METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        _M("random", None, "random", True, "Random", "main",
           "uniform positions in the cloud's bounding box and uniform rotations, as drawn"),
        _M("stability_only", None, "stability_only", True, "Stability-only", "main",
           "grasp field candidates ranked by S alone, no refinement, feasibility-filtered"),
        _M("affordance_only", None, "affordance_only", True, "Affordance-only", "main",
           "from the affordance map alone: DBSCAN clusters of the task region, candidates on "
           "the observed surface of each cluster oriented from local PCA and normals (closing "
           "across the part, centre between the two surface hits), ranked by A; no "
           "stability, no refinement; feasibility-filtered"),
        _M("task_agnostic", "task_agnostic", "igsf", True, "Task-agnostic", "main",
           "the full model's recipe with a network trained without the affordance stream "
           "(A = 0)"),
        _M("igsf", None, "igsf", True, "IGSF (ours)", "main", _FULL),
        # Table 6 ablations.
        _M("igsf_ablation", "ablation_full", "igsf", True, "IGSF, ablation budget"),
        _M("no_affordance", "task_agnostic", "igsf", True, "w/o affordance"),
        _M("no_refine", None, "igsf", False, "w/o refinement"),
        _M("igsf_paper_ranking", None, "igsf_paper", True, "w/ the paper's ranking S + λA",
           "ablation", "as IGSF, ranked by the paper's S + λA (no A_c, no θ)"),
        _M("no_attention", "no_attention", "igsf", True, "w/o attention"),
        _M("single_stream", "single_stream", "igsf", True, "w/o multi-stream"),
        _M("no_multitask", "no_multitask", "igsf", True, "w/o multi-task loss"),
    )
}
#: Table 3's rows, in the paper's order.
MAIN_METHODS = ("random", "stability_only", "affordance_only", "task_agnostic", "igsf")
#: The same-budget reference of the network ablations, and the ablations it is the
#: reference of (their weights come from the same short recipe).
ABLATION_REFERENCE = "igsf_ablation"
NETWORK_ABLATIONS = ("no_affordance", "no_attention", "single_stream", "no_multitask")


def resolve(
    name: str,
    model: Optional[str] = None,
    mode: Optional[str] = None,
    refine: Optional[bool] = None,
) -> Method:
    """The method called ``name``, with any explicit overrides applied."""
    if not name or "|" in name or "/" in name:
        raise ValueError(f"method name {name!r} must be non-empty without '|' or '/'")
    base = METHODS.get(name) or Method(name, name, "igsf", True, name)
    return Method(
        base.name,
        model if model is not None else base.model,
        mode if mode is not None else base.mode,
        base.refine if refine is None else refine,
        base.label or name,
        base.table,
        base.recipe,
    )


def label(name: str) -> str:
    """Display name; ``igsf@floating`` -> ``IGSF (ours), floating hand``;
    ``igsf+clutter`` -> ``IGSF (ours), clutter``."""
    clutter = name.endswith(CLUTTER_TAG)
    base, _, robot = name.removesuffix(CLUTTER_TAG).partition("@")
    m = METHODS.get(base)
    text = m.label if m else base
    text = (
        f"{text}, {robot} hand" if robot == "floating" else (f"{text}, {robot}" if robot else text)
    )
    return f"{text}, clutter" if clutter else text
