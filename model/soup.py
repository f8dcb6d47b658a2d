"""Weight interpolation between a network and its own fine-tune (``igsf-soup``).

A fine-tune on new data can trade what the base network knew for what the new data
teaches. Interpolating the two state dicts element-wise,

    θ(α) = (1 - α) · θ_base + α · θ_tuned,

often keeps the best of both: the two networks lie in one basin of the loss (the
tuned one started from the base), so the path between them stays low (Wortsman et al.,
"Robust fine-tuning of zero-shot models", 2022, WiSE-FT). ``α`` is chosen on
validation objects, never on the test objects.

Both files must come from the same config; the tuned file must have been trained from
the base one (``--init-from``), or the average of two unrelated networks is noise,
which this module cannot check. Batch-norm running statistics interpolate like the
other float tensors; integer buffers (batch-norm step counters) come from the tuned
file.

    igsf-soup --base model/weights/igsf_compact.safetensors \\
              --tuned runs/compact_s4/igsf_compact.safetensors --alpha 0.75 \\
              --out runs/soup/igsf_compact.safetensors
"""
from __future__ import annotations

from pathlib import Path

import torch

from .weights import WeightsError, check_weights, write_card

__all__ = ["interpolate_state", "write_soup"]


def interpolate_state(base: dict[str, torch.Tensor], tuned: dict[str, torch.Tensor],
                      alpha: float) -> dict[str, torch.Tensor]:
    """``(1 - alpha) * base + alpha * tuned`` for every float tensor (in its own dtype);
    integer tensors come from ``tuned``.

    Raises ``ValueError`` when ``alpha`` is outside [0, 1] or the two state dicts differ
    in keys, shapes or dtypes."""
    if not 0.0 <= float(alpha) <= 1.0:
        raise ValueError(f"alpha must lie in [0, 1] (0: the base, 1: the tuned), got {alpha}")
    if base.keys() != tuned.keys():
        only = sorted(set(base) ^ set(tuned))
        raise ValueError(f"the two networks have different tensors (e.g. {only[:3]}); "
                         "they must come from the same config")
    out = {}
    for k, a in base.items():
        b = tuned[k]
        if a.shape != b.shape or a.dtype != b.dtype:
            raise ValueError(f"tensor {k!r}: {tuple(a.shape)} {a.dtype} in the base, "
                             f"{tuple(b.shape)} {b.dtype} in the tuned network")
        if a.is_floating_point():
            out[k] = ((1.0 - alpha) * a + alpha * b).contiguous()
        else:
            out[k] = b.clone()
    return out


def write_soup(base: str | Path, tuned: str | Path, alpha: float, out: str | Path,
               *, name: str | None = None, notes: str | None = None) -> dict:
    """Interpolate two checked weights files into ``out`` and write its card (the tuned
    file's card with a ``soup`` record: both sha256, ``alpha``). Returns the card.

    Raises :class:`~model.weights.WeightsError` for a missing file, a sha256 mismatch or
    two different configs, ``ValueError`` for a bad ``alpha``."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    base, tuned, out = Path(base), Path(tuned), Path(out)
    base_card = check_weights(base)  # each card's sha256 is now known to be its file's
    tuned_card = check_weights(tuned)
    if out.resolve() in (base.resolve(), tuned.resolve()):
        raise WeightsError(f"--out {out} would overwrite an input; write the soup elsewhere")
    tensors, metas = [], []
    for path in (base, tuned):
        with safe_open(str(path), framework="pt") as f:
            metas.append(f.metadata() or {})
            tensors.append({k: f.get_tensor(k) for k in f.keys()})
    if metas[0].get("igsf_config") != metas[1].get("igsf_config"):
        raise WeightsError(f"{base.name} and {tuned.name} were built from different configs; "
                           "only a network and its own fine-tune can be interpolated")
    state = interpolate_state(tensors[0], tensors[1], alpha)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file(state, str(out), metadata=metas[1])
    card = dict(tuned_card)
    if name:
        card["name"] = name
    card["soup"] = {"base": base.name, "base_sha256": base_card["sha256"],
                    "tuned": str(tuned), "tuned_sha256": tuned_card["sha256"],
                    "alpha": float(alpha),
                    "rule": "(1 - alpha) * base + alpha * tuned, element-wise (igsf-soup)"}
    card.pop("metrics", None)  # the tuned file's metrics are not the soup's
    if notes:
        card["notes"] = notes
    return write_card(out, card)


def main(argv=None) -> int:
    """``igsf-soup``: interpolate a network and its fine-tune into a new weights file."""
    import argparse

    p = argparse.ArgumentParser(prog="igsf-soup", description=main.__doc__)
    p.add_argument("--base", type=Path, required=True, help="the network fine-tuned from")
    p.add_argument("--tuned", type=Path, required=True,
                   help="its fine-tune (igsf-train --init-from BASE)")
    p.add_argument("--alpha", type=float, required=True,
                   help="weight of the tuned network, 0..1 (choose it on validation objects)")
    p.add_argument("--out", type=Path, required=True, help="the soup's .safetensors file")
    p.add_argument("--name", default=None, help="the name in its card (default: the tuned one's)")
    a = p.parse_args(argv)
    try:
        card = write_soup(a.base, a.tuned, a.alpha, a.out, name=a.name)
    except (WeightsError, ValueError) as exc:
        print(f"igsf-soup: {exc}")
        return 2
    print(f"wrote {a.out} (sha256 {card['sha256'][:12]}…, alpha {a.alpha}); "
          f"evaluate it: igsf-eval --weights {a.out} --data data/val")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
