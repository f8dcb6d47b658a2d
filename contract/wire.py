"""Clouds on the wire: ``(M, 3)`` float32 arrays as little-endian float32 bytes (gRPC's
``points_f32``) or as base64 of those bytes (HTTP's ``points_b64``), and the one check
every cloud passes at the service's edge (:func:`check_cloud`).

NumPy only. Every function raises :class:`CloudError` (a ``ValueError``) with a reason a
client can act on; the caller names the field.

:func:`b64_points_pattern` writes the same rules as a regular expression for the JSON
schema, so that the schema accepts exactly the ``points_b64`` strings the service accepts.
"""
from __future__ import annotations

import base64
import binascii
import math
import struct
from functools import lru_cache

import numpy as np

from .limits import BYTES_PER_POINT, MAX_COORD, MIN_POINTS

__all__ = ["B64_CHARS_PER_POINT", "CloudError", "b64_points_pattern", "check_cloud",
           "points_from_b64", "points_from_bytes", "points_from_rows", "points_to_b64",
           "points_to_bytes"]

_LE_F32 = np.dtype("<f4")
#: base64 characters per point: 12 bytes are four whole 3-byte quanta, so no padding.
B64_CHARS_PER_POINT = BYTES_PER_POINT * 4 // 3


class CloudError(ValueError):
    """A cloud that cannot be planned for; the message says why."""


# ----------------------------------------------------------------------------- encoding
def points_to_bytes(points: np.ndarray) -> bytes:
    """``points (M, 3)`` as little-endian float32 bytes, row-major (12 bytes a point)."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise CloudError(f"points must have shape (M, 3), got {arr.shape}")
    return np.ascontiguousarray(arr, dtype=_LE_F32).tobytes()


def points_to_b64(points: np.ndarray) -> str:
    """``points (M, 3)`` as base64 of little-endian float32 (HTTP's ``points_b64``)."""
    return base64.b64encode(points_to_bytes(points)).decode("ascii")


def points_from_bytes(raw: bytes) -> np.ndarray:
    """Little-endian float32 bytes as a writable ``(M, 3)`` float32 array (native byte
    order; one copy of the buffer, which the planner's torch ops need writable)."""
    if len(raw) % BYTES_PER_POINT:
        raise CloudError(f"{len(raw)} bytes, not a multiple of {BYTES_PER_POINT} "
                         "(3 little-endian float32 per point)")
    return np.frombuffer(raw, dtype=_LE_F32).reshape(-1, 3).astype(np.float32)


def points_from_b64(text: str) -> np.ndarray:
    """HTTP's ``points_b64`` as ``(M, 3)`` float32."""
    try:
        raw = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise CloudError("not valid base64 (the alphabet A-Z a-z 0-9 + /, no line "
                         "breaks)") from None
    try:
        return points_from_bytes(raw)
    except CloudError as exc:
        raise CloudError(f"decodes to {exc}") from None


def points_from_rows(rows: list) -> np.ndarray:
    """HTTP's ``points`` (``[[x, y, z], ...]``) as ``(M, 3)`` float32. The coordinate
    bound is checked on the values as sent (float64), before they are rounded to
    float32."""
    bad = next((i for i, r in enumerate(rows) if len(r) != 3), None)
    if bad is not None:
        raise CloudError(f"points[{bad}] has {len(rows[bad])} values, expected 3 (x, y, z)")
    arr = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    _check_values(arr)
    return arr.astype(np.float32)


# ----------------------------------------------------------------------------- checks
def _check_values(arr: np.ndarray) -> None:
    if not np.isfinite(arr).all():
        raise CloudError("the cloud contains NaN or Inf; drop invalid depth pixels first")
    if len(arr) and np.abs(arr).max() > MAX_COORD:
        raise CloudError(f"coordinates beyond ±{MAX_COORD:g} m; send metres")


def check_cloud(arr: np.ndarray, max_points: int | None = None) -> np.ndarray:
    """``arr (M, 3)`` unchanged when it is a cloud the service plans for: finite, every
    coordinate within ±``MAX_COORD`` m, ``MIN_POINTS`` to ``max_points`` points."""
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise CloudError(f"points must have shape (M, 3), got {arr.shape}")
    _check_values(arr)
    if len(arr) < MIN_POINTS:
        raise CloudError(f"the cloud has {len(arr)} points, at least {MIN_POINTS} are needed")
    if max_points is not None and len(arr) > max_points:
        raise CloudError(f"the cloud has {len(arr)} points, the limit is {max_points}")
    return arr


# ----------------------------------------------------------------------------- schema
_B64 = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"


def b64_points_pattern(min_points: int = MIN_POINTS) -> str:
    """An ECMA-262 regular expression that matches exactly the ``points_b64`` strings
    that decode to at least ``min_points`` points, each coordinate finite and within
    ±``MAX_COORD``. (The most points a server takes is stated as ``maxLength``, 16
    characters a point: a bounded repeat of this size is more than some regex engines
    compile.)

    A point is 12 bytes, so exactly 16 base64 characters and never any padding; the
    pattern is a group for one point repeated. The group comes from a small automaton
    over the 96 bits of a point (:func:`_point_regex`)."""
    return f"^(?:{_point_regex(MAX_COORD)}){{{min_points},}}$"


@lru_cache(maxsize=4)
def _point_regex(bound: float) -> str:
    """The regex of one point: 16 base64 characters whose 12 bytes are three
    little-endian float32 with ``|v| <= bound`` (which excludes NaN and Inf).

    Each float passes when its 31 magnitude bits, as an integer, are at most those of
    ``bound``. The bytes arrive lowest first and each byte's bits highest first, so a
    float's state is the comparison of its finished low bytes with the limit's ("le" or
    "gt") and of the current byte's bits seen so far ("lt", "eq", "gt"). Stepping that
    state six bits per character gives a layered automaton of 17 layers; equivalent
    states are merged and the regex is written by splitting at the layer with the
    fewest states, which keeps it a few kilobytes."""
    if not math.isfinite(bound) or bound < 0:
        raise ValueError(f"bound must be finite and >= 0, got {bound}")
    limit = struct.unpack("<I", struct.pack("<f", bound))[0] & 0x7FFFFFFF
    lim_bits = [(limit >> (8 * (i // 8) + 7 - i % 8)) & 1 for i in range(32)]

    def step(state, bit_index: int, bit: int):
        """One bit of a point; ``state`` is (low, cur) of the float in progress or None
        once some float failed."""
        low, cur = state
        i = bit_index % 32  # bit of the float: byte i // 8, highest bit first
        if i == 24:  # the sign bit: not part of the magnitude
            return low, "eq"
        ref = lim_bits[i]
        if cur == "eq" and bit != ref:
            cur = "lt" if bit < ref else "gt"
        if i % 8 == 7:  # a byte is complete: it decides over the lower bytes unless equal
            low = low if cur == "eq" else ("le" if cur == "lt" else "gt")
            cur = "eq"
            if i == 31:  # the float is complete
                return ("le", "eq") if low == "le" else None
        return low, cur

    start = ("le", "eq")
    layers: list[dict] = []  # per character position: state -> {char: next state}
    frontier = {start}
    for pos in range(B64_CHARS_PER_POINT):
        moves: dict = {}
        for s in sorted(frontier, key=repr):  # a fixed order: the same regex every run
            for ci, ch in enumerate(_B64):
                t = s
                for b in range(6):
                    t = step(t, pos * 6 + b, (ci >> (5 - b)) & 1)
                    if t is None:
                        break
                if t is not None:
                    moves.setdefault(s, {})[ch] = t
        layers.append(moves)
        frontier = {t for m in moves.values() for t in m.values()}

    # Backwards: drop states from which the point can no longer pass, and merge states of
    # a layer that lead to the same states on the same characters.
    names: list[dict] = [{} for _ in range(B64_CHARS_PER_POINT + 1)]
    names[-1] = {s: 0 for s in frontier}
    for pos in range(B64_CHARS_PER_POINT - 1, -1, -1):
        sigs: dict = {}
        for s, m in layers[pos].items():
            sig = frozenset((ch, names[pos + 1][t]) for ch, t in m.items()
                            if t in names[pos + 1])
            if sig:
                names[pos][s] = sigs.setdefault(sig, len(sigs))
    edges: list[dict] = []  # per position: (state, next state) -> characters
    for pos, moves in enumerate(layers):
        e: dict = {}
        for s, m in moves.items():
            for ch, t in m.items():
                if s in names[pos] and t in names[pos + 1]:
                    e.setdefault((names[pos][s], names[pos + 1][t]), set()).add(ch)
        edges.append(e)
    states = [sorted({a for a, _ in e}) for e in edges] + [[0]]

    @lru_cache(maxsize=None)
    def between(p: int, a: int, q: int, b: int) -> str | None:
        if q == p + 1:
            chars = edges[p].get((a, b))
            return _char_class(chars) if chars else None
        mid = min(range(p + 1, q), key=lambda k: (len(states[k]), abs(2 * k - p - q)))
        alts = [x + y for s in states[mid]
                if (x := between(p, a, mid, s)) is not None
                and (y := between(mid, s, q, b)) is not None]
        if not alts:
            return None
        return alts[0] if len(alts) == 1 else "(?:" + "|".join(alts) + ")"

    regex = between(0, names[0][start], B64_CHARS_PER_POINT, 0)
    assert regex is not None
    return regex


def _char_class(chars: set[str]) -> str:
    """A character class for a set of base64 characters, in ranges where the alphabet
    and ASCII agree."""
    if len(chars) == len(_B64):
        return "[A-Za-z0-9+/]"
    idx = sorted(_B64.index(c) for c in chars)
    runs: list[list[int]] = []
    for i in idx:
        # A-Z, a-z and 0-9 are ASCII runs; "+" and "/" stand alone.
        if runs and i == runs[-1][1] + 1 and _B64[i] not in "a0+/":
            runs[-1][1] = i
        else:
            runs.append([i, i])

    def esc(c: str) -> str:
        return "\\" + c if c in "+/" else c

    parts = [esc(_B64[a]) if a == b else esc(_B64[a]) + esc(_B64[b]) if b == a + 1
             else f"{_B64[a]}-{_B64[b]}" for a, b in runs]
    body = "".join(parts)
    return body if len(idx) == 1 else f"[{body}]"
