"""RGB pictures of a world: the colours of the paper's Fig. 1 (free white, occupied orange, unknown grey)."""

from __future__ import annotations

import numpy as np

from .cells import FREE, OCCUPIED, UNKNOWN

AGENT_COLOURS = np.array(
    [[220, 30, 30], [30, 160, 50], [40, 80, 220], [20, 20, 20], [150, 50, 180], [230, 150, 20], [20, 170, 170]],
    dtype=np.uint8,
)
CELL_COLOURS = {FREE: (255, 255, 255), OCCUPIED: (240, 140, 40), UNKNOWN: (170, 170, 170)}


def colour_map(known: np.ndarray) -> np.ndarray:
    """(H, W) 0/1/2 map -> (H, W, 3) uint8, still indexed [y, x] (row 0 at the bottom)."""
    rgb = np.zeros((*known.shape, 3), dtype=np.uint8)
    for value, colour in CELL_COLOURS.items():
        rgb[known == value] = colour
    return rgb


def render_world(
    truth: np.ndarray,
    known: np.ndarray,
    positions: np.ndarray,
    trajectories: list[np.ndarray] | None = None,
    scale: int = 8,
    colours: list[int] | None = None,
) -> np.ndarray:
    """Image (H*scale, W*scale, 3), top row = highest y, of the known map with agents and trajectories.
    `colours[i]` is the agent colour of positions[i] and trajectories[i] (default i)."""
    rgb = colour_map(known)
    # faint ground truth under unknown cells so the picture shows what is left
    hidden_obstacle = (known == UNKNOWN) & (truth == OCCUPIED)
    rgb[hidden_obstacle] = (140, 120, 110)
    if trajectories is not None:
        for k, traj in enumerate(trajectories):
            traj = np.asarray(traj)
            ck = colours[k] if colours is not None else k
            c = AGENT_COLOURS[ck % len(AGENT_COLOURS)].astype(np.float32)
            cells = rgb[traj[:, 0], traj[:, 1]].astype(np.float32)
            rgb[traj[:, 0], traj[:, 1]] = (0.45 * cells + 0.55 * c).astype(np.uint8)
    img = np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)
    for k, (y, x) in enumerate(np.asarray(positions)):
        c = AGENT_COLOURS[(colours[k] if colours is not None else k) % len(AGENT_COLOURS)]
        m = max(1, scale // 6)
        img[y * scale + m : (y + 1) * scale - m, x * scale + m : (x + 1) * scale - m] = c
    return np.ascontiguousarray(np.flipud(img))


def join(images: list[np.ndarray], gap: int, axis: int = 1) -> np.ndarray:
    """Images side by side (axis 1) or stacked (axis 0) with white gaps of `gap` pixels."""
    parts: list[np.ndarray] = []
    for img in images:
        if parts:
            shape = list(img.shape)
            shape[axis] = gap
            parts.append(np.full(shape, 255, dtype=np.uint8))
        parts.append(img)
    return np.concatenate(parts, axis=axis)


def run_panels(truth: np.ndarray, team_map: np.ndarray, trajectories: np.ndarray,
               agent_maps: np.ndarray | None = None, extra_maps: tuple[np.ndarray, ...] = (), scale: int = 6,
               gap: int = 6) -> np.ndarray:
    """One row of panels of a run: the team map with every trajectory (N, T+1, 2), then each agent's own map
    (agent_maps (N, H, W)) with its trajectory, then any `extra_maps` without agents."""
    traj = np.asarray(trajectories)
    panels = [render_world(truth, team_map, traj[:, -1], list(traj), scale=scale)]
    for k in range(0 if agent_maps is None else len(agent_maps)):
        panels.append(render_world(truth, agent_maps[k], traj[k:k + 1, -1], [traj[k]], scale=scale, colours=[k]))
    panels += [render_world(truth, m, np.zeros((0, 2), int), scale=scale) for m in extra_maps]
    return join(panels, gap)


def save_png(path, image: np.ndarray) -> None:
    """Write an RGB image atomically as PNG."""
    import io

    from PIL import Image

    from dmarl_msgs_py.fileio import atomic_write

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    atomic_write(path, buf.getvalue())
