"""Which actions can succeed given what one agent knows (its global map, transmission map and cell)."""

import numpy as np

from .actions import ACTION_DELTAS, COMM, NUM_ACTIONS, NUM_MOVES, STAY
from .cells import AGENT_IN_RANGE, OCCUPIED


def action_mask(global_map: np.ndarray, trans_map: np.ndarray, position) -> np.ndarray:
    """(10,) int8: a move is allowed unless its target is off the map, a known obstacle, or the cell of an
    agent in the transmission map; stay always; comm when another agent is within r_c."""
    h, w = global_map.shape
    y, x = int(position[0]), int(position[1])
    mask = np.zeros(NUM_ACTIONS, dtype=np.int8)
    for a in range(NUM_MOVES):
        ty, tx = y + int(ACTION_DELTAS[a, 0]), x + int(ACTION_DELTAS[a, 1])
        if 0 <= ty < h and 0 <= tx < w:
            mask[a] = global_map[ty, tx] != OCCUPIED and trans_map[ty, tx] != AGENT_IN_RANGE
    mask[STAY] = 1
    others = int((trans_map == AGENT_IN_RANGE).sum()) - int(trans_map[y, x] == AGENT_IN_RANGE)
    mask[COMM] = others > 0
    return mask
