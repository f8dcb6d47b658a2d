"""The affordance-region vocabulary (docs/design.md §4). Indices are stable: they are stored in
label files and are the network's output channels."""
from __future__ import annotations

REGIONS: tuple[str, ...] = ("handle", "rim", "spout", "body", "base")
REGION_INDEX: dict[str, int] = {name: i for i, name in enumerate(REGIONS)}
#: Label for points that belong to no object region (e.g. unlabelled background).
NO_REGION = -1
#: Display colours (RGB 0-255), one per region, for previews and the viewer.
REGION_COLOURS: dict[str, tuple[int, int, int]] = {
    "handle": (230, 85, 13),
    "rim": (49, 130, 189),
    "spout": (117, 107, 177),
    "body": (161, 217, 155),
    "base": (99, 99, 99),
}

CATEGORIES: tuple[str, ...] = (
    "mug", "bottle", "cup", "bowl", "pitcher", "teapot", "glass", "jar", "vase", "container",
)


def region_index(name: str) -> int:
    """Index of a region name; raises ``ValueError`` listing the known names."""
    try:
        return REGION_INDEX[name]
    except KeyError:
        raise ValueError(f"unknown region {name!r}; known regions: {', '.join(REGIONS)}") from None
