"""Service settings, read from ``IGSF_*`` environment variables (or a ``.env`` file).

They size and place the service: weights and hosted models, device, workers, batching,
limits, auth, ports. How a model plans is not among them: that is the ``"planner"``
section of its weights card (``service/hosted.py``).

Tests override them by calling ``create_app(Settings(...))`` or by clearing the cache of
``get_settings()``.
"""
from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from contract.limits import DEFAULT_MAX_POINTS, MIN_POINTS

DEFAULT_WEIGHTS = (Path(__file__).resolve().parent.parent / "model" / "weights"
                   / "igsf_compact.safetensors")


#: Variables that once set the planner of every hosted model -> their key in a card's
#: "planner" section.
MOVED_TO_CARD = {"IGSF_LAM": "lam", "IGSF_ANTIPODAL_WEIGHT": "antipodal_weight",
                 "IGSF_NUM_QUERIES": "num_queries"}


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="IGSF_", env_file=".env", extra="ignore")

    weights: Path = Field(default=DEFAULT_WEIGHTS,
                          description="Weights of the default model (safetensors + card).")
    models: dict[str, Path] = Field(
        default_factory=dict,
        description='More hosted models, JSON: {"task_agnostic": "path.safetensors", ...}.')
    default_model: str = Field(default="igsf", description="Name of the default model.")
    random_init: str | None = Field(
        default=None, description="Serve a randomly initialised config (tests/demos only).")
    device: Literal["cpu", "cuda", "auto"] = "auto"
    torch_threads: int = Field(
        default=0, ge=0,
        description="PyTorch threads per planner; 0 = 1 per worker process, or PyTorch's "
                    "default in thread mode.")
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    grpc_port: int = Field(default=50051, ge=0, le=65535, description="0 disables gRPC.")
    api_key: str | None = Field(default=None, description="Require x-api-key when set.")
    max_points: int = Field(default=DEFAULT_MAX_POINTS, ge=MIN_POINTS,
                            description="The most points a cloud may have.")
    max_body_bytes: int = Field(default=32 * 1024 * 1024, ge=1024)
    max_queue: int = Field(default=64, ge=1)
    max_batch: int = Field(default=8, ge=1)
    batch_wait_ms: float = Field(default=3.0, ge=0.0)
    workers: int = Field(default=2, ge=1, le=64,
                         description="Planner worker processes (or threads): batches that "
                                     "run at once.")
    worker_mode: Literal["process", "thread"] = Field(
        default="process",
        description="process: each worker is a process hosting every model (plans on all "
                    "cores); thread: threads in the service process (less memory, but the "
                    "GIL lets them plan on about one core).")
    deadline_s: float = Field(default=30.0, gt=0.0)
    ontology: Path | None = Field(default=None, description="Task ontology JSON file.")
    grippers: Path | None = Field(
        default=None, description="A JSON file of more gripper descriptions (a list, or "
                                  "{\"grippers\": [...]}; docs/design.md §2.1), hosted beside "
                                  "the built-in panda and robotiq_2f85.")

    @field_validator("grippers")
    @classmethod
    def _gripper_file(cls, v: Path | None) -> Path | None:
        """Read and check the file now, so that a bad one stops the service at start."""
        if v is not None:
            gripper_descriptions(v)
        return v

    def gripper_descriptions(self) -> dict:
        """Every hosted gripper description by name: the built-in ones, then the
        ``IGSF_GRIPPERS`` file's."""
        return gripper_descriptions(self.grippers)

    @field_validator("api_key")
    @classmethod
    def _empty_key_is_none(cls, v: str | None) -> str | None:
        return v or None

    @model_validator(mode="after")
    def _no_planner_settings(self) -> "Settings":
        """The planner settings that were server-wide variables are refused, not ignored:
        a service would otherwise plan with other settings than its operator meant."""
        for var, key in MOVED_TO_CARD.items():
            if var in os.environ:
                raise ValueError(
                    f"{var} is no longer a service setting: a model's planner settings "
                    f"come from its weights card (\"planner\": {{\"{key}\": ...}} in the "
                    f"JSON beside the .safetensors); unset {var}")
        return self


def gripper_descriptions(path: Path | None) -> dict:
    """The built-in descriptions plus those of the file at ``path`` (None: none). Raises
    ``ValueError`` naming the file, the gripper and the field; a file may not redefine a
    built-in name."""
    from contract.gripper import builtin_grippers, load_gripper_file

    out = builtin_grippers()
    if path is None:
        return out
    own = load_gripper_file(path)
    clash = sorted(set(own) & set(out))
    if clash:
        raise ValueError(f"gripper file {path}: {', '.join(clash)} is a built-in gripper "
                         "name; give yours another name")
    out.update(own)
    return out


@lru_cache
def get_settings() -> Settings:
    return Settings()
