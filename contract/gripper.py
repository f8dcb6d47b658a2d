"""Gripper descriptions (docs/design.md §2.1): the dimensions of a parallel-jaw gripper
that the planner's collision and width checks, its refinement and the answer's
``base_transform`` use, shared by the service (``GET /v1/grippers``, ``IGSF_GRIPPERS``,
a request's ``gripper``) and the clients.

Frames: the grasp frame of docs/design.md §2 (``+z`` approach, ``+x`` closing, origin at
the grasp centre between the pads). A description places the gripper's base (its
flange side) at ``-base_to_centre`` along ``z``; from there, in the grasp axes:

- the palm is a box ``palm = [x, y, z]`` centred on the approach axis, from the base up
  to ``z = -base_to_centre + palm[2]``;
- each finger is a box ``finger_thickness`` (along ``x``) x ``finger_width`` (``y``) x
  ``finger_length`` (``z``) standing on the palm, its inner face at ``±width/2`` for an
  opening ``width`` in ``0..max_opening``.

The grasp centre must lie between the finger boxes along ``z`` (the palm ends below it,
the finger tips reach past it). ``mesh`` names collision meshes instead of the boxes
(``"franka_panda"``: the Panda URDF's, from ``pybullet_data``; or a folder with
``palm.obj`` and ``finger.obj`` in the base frame with the grasp axes, the finger being
the ``+x`` one at zero opening; the ``-x`` finger is it turned by π about ``z``); the box
dimensions are then what ``GET /v1/grippers`` reports and what the pad region between
the fingers is taken from.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, Optional

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic.json_schema import SkipJsonSchema

__all__ = ["BUILTIN_FILE", "DEFAULT_GRIPPER", "GripperDescription", "GripperFileError",
           "PANDA_MESH", "RequestGripper", "builtin_grippers", "load_gripper_file",
           "request_gripper"]

#: The gripper a request without ``gripper`` gets.
DEFAULT_GRIPPER = "panda"
#: ``mesh`` value for the Franka Panda hand's collision meshes (``pybullet_data``).
PANDA_MESH = "franka_panda"
#: The descriptions every service hosts.
BUILTIN_FILE = Path(__file__).resolve().parent / "grippers.json"

_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
#: Anything larger than this (m) is a unit error, not a gripper.
_MAX_SIZE = 2.0


def _size(description: str, **kw: Any) -> Any:
    return Field(gt=0.0, le=_MAX_SIZE, description=description, **kw)


class GripperDescription(BaseModel):
    """A parallel-jaw gripper's dimensions in metres (grasp-frame axes, module docstring).
    Every size is finite and > 0; the grasp centre lies between the palm and the finger
    tips."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    name: str = Field(description="Name requests use (`gripper`): letters, digits, "
                                  "`_.-`, at most 64 characters.")
    max_opening: float = _size("Largest opening between the finger pads (m).")
    finger_length: float = _size("Finger length along the approach, from the palm (m).")
    finger_width: float = _size("Finger (pad) extent along y, across the closing "
                                "direction (m).")
    finger_thickness: float = _size("Finger extent along the closing direction x (m).")
    palm: list[float] = Field(min_length=3, max_length=3,
                              description="Palm box [x, y, z] (m): x along the closing "
                                          "direction, z along the approach from the base.",
                              json_schema_extra={"items": {"type": "number",
                                                           "exclusiveMinimum": 0}})
    base_to_centre: float = _size("Offset from the gripper's base (flange side) to the "
                                  "grasp centre along the approach (m): `base_transform` "
                                  "is the grasp pose moved back by this.")
    mesh: Optional[str] = Field(
        default=None, description="Collision meshes instead of boxes: `franka_panda`, or a "
                                  "folder with palm.obj and finger.obj (server files "
                                  "only, never in a request).")
    source: Optional[str] = Field(default=None,
                                  description="Where the dimensions come from.")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not _NAME.match(v):
            raise ValueError(f"name {v!r} must be 1-64 letters, digits, '_', '.' or '-'")
        return v

    @field_validator("max_opening", "finger_length", "finger_width", "finger_thickness",
                     "base_to_centre", mode="before")
    @classmethod
    def _number(cls, v: Any, info) -> Any:
        if isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{info.field_name} must be a finite size in metres, got {v}")
        return v

    @field_validator("palm", mode="before")
    @classmethod
    def _palm_numbers(cls, v: Any) -> Any:
        if isinstance(v, list):
            return [float(x) if isinstance(x, int) and not isinstance(x, bool) else x
                    for x in v]
        return v

    @field_validator("palm")
    @classmethod
    def _palm(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(x) and 0.0 < x <= _MAX_SIZE for x in v):
            raise ValueError(f"every palm edge must be a finite size in (0, {_MAX_SIZE}] m, "
                             f"got {v}")
        return v

    @model_validator(mode="after")
    def _centre_between_fingers(self) -> "GripperDescription":
        palm_top = self.palm[2]
        if palm_top >= self.base_to_centre:
            raise ValueError(f"the palm (height {palm_top} m) reaches the grasp centre "
                             f"(base_to_centre {self.base_to_centre} m): the palm must end "
                             "below it")
        if palm_top + self.finger_length <= self.base_to_centre:
            raise ValueError(f"the finger tips (palm {palm_top} + finger_length "
                             f"{self.finger_length} m) do not reach the grasp centre "
                             f"(base_to_centre {self.base_to_centre} m)")
        return self

    @property
    def tip_past_centre(self) -> float:
        """How far the finger boxes reach past the grasp centre along the approach (m)."""
        return self.palm[2] + self.finger_length - self.base_to_centre

    def summary(self) -> dict[str, Any]:
        """What ``GET /v1/grippers`` lists of it."""
        return self.model_dump(exclude={"mesh"} if self.mesh and self.mesh != PANDA_MESH
                               else set())


class RequestGripper(GripperDescription):
    """A description sent in a request (``gripper``): boxes only. A service reads no
    file a client names, so ``mesh`` must be absent (null)."""

    mesh: SkipJsonSchema[None] = Field(
        default=None, description="Not in a request: meshes come from the server's files.")


def request_gripper(value: Any) -> RequestGripper:
    """``value`` (a JSON object) as a :class:`RequestGripper`; raises ``ValueError`` with
    one line naming the description's field."""
    if isinstance(value, dict) and value.get("mesh") is not None:
        raise ValueError("mesh: a request cannot name a mesh (a service reads no file a "
                         "client names); describe the gripper with boxes, or host it in "
                         "IGSF_GRIPPERS")
    try:
        return RequestGripper.model_validate(value)
    except ValidationError as exc:
        parts = []
        for err in exc.errors():
            where = ".".join(str(p) for p in err["loc"])
            msg = str(err["msg"]).removeprefix("Value error, ")
            parts.append(f"{where}: {msg}" if where else msg)
        raise ValueError("; ".join(parts)) from None


class GripperFileError(ValueError):
    """A gripper description file that cannot be used, in words."""


def load_gripper_file(path: str | Path) -> dict[str, GripperDescription]:
    """The descriptions of a JSON file (a list of description objects, or
    ``{"grippers": [...]}``), by name. Raises :class:`GripperFileError` naming the file,
    the entry and the field."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise GripperFileError(f"gripper file {path}: cannot read it ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise GripperFileError(f"gripper file {path}: not JSON ({exc})") from None
    if isinstance(data, dict) and "grippers" in data:
        data = data["grippers"]
    if not isinstance(data, list):
        raise GripperFileError(f"gripper file {path}: expected a list of gripper "
                               "descriptions (or {\"grippers\": [...]})")
    out: dict[str, GripperDescription] = {}
    for i, entry in enumerate(data):
        label = (entry.get("name") if isinstance(entry, dict) else None) or f"#{i}"
        try:
            desc = GripperDescription.model_validate(entry)
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"]) or "entry"
            raise GripperFileError(f"gripper file {path}, gripper {label!r}: {where}: "
                                   f"{err['msg']}") from None
        if desc.name in out:
            raise GripperFileError(f"gripper file {path}: gripper {desc.name!r} is given "
                                   "twice")
        if desc.mesh is not None and desc.mesh != PANDA_MESH:
            folder = Path(desc.mesh)
            if not folder.is_absolute():
                folder = path.parent / folder
            missing = [f for f in ("palm.obj", "finger.obj") if not (folder / f).is_file()]
            if missing:
                raise GripperFileError(f"gripper file {path}, gripper {desc.name!r}: mesh: "
                                       f"{folder} lacks {', '.join(missing)}")
            desc = desc.model_copy(update={"mesh": str(folder)})
        out[desc.name] = desc
    return out


def builtin_grippers() -> dict[str, GripperDescription]:
    """The descriptions every service hosts (``contract/grippers.json``): ``panda`` and
    ``robotiq_2f85``."""
    return load_gripper_file(BUILTIN_FILE)
