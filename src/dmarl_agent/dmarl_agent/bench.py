"""Benchmarks that print figures. Ratios are measured against a baseline in the same run."""

from __future__ import annotations

import os
import platform
import time
from typing import Any

import numpy as np

from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.config import EnvConfig
from dmarl_sim.env import parallel_env


def _pin_one_core() -> str:
    try:
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"pinned to core {core}"
    except (AttributeError, OSError):
        return "not pinned"


def _timed(step, seconds: float) -> tuple[int, float]:
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        n += 1
    return n, time.perf_counter() - start


def bench_env(num_worlds: int = 256, seconds: float = 3.0, cfg: EnvConfig | None = None) -> dict[str, Any]:
    """Agent-steps/s of the batch env (observations written) and of a plain PettingZoo loop, one core."""
    cfg = cfg or EnvConfig()
    pinned = _pin_one_core()
    rng = np.random.default_rng(0)
    N = cfg.num_agents

    batch = BatchEnv(cfg, num_worlds, autoreset=True)
    batch.reset(seed=0)
    pool = rng.integers(0, 10, size=(64, num_worlds, N))
    i = [0]

    def batch_step() -> None:
        batch.step(pool[i[0] % 64])
        i[0] += 1

    batch_step()  # warm up
    steps, dt = _timed(batch_step, seconds)
    batch_rate = steps * num_worlds * N / dt

    env = parallel_env(config=cfg)
    env.reset(seed=0)
    acts = rng.integers(0, 10, size=(4096, N))
    j = [0]

    def pz_step() -> None:
        if not env.agents:
            env.reset()
        a = acts[j[0] % 4096]
        env.step({name: int(a[k]) for k, name in enumerate(env.agents)})
        j[0] += 1

    steps, dt = _timed(pz_step, seconds)
    pz_rate = steps * N / dt
    return {
        "batch_agent_steps_per_s": round(batch_rate),
        "pettingzoo_agent_steps_per_s": round(pz_rate),
        "ratio": round(batch_rate / pz_rate, 2),
        "num_worlds": num_worlds,
        "num_agents": N,
        "grid": f"{cfg.grid_size}x{cfg.grid_size}",
        "actions": "uniform random over 0..9, autoreset on",
        "cpu": pinned,
        "machine": platform.machine(),
    }
