"""RGB pictures of a world: the colours of the paper's Fig. 1 (free white, occupied orange, unknown grey)."""

from __future__ import annotations

import numpy as np

from dmarl_core.cells import FREE, OCCUPIED, UNKNOWN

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
    rgb[hidden_obstacle] = HIDDEN_WALL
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
    for k, own in enumerate(() if agent_maps is None else agent_maps):
        panels.append(render_world(truth, own, traj[k:k + 1, -1], [traj[k]], scale=scale, colours=[k]))
    panels += [render_world(truth, m, np.zeros((0, 2), int), scale=scale) for m in extra_maps]
    return join(panels, gap)


def save_png(path, image: np.ndarray) -> None:
    """Write an RGB image atomically as PNG."""
    import io

    from PIL import Image

    from dmarl_core.fileio import atomic_write

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    atomic_write(path, buf.getvalue())


# ---------------------------------------------------------------------------------------------- labelled figures
PANEL_PX = 360  # the longer side of a panel, about: a 50 x 50 map gets 7 px a cell, a 200 x 200 one 1 px
PANELS_PER_ROW = 5
HIDDEN_WALL = (140, 120, 110)  # a wall nobody in the panel has seen (ground truth under unknown)


def _font(size: int):
    from PIL import ImageFont

    return ImageFont.load_default(size=size)


def _tick_step(extent_m: float) -> float:
    """A round tick spacing giving 2-6 ticks over `extent_m` metres."""
    for step in (0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500):
        if extent_m / step <= 6:
            return float(step)
    return 1000.0


def run_figure(truth: np.ndarray, team_map: np.ndarray, trajectories: np.ndarray, agent_maps: np.ndarray | None,
               cell_size: float, origin: tuple[float, float] = (0.0, 0.0), title: str = "") -> np.ndarray:
    """A labelled picture of a run: the team map (the union of the agents' maps) with every trajectory, then
    each agent's own map with its trajectory, PANELS_PER_ROW to a row; each panel titled, with axes in metres
    (the map's frame, from `origin`), and a legend of the cell kinds and agents. Panels are about PANEL_PX
    pixels whatever the map's size."""
    from PIL import Image, ImageDraw

    traj = np.asarray(trajectories)
    h, w = truth.shape
    px = int(max(1, min(8, PANEL_PX // max(h, w))))
    panels = [("team map (union of the agents' maps)", render_world(truth, team_map, traj[:, -1], list(traj), px))]
    for k, own in enumerate(() if agent_maps is None else agent_maps):
        panels.append((f"agent {k}'s global map", render_world(truth, own, traj[k:k + 1, -1], [traj[k]], px,
                                                               colours=[k])))
    left, bottom, caption, gap, top = 46, 22, 18, 14, 26 if title else 4
    cell_w, cell_h = left + w * px + gap, caption + h * px + bottom + gap
    cols = min(PANELS_PER_ROW, len(panels))
    rows = -(-len(panels) // cols)
    legend_h = 24
    canvas = Image.new("RGB", (cols * cell_w + gap, top + rows * cell_h + legend_h), "white")
    draw = ImageDraw.Draw(canvas)
    small, large = _font(11), _font(14)
    if title:
        draw.text((gap, 6), title, fill="black", font=large)
    step = _tick_step(max(h, w) * cell_size)
    for i, (name, image) in enumerate(panels):
        x0 = (i % cols) * cell_w + left
        y0 = top + (i // cols) * cell_h + caption
        draw.text((x0, y0 - caption + 2), name, fill="black", font=small)
        canvas.paste(Image.fromarray(image), (x0, y0))
        draw.rectangle([x0 - 1, y0 - 1, x0 + w * px, y0 + h * px], outline="black")
        for axis, cells in (("x", w), ("y", h)):
            start = origin[0] if axis == "x" else origin[1]
            first = np.ceil(start / step) * step
            for value in np.arange(first, start + cells * cell_size + 1e-9, step):
                offset = int(round((value - start) / cell_size * px))
                label = f"{value:g}"
                if axis == "x":
                    draw.line([x0 + offset, y0 + h * px, x0 + offset, y0 + h * px + 4], fill="black")
                    draw.text((x0 + offset - 3 * len(label), y0 + h * px + 5), label, fill="black", font=small)
                else:
                    yy = y0 + h * px - offset
                    draw.line([x0 - 5, yy, x0 - 1, yy], fill="black")
                    draw.text((x0 - 8 - 6 * len(label), yy - 6), label, fill="black", font=small)
        if i == 0:
            draw.text((x0 + w * px + 6, y0 + h * px - 6), "x (m)", fill="black", font=small)
            draw.text((2, y0 - 2), "y (m)", fill="black", font=small)
    legend = [("free", CELL_COLOURS[FREE]), ("occupied", CELL_COLOURS[OCCUPIED]), ("unknown", CELL_COLOURS[UNKNOWN]),
              ("wall not yet seen", HIDDEN_WALL)]
    for k in range(len(traj)):
        r, g, b = (int(c) for c in AGENT_COLOURS[k % len(AGENT_COLOURS)])
        legend.append((f"agent {k}", (r, g, b)))
    x, y = gap, top + rows * cell_h + 2
    for label, colour in legend:
        draw.rectangle([x, y + 2, x + 12, y + 14], fill=colour, outline="black")
        draw.text((x + 16, y + 2), label, fill="black", font=small)
        x += 24 + int(draw.textlength(label, font=small))
    draw.text((x + 8, y + 2), f"1 cell = {cell_size:g} m; trajectories are the cells each agent visited",
              fill="black", font=small)
    return np.asarray(canvas)


def write_run_results(out: str, metrics: dict, picture, log) -> bool:
    """A world node's results: the metrics JSON at `out`, then `picture(path)` draws final.png beside it. False
    (what was lost logged) if either could not be written; the picture is not drawn without the metrics."""
    from pathlib import Path

    from dmarl_core.fileio import write_result

    if not write_result(out, metrics, log.error, "the run's metrics"):
        return False
    try:
        picture(Path(out).with_name("final.png"))
    except OSError as exc:
        log.error(f"could not write final.png ({exc.strerror or exc}): the picture is lost; {out} holds everything "
                  "it shows")
        return False
    return True
