"""The plumbing of a training run, for both trainers: the maps and random streams of an iteration, start and
--resume, the model's metadata, the metrics log and the progress line."""

from __future__ import annotations

import csv
import json
import shutil
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dmarl_agent.checkpoint import CODE_VERSION, load_training_state, restore_training_tensors
from dmarl_core import seeds
from dmarl_core.config import EnvConfig
from dmarl_core.fileio import atomic_write
from dmarl_sim.testmaps import MapCase, generated_case

from .happo import ValueNorm
from .train_config import TrainConfig


def iteration_generators(seed: int, iteration: int) -> torch.Generator:
    """The random streams of one iteration, from the run's seed and the iteration alone (so --resume replays
    them): seeds torch's global generator (minibatch order) and returns the rollout's choice generator."""
    torch.manual_seed(seeds.iteration_seed(seed, iteration, seeds.MINIBATCH))
    return torch.Generator().manual_seed(seeds.iteration_seed(seed, iteration, seeds.ROLLOUT))


@dataclass(frozen=True)
class Shard:
    """Worlds [first, first + count) of an iteration's `total` (or ES members of its population): the part of an
    iteration one rollout worker computes. Every random draw is made for all `total` and cut to the shard's rows,
    so a shard's worlds see exactly what they see when the whole iteration runs in one process."""

    first: int
    count: int
    total: int

    @classmethod
    def whole(cls, total: int) -> Shard:
        return cls(0, total, total)

    def take(self, worlds):
        """The shard's part of a per-world sequence (maps, preference rows)."""
        return worlds[self.first:self.first + self.count]

    def rows(self, draws: torch.Tensor, per_world: int = 1) -> torch.Tensor:
        """The shard's rows of draws made for every world (`per_world` rows each: the agents)."""
        return draws[self.first * per_world:(self.first + self.count) * per_world]


def split_worlds(total: int, shard_worlds: int) -> list[Shard]:
    """`total` worlds in contiguous shards of `shard_worlds` (the last may be smaller)."""
    return [Shard(a, min(shard_worlds, total - a), total) for a in range(0, total, shard_worlds)]


def agent_order(seed: int, iteration: int, num_agents: int) -> np.ndarray:
    """HAPPO's random agent order of one iteration."""
    return seeds.iteration_rng(seed, iteration, seeds.AGENT_ORDER).permutation(num_agents)


def training_maps(seed: int, iteration: int, cfg: EnvConfig, count: int) -> list[MapCase]:
    """Fresh maps and starts for one iteration (`seeds.training_maps_rng`; never test maps)."""
    rng = seeds.training_maps_rng(seed, iteration)
    return [generated_case(rng, cfg, f"train_{iteration}_{i}") for i in range(count)]


def validation_maps(cfg: EnvConfig, count: int) -> list[MapCase]:
    return [generated_case(seeds.validation_map_rng(i), cfg, f"val_{i}") for i in range(count)]


RESUME_MAY_CHANGE = tuple(f"run.{name}" for name in (  # the budget and the bookkeeping: nothing that shapes the run
    "total_steps", "resume", "overwrite", "threads", "command", "eval_at_end", "log_tensorboard", "eval_interval",
    "checkpoint_interval", "out", "workers", "ray_address"))


def check_resumable(tc: TrainConfig, saved: dict) -> None:
    """--resume continues the same run: every setting that shapes it must equal the checkpoint's (ValueError
    names the first that differs); only the budget and bookkeeping (RESUME_MAY_CHANGE) may change."""
    now = json.loads(json.dumps(asdict(tc)))  # as the checkpoint holds it (tuples are lists there)

    def flat(d: dict, prefix: str = "") -> dict:
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    now_flat, saved_flat = flat(now), flat(saved)
    for key, value in now_flat.items():
        if key in RESUME_MAY_CHANGE:
            continue
        if key not in saved_flat:
            raise ValueError(f"--resume: the checkpoint does not record {key}; it was made by another version")
        if saved_flat[key] != value:
            raise ValueError(f"--resume: the checkpoint was trained with {key}={saved_flat[key]!r}, not {value!r}")


def model_meta(tc: TrainConfig, layout: dict, iteration: int, steps: int, wall: float, eval_mode: str,
               **extra) -> dict:
    """config.json of a trained model (model_folder.read_config checks it): the world, the observation layout, the
    network size, how it was trained (every TrainConfig field, iterations, steps, wall-clock) and the seed;
    `extra`: what one action space adds."""
    cfg = tc.env
    return {
        **extra, "env": cfg.to_dict(), "reward_case": cfg.reward_case, "num_agents": cfg.num_agents,
        "layout": layout, "hidden": tc.policy.hidden, "eval_mode": eval_mode, "code_version": CODE_VERSION,
        "train": {**asdict(tc), "iterations": iteration, "env_steps": steps, "wall_clock_s": round(wall, 1)},
        "seed": tc.run.seed,
    }


def note_rounding(tc: TrainConfig, iterations: int, env_steps: int, log) -> None:
    """Say so when whole iterations give more environment steps than --total-steps asked for (config.json
    records both: train.total_steps and train.env_steps)."""
    if env_steps != tc.run.total_steps:
        log(f"--total-steps {tc.run.total_steps:,} is rounded up to whole iterations: {iterations} iterations, "
            f"{env_steps:,} environment steps")


def start_or_resume(tc: TrainConfig, out: Path, actors, critic, optims, critic_optim, vnorm: ValueNorm,
                    log=print) -> tuple[int, float]:
    """A fresh run refuses a folder that holds a model or run unless --overwrite (then drops its old states);
    --resume restores the newest complete checkpoint into the given networks, optimisers and normaliser after
    checking the config. Returns (first iteration, wall-clock already spent)."""
    if not tc.run.resume:
        held = [name for name in ("config.json", "checkpoints") if (out / name).exists()]
        if held and not tc.run.overwrite:
            raise ValueError(f"--out {out} already holds a model or training run ({', '.join(held)}); "
                             "continue it with --resume, or replace it with --overwrite")
        if held:
            shutil.rmtree(out / "checkpoints", ignore_errors=True)  # a fresh run keeps none of the old states
            shutil.rmtree(out / "warm_start", ignore_errors=True)  # nor the old run's warm start
        return 0, 0.0
    loaded = load_training_state(out)
    if loaded is None:
        raise ValueError(f"--resume: no complete checkpoint in {out}/checkpoints")
    tensors, state = loaded
    check_resumable(tc, state.get("config", {}))
    restore_training_tensors(tensors, actors, critic, optims, critic_optim, vnorm)
    start_it = state["iteration"] + 1
    log(f"resuming {out} at iteration {start_it}")
    return start_it, state["wall_clock_s"]


def write_workers(out: Path, workers: dict) -> None:
    """out/logs/workers.json: the cluster's nodes and each rollout worker's process and node (`RayPool.describe`),
    rewritten when a worker is replaced."""
    (out / "logs").mkdir(parents=True, exist_ok=True)
    atomic_write(out / "logs" / "workers.json", (json.dumps(workers, indent=1) + "\n").encode())


def progress(line: str | None) -> None:
    """The one-line progress of a run on stderr, rewritten each iteration; None ends the line."""
    sys.stderr.write("\n" if line is None else f"\r{line}   ")
    sys.stderr.flush()


def progress_bar(done: int, total: int, width: int = 24) -> str:
    """`[#####.....] it 5/10`: the start of an iteration's progress line, for both trainers."""
    filled = int(width * done / max(1, total))
    return f"[{'#' * filled}{'.' * (width - filled)}] it {done}/{total}"


class MetricsLog:
    """CSV (always) and TensorBoard (if installed) logs of every iteration's metrics."""

    def __init__(self, folder: Path, tensorboard: bool, resume_from: int = 0):
        folder.mkdir(parents=True, exist_ok=True)
        self.path = folder / "metrics.csv"
        self.rows: list[dict] = []
        if resume_from and self.path.exists():  # drop rows past the checkpoint we resume from
            with self.path.open() as fh:
                self.rows = [r for r in csv.DictReader(fh) if int(r["iteration"]) < resume_from]
        elif self.path.exists():
            self.path.unlink()
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(folder))
            except ImportError:
                self.tb = None

    def write(self, it: int, metrics: dict) -> None:
        row = {"iteration": it, **metrics}
        self.rows.append(row)
        keys: list[str] = []
        for r in self.rows:
            keys += [k for k in r if k not in keys]
        lines = [",".join(keys)] + [",".join(str(r.get(k, "")) for k in keys) for r in self.rows]
        atomic_write(self.path, ("\n".join(lines) + "\n").encode())
        if self.tb is not None:
            for k, v in metrics.items():
                if isinstance(v, (int, float)):
                    self.tb.add_scalar(k, v, int(metrics.get("charts/env_steps", it)))

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
