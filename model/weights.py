"""Shipped weights: a safetensors file (no pickle) with a model card beside it.

    model/weights/igsf_compact.safetensors   the tensors; the config JSON in its metadata
    model/weights/igsf_compact.json          the card: name, version, sha256, config,
                                             data command, training, validation metrics
    model/weights/igsf_compact.md            the same card for people

``load_checked`` refuses a file whose sha256 differs from its card's.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

DEFAULT_DIR = Path(__file__).resolve().parent / "weights"
#: The shipped default's weights.
SHIPPED = DEFAULT_DIR / "igsf_compact.safetensors"


class WeightsError(RuntimeError):
    """The weights file or its card is missing, or they do not match."""


def sha256_of(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def card_path(weights: str | Path) -> Path:
    return Path(weights).with_suffix(".json")


def read_card(weights: str | Path) -> dict:
    card = card_path(weights)
    if not card.is_file():
        raise WeightsError(f"no model card {card} beside {weights}; every weights file ships "
                           "with a card that records its sha256")
    return json.loads(card.read_text())


def write_card(weights: str | Path, card: dict) -> dict:
    """Record the file's sha256 in its card (JSON) and write the Markdown twin."""
    weights = Path(weights)
    card = {**card, "file": weights.name, "sha256": sha256_of(weights),
            "bytes": weights.stat().st_size}
    card_path(weights).write_text(json.dumps(card, indent=2, sort_keys=False) + "\n")
    weights.with_suffix(".md").write_text(render_card_markdown(card))
    return card


def render_card_markdown(card: dict) -> str:
    lines = [f"# Model card: {card.get('name', '?')}", ""]
    for key in ("description", "version", "file", "sha256", "bytes", "config_name",
                "data_command", "train_command", "hardware", "training_time_s", "steps",
                "planner"):
        if key in card:
            lines.append(f"- **{key}**: `{card[key]}`")
    if "metrics" in card:
        lines += ["", "## Validation metrics", "", "| metric | value |", "|---|---|"]
        for k, v in card["metrics"].items():
            lines.append(f"| {k} | {v:.4f} |" if isinstance(v, float) else f"| {k} | {v} |")
    if "notes" in card:
        lines += ["", "## Notes", "", str(card["notes"])]
    return "\n".join(lines) + "\n"


def check_weights(weights: str | Path) -> dict:
    """The card of ``weights`` after checking that the file exists and has the sha256 the
    card records (no torch needed). Raises :class:`WeightsError` saying what is wrong."""
    weights = Path(weights)
    if not weights.is_file():
        raise WeightsError(f"weights file {weights} not found")
    card = read_card(weights)
    actual = sha256_of(weights)
    if card.get("sha256") != actual:
        raise WeightsError(
            f"sha256 mismatch for {weights.name}: the card records {card.get('sha256')}, the "
            f"file has {actual}. The file was changed or truncated; restore it (git checkout) "
            "or retrain and rewrite its card.")
    return card


def checked_card(weights: str | Path, what: str) -> dict:
    """:func:`check_weights` for a file its caller loads itself (the crop judgement, a
    reach model): the same checks, a failure as a ``ValueError`` naming ``what``."""
    try:
        return check_weights(weights)
    except WeightsError as exc:
        raise ValueError(f"{what}: {exc}") from None


def load_checked(weights: str | Path, map_location: str = "cpu"):
    """Load an ``IGSF`` network from a safetensors file after checking its sha256
    against the card. Returns ``(net, card)``."""
    from .igsf import IGSF

    card = check_weights(weights)
    net = IGSF.load_weights(Path(weights), map_location=map_location)
    return net, card
