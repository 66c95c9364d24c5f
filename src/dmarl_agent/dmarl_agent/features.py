"""Observation layouts for the actors and the critic, computed in numpy from what each agent has.

An actor sees only its own observation (local, global and transmission maps, position, action mask) plus its
own memory (cells it visited, its last action), so the same function serves training, evaluation and the
deployed agent node. Layouts (docs/training.md):

- ``plain``: the paper's three maps in the global frame, (3, H, W) scaled to [0, 1], nothing else.
- ``centred``: a (2R+1)^2 full-resolution crop around the agent of six channels (global free, global
  occupied or off-map, global unknown, own-local known, other agents in range, own visit count), a pooled
  G x G view of the whole map (global unknown share, global occupied share, own position, own visited share),
  and a vector (last action one-hot, position, agents in range, known share of the global map).
"""

from dataclasses import dataclass

import numpy as np

from dmarl_core.actions import NUM_ACTIONS
from dmarl_core.cells import AGENT_IN_RANGE, FREE, OCCUPIED, UNKNOWN

LAYOUTS = ("plain", "centred")


@dataclass(frozen=True)
class ObsLayout:
    """How observations are turned into network inputs. Stored in config.json; checked at load."""

    kind: str = "centred"  # 'plain' or 'centred'
    crop_radius: int = 7  # R: the crop is (2R+1) x (2R+1) cells
    coarse: int = 10  # G: the pooled view is G x G
    memory: bool = True  # visit counts and last action (centred only)

    def __post_init__(self) -> None:
        if self.kind not in LAYOUTS:
            raise ValueError(f"observation layout must be one of {LAYOUTS}, got {self.kind!r}")
        if self.crop_radius < 1 or self.coarse < 1:
            raise ValueError(f"crop_radius and coarse must be >= 1, got {self.crop_radius}, {self.coarse}")

    def actor_dim(self, height: int, width: int) -> int:
        if self.kind == "plain":
            return 3 * height * width
        side = 2 * self.crop_radius + 1
        return 6 * side * side + 4 * self.coarse * self.coarse + NUM_ACTIONS + 4

    def to_dict(self) -> dict:
        return {"kind": self.kind, "crop_radius": self.crop_radius, "coarse": self.coarse, "memory": self.memory}


def _pool(mask: np.ndarray, g: int) -> np.ndarray:
    """Share of True cells in each of g x g blocks: (M, H, W) -> (M, g, g) float32."""
    m, h, w = mask.shape
    bh, bw = -(-h // g), -(-w // g)
    padded = np.zeros((m, bh * g, bw * g), dtype=np.float32)
    padded[:, :h, :w] = mask
    return padded.reshape(m, g, bh, g, bw).mean(axis=(2, 4))


def actor_features(
    layout: ObsLayout,
    maps: np.ndarray,  # (M, 3, H, W) int8: local, global, transmission
    position: np.ndarray,  # (M, 2) [y, x]
    visits: np.ndarray,  # (M, H, W) visit counts of each agent's own cells
    last_action: np.ndarray,  # (M,) int, -1 before the first step
    team_size: int,  # N: agents in the team (scales the count of agents in range)
) -> np.ndarray:
    """(M, actor_dim) float32 inputs, one row per agent."""
    m, _, h, w = maps.shape
    if layout.kind == "plain":
        return (maps.reshape(m, -1).astype(np.float32) / UNKNOWN).astype(np.float32)
    r = layout.crop_radius
    offs = np.arange(-r, r + 1)
    ys = position[:, 0:1] + offs  # (M, S)
    xs = position[:, 1:2] + offs
    valid = ((ys >= 0) & (ys < h))[:, :, None] & ((xs >= 0) & (xs < w))[:, None, :]  # (M, S, S)
    yc, xc = np.clip(ys, 0, h - 1), np.clip(xs, 0, w - 1)
    mi = np.arange(m)[:, None, None]
    yy, xx = yc[:, :, None], xc[:, None, :]
    g = maps[:, 1][mi, yy, xx]
    local_known = (maps[:, 0][mi, yy, xx] != UNKNOWN) & valid
    others = (maps[:, 2][mi, yy, xx] == AGENT_IN_RANGE) & valid
    others[:, r, r] = False
    seen = np.minimum(visits[mi, yy, xx], 10).astype(np.float32) / 10.0 * valid
    if not layout.memory:
        seen = np.zeros_like(seen)
    crop = np.stack([(g == FREE) & valid, (g == OCCUPIED) | ~valid, (g == UNKNOWN) & valid, local_known, others],
                    axis=1)
    crop = np.concatenate([crop.astype(np.float32), seen[:, None]], axis=1)
    gmap = maps[:, 1]
    own = np.zeros((m, h, w), dtype=bool)
    own[np.arange(m), position[:, 0], position[:, 1]] = True
    coarse = np.stack(
        [
            _pool(gmap == UNKNOWN, layout.coarse),
            _pool(gmap == OCCUPIED, layout.coarse),
            _pool(own, layout.coarse) > 0,
            _pool(visits > 0, layout.coarse) if layout.memory else np.zeros((m, layout.coarse, layout.coarse)),
        ],
        axis=1,
    ).astype(np.float32)
    last = np.zeros((m, NUM_ACTIONS), dtype=np.float32)
    if layout.memory:
        has = last_action >= 0
        last[np.flatnonzero(has), last_action[has]] = 1.0
    in_range = (maps[:, 2].reshape(m, -1) == AGENT_IN_RANGE).sum(1) - 1
    vec = np.stack(
        [position[:, 0] / max(h - 1, 1), position[:, 1] / max(w - 1, 1), in_range / team_size,
         (gmap.reshape(m, -1) != UNKNOWN).mean(1)],
        axis=1,
    ).astype(np.float32)
    return np.concatenate([crop.reshape(m, -1), coarse.reshape(m, -1), last, vec], axis=1)


def critic_dim(num_agents: int, coarse: int = 10) -> int:
    return 2 * coarse * coarse + num_agents * coarse * coarse + num_agents + 2


def critic_features(
    team_map: np.ndarray,  # (B, H, W) 0/1/2
    positions: np.ndarray,  # (B, N, 2)
    unknown_in_global: np.ndarray,  # (B, N) unknown cells of each agent's global map
    t: np.ndarray,  # (B,) step
    horizon: int,
    coarse: int = 10,
) -> np.ndarray:
    """(B, critic_dim) float32: pooled team map, each agent's coarse position, own-map unknown shares, time."""
    b, h, w = team_map.shape
    n = positions.shape[1]
    pos = np.zeros((b * n, h, w), dtype=bool)
    pos[np.arange(b * n), positions[..., 0].ravel(), positions[..., 1].ravel()] = True
    parts = [
        _pool(team_map == UNKNOWN, coarse).reshape(b, -1),
        _pool(team_map == OCCUPIED, coarse).reshape(b, -1),
        (_pool(pos, coarse) > 0).reshape(b, -1).astype(np.float32),
        unknown_in_global.astype(np.float32) / (h * w),
        (t / horizon)[:, None].astype(np.float32),
        ((team_map != UNKNOWN).reshape(b, -1).mean(1))[:, None].astype(np.float32),
    ]
    return np.concatenate(parts, axis=1).astype(np.float32)
