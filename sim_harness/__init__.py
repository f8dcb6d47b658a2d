"""The simulation harness (docs/design.md §7): PyBullet Franka Panda trials against the grasp
service, the paper's metrics, statistics and reports.

A client of the service like any robot: it imports ``client``, ``model.data`` (objects,
labels, physics helpers), the pure-numpy frame conventions of ``model.geometry`` /
``model.gripper`` and pybullet, never the service or the network.

    from sim_harness import TrialRunner, TrialConfig, ServicePlanner, RunConfig, run
    from sim_harness import build_report, paired_tests, summarize

Modules: ``camera`` (intrinsics, back-projection), ``scene`` (table, object, camera),
``panda`` (arm IK/control, floating hand), ``trial`` (one trial -> one row),
``metrics`` (docs/design.md §7), ``stats`` (paired t-tests + Holm), ``report``, ``runner``,
``cli`` (``igsf-harness``).
"""

from __future__ import annotations

__all__ = [
    "TrialRunner",
    "TrialConfig",
    "TrialSpec",
    "ServicePlanner",
    "PlanReply",
    "RunConfig",
    "run",
    "trial_seed",
    "SpawnedServer",
    "build_report",
    "paired_tests",
    "summarize",
    "pair_table",
    "TaskTable",
    "METHODS",
    "resolve_method",
]

_LAZY = {
    "TrialRunner": "trial",
    "TrialConfig": "trial",
    "TrialSpec": "trial",
    "ServicePlanner": "trial",
    "PlanReply": "trial",
    "RunConfig": "runner",
    "run": "runner",
    "trial_seed": "runner",
    "SpawnedServer": "runner",
    "build_report": "report",
    "paired_tests": "stats",
    "summarize": "metrics",
    "pair_table": "metrics",
    "TaskTable": "metrics",
    "METHODS": "methods",
}


def __getattr__(name: str):
    # Lazy, so `import sim_harness` (e.g. for the report) needs no pybullet.
    import importlib

    if name == "resolve_method":
        return importlib.import_module(".methods", __name__).resolve
    if name in _LAZY:
        return getattr(importlib.import_module("." + _LAZY[name], __name__), name)
    raise AttributeError(f"module 'sim_harness' has no attribute {name!r}")
