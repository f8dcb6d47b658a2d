"""Tasks defined over affordance regions by a data file (docs/design.md §4).

The ontology maps each task to an ordered list of target regions. The per-task
affordance map is ``A_T(p) = sum of P(region | p)`` over the task's targets; a user can
load another ontology (new task names, other preferences) without retraining.

File format (``model/ontology.json`` is the default)::

    {"tasks": {
        "pour":  {"targets": ["spout", "rim"], "mode": "first_present"},
        "grasp": {"targets": ["handle", "body", "rim", "spout"], "mode": "any"},
        "lift":  ["body"],                 # shorthand: a list means first_present
        "drink": {"targets": ["rim"], "refine": {"step": 0.02}}
    },
     "refine_defaults": {"threshold": 0.5}}

``refine`` / ``refine_defaults`` hold parameters of the deterministic refinement
(:class:`model.refine.RefineParams`, docs/design.md §5.4): per task, the dataclass defaults are
overridden by ``refine_defaults`` and then by the task's own ``refine``
(:meth:`Ontology.refine_params`).

``mode`` decides which targets count once we know which regions the object shows:

- ``first_present`` (default): the first target, in the listed order, that is present
  wins (a pitcher is poured by its spout; a bowl, which has none, by its rim);
- ``any``: every present target counts.

"Present" is judged from the network's own prediction (:meth:`Ontology.present_regions`):
a region is present when its mean probability over the cloud's points is at least
``threshold`` (default 0.02, i.e. about 2 % of the points' mass). When none of a task's
targets is present, every target counts, so the map degrades to the plain sum instead
of going blank.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .data.regions import REGIONS, REGION_INDEX

__all__ = ["Ontology", "TaskSpec", "DEFAULT_ONTOLOGY_PATH", "MODES"]

DEFAULT_ONTOLOGY_PATH = Path(__file__).with_name("ontology.json")
MODES = ("first_present", "any")
DEFAULT_PRESENT_THRESHOLD = 0.02


@dataclass(frozen=True)
class TaskSpec:
    """One task: target regions in order of preference, how to choose among them, and
    its refinement-parameter overrides (names of :class:`model.refine.RefineParams`)."""

    name: str
    targets: tuple[str, ...]
    mode: str = "first_present"
    description: str = ""
    refine: tuple[tuple[str, Any], ...] = ()

    @property
    def indices(self) -> tuple[int, ...]:
        """Region channel indices of the targets (into ``REGIONS``)."""
        return tuple(REGION_INDEX[r] for r in self.targets)


class Ontology:
    """Task -> target-region mapping, loaded from a JSON data file.

    Region probability arrays may be NumPy arrays or torch tensors; the last axis is the
    region axis in ``REGIONS`` order.
    """

    def __init__(self, tasks: Iterable[TaskSpec], source: str = "<memory>",
                 refine_defaults: dict[str, Any] | None = None):
        self.refine_defaults: dict[str, Any] = dict(refine_defaults or {})
        self._tasks: dict[str, TaskSpec] = {}
        for t in tasks:
            if t.name in self._tasks:
                raise ValueError(f"ontology {source}: task {t.name!r} defined twice")
            self._tasks[t.name] = t
        if not self._tasks:
            raise ValueError(f"ontology {source}: defines no tasks")
        self.source = source

    # ---- loading ---------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None) -> "Ontology":
        """Read and validate an ontology file (default: the shipped ``ontology.json``)."""
        p = Path(path) if path is not None else DEFAULT_ONTOLOGY_PATH
        try:
            data = json.loads(p.read_text())
        except FileNotFoundError:
            raise ValueError(f"ontology file {str(p)!r} does not exist") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"ontology file {str(p)!r} is not valid JSON: {e}") from None
        return cls.from_dict(data, source=str(p))

    @classmethod
    def from_dict(cls, data: Any, source: str = "<memory>") -> "Ontology":
        """Build from the parsed JSON; every problem raises ``ValueError`` saying where."""
        if not isinstance(data, dict) or not isinstance(data.get("tasks"), dict):
            raise ValueError(f"ontology {source}: expected an object with a 'tasks' object")
        unknown_top = sorted(set(data) - {"tasks", "description", "version", "refine_defaults"})
        if unknown_top:
            raise ValueError(f"ontology {source}: unknown key(s) {', '.join(unknown_top)}; "
                             "allowed: tasks, refine_defaults, description, version")
        defaults = data.get("refine_defaults", {})
        if not isinstance(defaults, dict):
            raise ValueError(f"ontology {source}: 'refine_defaults' must be an object")
        specs = []
        for name, entry in data["tasks"].items():
            where = f"ontology {source}, task {name!r}"
            if not isinstance(name, str) or not name.strip():
                raise ValueError(f"ontology {source}: task names must be non-empty strings")
            if isinstance(entry, list):
                entry = {"targets": entry}
            if not isinstance(entry, dict):
                raise ValueError(f"{where}: expected a list of regions or an object with "
                                 "'targets'")
            extra = sorted(set(entry) - {"targets", "mode", "description", "refine"})
            if extra:
                raise ValueError(f"{where}: unknown key(s) {', '.join(extra)}; allowed: "
                                 "targets, mode, refine, description")
            refine = entry.get("refine", {})
            if not isinstance(refine, dict):
                raise ValueError(f"{where}: 'refine' must be an object of refinement "
                                 "parameters")
            targets = entry.get("targets")
            if not isinstance(targets, list) or not targets:
                raise ValueError(f"{where}: 'targets' must be a non-empty list of regions")
            for r in targets:
                if r not in REGION_INDEX:
                    raise ValueError(f"{where}: unknown region {r!r}; known regions: "
                                     f"{', '.join(REGIONS)}")
            if len(set(targets)) != len(targets):
                raise ValueError(f"{where}: a target region is listed twice: {targets}")
            mode = entry.get("mode", "first_present")
            if mode not in MODES:
                raise ValueError(f"{where}: unknown mode {mode!r}; known modes: "
                                 f"{', '.join(MODES)}")
            specs.append(TaskSpec(name, tuple(targets), mode, str(entry.get("description", "")),
                                  tuple(sorted(refine.items()))))
        onto = cls(specs, source=source, refine_defaults=defaults)
        if defaults or any(t.refine for t in specs):
            for t in specs:  # unknown or out-of-range refinement parameters fail at load time
                onto.refine_params(t.name)
        return onto

    def to_dict(self) -> dict[str, Any]:
        tasks = {}
        for t in self._tasks.values():
            tasks[t.name] = {"targets": list(t.targets), "mode": t.mode}
            if t.refine:
                tasks[t.name]["refine"] = dict(t.refine)
        out: dict[str, Any] = {"tasks": tasks}
        if self.refine_defaults:
            out["refine_defaults"] = dict(self.refine_defaults)
        return out

    def refine_params(self, task: str):
        """The :class:`model.refine.RefineParams` of ``task``: the dataclass defaults,
        overridden by the file's ``refine_defaults``, overridden by the task's ``refine``."""
        from dataclasses import fields

        from .refine import RefineParams

        spec = self.spec(task)
        values = {**self.refine_defaults, **dict(spec.refine)}
        known = {f.name for f in fields(RefineParams)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"ontology {self.source}, task {task!r}: unknown refinement "
                             f"parameter(s) {', '.join(unknown)}; known: "
                             f"{', '.join(sorted(known))}")
        try:
            return RefineParams(**values)
        except (TypeError, ValueError) as e:
            raise ValueError(f"ontology {self.source}, task {task!r}: bad refinement "
                             f"parameters: {e}") from None

    # ---- queries ---------------------------------------------------------------------
    @property
    def tasks(self) -> tuple[str, ...]:
        """Task names, in file order."""
        return tuple(self._tasks)

    def spec(self, task: str) -> TaskSpec:
        """The :class:`TaskSpec` of ``task``; unknown tasks raise ``ValueError`` listing
        the known ones."""
        try:
            return self._tasks[task]
        except (KeyError, TypeError):
            raise ValueError(f"unknown task {task!r}; known tasks: "
                             f"{', '.join(self.tasks)}") from None

    def targets(self, task: str) -> tuple[str, ...]:
        """Target regions of ``task`` in order of preference."""
        return self.spec(task).targets

    def select_targets(self, task: str, present_regions: Iterable[str]) -> tuple[str, ...]:
        """The targets that count for an object showing ``present_regions``:
        ``first_present`` -> the first present target, ``any`` -> all present targets;
        no target present -> all targets (see the module docstring)."""
        spec = self.spec(task)
        present = set(present_regions)
        for r in present:
            if r not in REGION_INDEX:
                raise ValueError(f"unknown region {r!r}; known regions: {', '.join(REGIONS)}")
        hits = [r for r in spec.targets if r in present]
        if not hits:
            return spec.targets
        return (hits[0],) if spec.mode == "first_present" else tuple(hits)

    def task_map(self, region_probs, task: str, present_regions: Iterable[str] | None = None):
        """Per-point task affordance ``A_T``.

        Parameters
        ----------
        region_probs : (..., R) NumPy array or torch tensor, ``P(region | point)`` with
            ``R = len(REGIONS)``
        task : a task of this ontology
        present_regions : region names present on the object; when given, only the
            targets chosen by :meth:`select_targets` are summed, otherwise all targets

        Returns
        -------
        (...,) same type as ``region_probs``, in [0, 1] for probabilities.
        """
        if region_probs.shape[-1] != len(REGIONS):
            raise ValueError(f"region_probs must have {len(REGIONS)} channels on its last "
                             f"axis ({', '.join(REGIONS)}), got shape "
                             f"{tuple(region_probs.shape)}")
        names = (self.targets(task) if present_regions is None
                 else self.select_targets(task, present_regions))
        idx = [REGION_INDEX[r] for r in names]
        return region_probs[..., idx].sum(-1)

    @staticmethod
    def present_regions(region_probs, threshold: float = DEFAULT_PRESENT_THRESHOLD
                        ) -> tuple[str, ...]:
        """Regions whose mean probability over the points of one cloud ``(N, R)`` is at
        least ``threshold``, in vocabulary order."""
        p = region_probs.detach().cpu().numpy() if hasattr(region_probs, "detach") \
            else np.asarray(region_probs)
        if p.ndim != 2 or p.shape[-1] != len(REGIONS):
            raise ValueError(f"region_probs must have shape (N, {len(REGIONS)}) for one "
                             f"cloud, got {p.shape}")
        mass = p.mean(axis=0) if len(p) else np.zeros(len(REGIONS))
        return tuple(r for r, m in zip(REGIONS, mass, strict=True) if m >= threshold)

    def preferred_regions(self, task: str, region_probs,
                          threshold: float = DEFAULT_PRESENT_THRESHOLD) -> tuple[str, ...]:
        """The target regions of ``task`` to aim for on this cloud: present regions are
        judged from ``region_probs (N, R)`` with :meth:`present_regions`, then chosen by
        :meth:`select_targets` ("first present region wins" for ordered tasks)."""
        self.spec(task)
        return self.select_targets(task, self.present_regions(region_probs, threshold))

    def __repr__(self) -> str:
        return f"Ontology({', '.join(self.tasks)}; from {self.source})"
