"""The action set of Eq. 6 and the sensing window; shared by every part of the world."""

from __future__ import annotations

import numpy as np

ACTION_NAMES = ("up", "up_right", "right", "down_right", "down", "down_left", "left", "up_left", "stay", "comm")
NUM_ACTIONS = len(ACTION_NAMES)
NUM_MOVES = 8
STAY, COMM = 8, 9

# [dy, dx] per action; y grows up (row 0 is the bottom row), so "up" is dy = +1.
ACTION_DELTAS = np.array(
    [[1, 0], [1, 1], [0, 1], [-1, 1], [-1, 0], [-1, -1], [0, -1], [1, -1], [0, 0], [0, 0]], dtype=np.int64
)


def window_offsets(pad: int) -> np.ndarray:
    """[dy, dx] of the (2 pad + 1)^2 sensing square, shape (K, 2)."""
    r = np.arange(-pad, pad + 1)
    dy, dx = np.meshgrid(r, r, indexing="ij")
    return np.stack([dy.ravel(), dx.ravel()], axis=1).astype(np.int64)


def check_actions(actions: np.ndarray) -> np.ndarray:
    """Actions as int64; raises ValueError naming the first value outside 0..9."""
    arr = np.asarray(actions)
    if arr.dtype.kind not in "iu":
        if arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
            arr = arr.astype(np.int64)
        else:
            raise ValueError(f"actions must be integers in 0..{NUM_ACTIONS - 1}, got dtype {arr.dtype}")
    bad = (arr < 0) | (arr >= NUM_ACTIONS)
    if bad.any():
        raise ValueError(f"action {arr[bad].ravel()[0]} is outside 0..{NUM_ACTIONS - 1}")
    return arr.astype(np.int64, copy=False)
