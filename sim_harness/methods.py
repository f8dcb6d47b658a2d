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


@dataclass(frozen=True)
class Method:
    name: str
    model: Optional[str]
    mode: Optional[str]
    refine: bool = True
    label: str = ""
    table: str = "ablation"  # "main" (Table 3) or "ablation" (Table 6)


_M = Method
METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        _M("random", None, "random", True, "Random", "main"),
        _M("stability_only", None, "stability_only", True, "Stability-only", "main"),
        _M("affordance_only", None, "affordance_only", True, "Affordance-only", "main"),
        _M("task_agnostic", "task_agnostic", "igsf", True, "Task-agnostic", "main"),
        _M("igsf", None, "igsf", True, "IGSF (ours)", "main"),
        # Table 6 ablations.
        _M("igsf_ablation", "ablation_full", "igsf", True, "IGSF, ablation budget"),
        _M("no_affordance", "task_agnostic", "igsf", True, "w/o affordance"),
        _M("no_refine", None, "igsf", False, "w/o refinement"),
        _M("igsf_paper_ranking", None, "igsf_paper", True, "w/ the paper's ranking S + λA"),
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
    )


def label(name: str) -> str:
    """Display name; ``igsf@floating`` -> ``IGSF (ours), floating hand``."""
    base, _, robot = name.partition("@")
    m = METHODS.get(base)
    text = m.label if m else base
    return (
        f"{text}, {robot} hand" if robot == "floating" else (f"{text}, {robot}" if robot else text)
    )
