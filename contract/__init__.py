"""The IGSF contract: what the service and its clients agree on. It imports neither
(nor ``model``), so each side may depend on it alone.

- :mod:`contract.limits`: every limit and enumerated value, plain Python (``model/`` may
  import it without pydantic)
- :mod:`contract.wire`: clouds on the wire, float32 bytes and base64 <-> ``(M, 3)``
  arrays, and the one check every cloud passes (numpy)
- :mod:`contract.scene`: a scene's target (indices, mask, box) and the checks of ``up``,
  ``target`` and ``approach`` (numpy)
- :mod:`contract.schemas`: the HTTP JSON bodies (pydantic)
- :mod:`contract.proto`: ``igsf.proto`` and its generated gRPC stubs (protobuf, grpcio)

The schemas are re-exported here, imported on first use so that ``import
contract.limits`` stays free of pydantic::

    from contract import GraspRequest, GraspResponse
    from contract.limits import MIN_POINTS, MAX_GRASPS
"""
from __future__ import annotations

from typing import Any

_SCHEMAS = ("AffordanceMap", "Approach", "ErrorResponse", "Frame", "Grasp", "GraspOptions",
            "GraspRequest", "GraspResponse", "ModelInfo", "Target", "TargetBox", "Timing")

__all__ = list(_SCHEMAS)


def __getattr__(name: str) -> Any:
    if name in _SCHEMAS:
        from . import schemas

        return getattr(schemas, name)
    raise AttributeError(f"module 'contract' has no attribute {name!r}")
