"""What a batch of worlds shows its agents in one step (the batch env's view, a policy's input)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class BatchObs:
    """Views into the env's buffers; they change on the next step (copy what you keep)."""

    maps: np.ndarray  # (B, N, 3, H, W) int8: local, global (0 free, 1 occupied, 2 unexplored), transmission
    position: np.ndarray  # (B, N, 2) int64, [y, x]
    action_mask: np.ndarray  # (B, N, 10) bool, actions that can succeed given what the agent knows
