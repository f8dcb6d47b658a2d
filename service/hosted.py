"""The models a service hosts: loading them (in the service's process or in each planner
worker) and what its edge accepts for them (:class:`contract.limits.ServerLimits`).

How a model plans (the ranking weights λ and γ, the grasp-field query count) is not a
server setting: it is the ``"planner"`` section of the model's weights card, e.g.
``model/weights/igsf_compact.json``::

    "planner": {"lam": 1.0, "antipodal_weight": 0.0, "num_queries": 256}

Keys left out take the planner's defaults (``model.planner.Planner``). To serve the same
weights with other planner settings, host a copy of the weights with its own card under
another name (``IGSF_MODELS``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from contract.limits import ServerLimits, modes_for

from .settings import Settings

#: The keys of a card's "planner" section: arguments of ``model.planner.Planner``.
PLANNER_SETTINGS = ("lam", "antipodal_weight", "contact_weight", "contact_head_weight",
                    "held_weight", "joint_ranking", "judge_top_k", "collision_margin",
                    "finger_clearance", "inside_margin", "rim_seat", "slip_weight",
                    "slip_floor", "slip_targets", "slip_pool", "mirror_hidden",
                    "centre_refused", "contact_span", "pool_affordance", "pool_broad",
                    "pool_broad_tilt", "pool_tasks", "arm_clearance", "face_origin",
                    "num_queries", "crop_judge", "crop_weight", "crop_task_weights",
                    "task_scale", "crop_head", "crop_pool", "reach_models")


def planner_settings(card: dict) -> dict[str, Any]:
    """The ``"planner"`` section of a weights card as ``Planner`` keyword arguments.
    Raises ``ValueError`` for a key that is not a planner setting."""
    section = card.get("planner") or {}
    if not isinstance(section, dict):
        raise ValueError(f"the card's \"planner\" must be an object of "
                         f"{', '.join(PLANNER_SETTINGS)}, got {section!r}")
    unknown = sorted(set(section) - set(PLANNER_SETTINGS))
    if unknown:
        raise ValueError(f"the card's \"planner\" has unknown key(s) {', '.join(unknown)}; "
                         f"allowed: {', '.join(PLANNER_SETTINGS)}")
    return dict(section)


def hosted_weights(settings: Settings) -> dict[str, Path]:
    """Hosted model name -> weights file (the default model is absent when it is a random
    initialisation)."""
    named = {} if settings.random_init else {settings.default_model: Path(settings.weights)}
    named.update({n: Path(p) for n, p in settings.models.items()})
    return named


def load_planners(settings: Settings) -> dict[str, Any]:
    """The default model plus every named model of the settings, loaded once, each with
    the planner settings of its own card."""
    from model.planner import Planner
    from model.weights import read_card

    kw = dict(device=settings.device, ontology=settings.ontology,
              grippers=settings.gripper_descriptions())
    planners: dict[str, Any] = {}
    if settings.random_init:
        planners[settings.default_model] = Planner.random_init(settings.random_init, **kw)
    for name, path in hosted_weights(settings).items():
        planners[name] = Planner.from_weights(path, **kw, **planner_settings(read_card(path)))
    return planners


def _has_affordance(settings: Settings, name: str, path: Path | None) -> bool:
    """Whether a hosted model has the affordance head, from its card's config (or the
    random-init config) without loading it."""
    if path is None:
        from model.config import get_config

        return bool(get_config(settings.random_init).use_affordance)
    from model.weights import WeightsError, read_card

    try:
        return bool(read_card(path).get("config", {}).get("use_affordance", True))
    except (OSError, ValueError, WeightsError):  # no card: loading the model says so
        return True


def server_limits(settings: Settings, planners: dict[str, Any] | None = None) -> ServerLimits:
    """What the service's edge accepts: the tasks of the ontology every model is loaded
    with, each hosted model's modes, the point limit. ``planners`` (name -> a loaded
    planner) answer for themselves; otherwise the cards and the ontology file do."""
    if planners:
        models = {name: tuple(p.modes) for name, p in planners.items()}
        default = settings.default_model if settings.default_model in models else next(
            iter(models))
        tasks = tuple(planners[default].tasks)
    else:
        from model.ontology import Ontology

        weights = hosted_weights(settings)
        names = [settings.default_model, *settings.models]
        models = {n: modes_for(_has_affordance(settings, n, weights.get(n))) for n in names}
        default = settings.default_model
        tasks = tuple(Ontology.load(settings.ontology).tasks)
    return ServerLimits(tasks=tasks, models=models, default_model=default,
                        max_points=settings.max_points,
                        grippers=tuple(settings.gripper_descriptions()))
