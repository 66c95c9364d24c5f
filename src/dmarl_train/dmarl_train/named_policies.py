"""A policy by the name a user gives: a baseline of the simulator or a model folder (shipped name or path), for
evaluation and training's end-of-run report."""

from __future__ import annotations

from pathlib import Path

from dmarl_agent.model_folder import CheckpointError, read_config, resolve_model
from dmarl_agent.policy import load_policy
from dmarl_core.config import EnvConfig
from dmarl_sim.baselines import BASELINES, Baseline

from .teacher import (
    STRONGEST_RULE,
    STRONGEST_RULE_ABLATIONS,
    STRONGEST_RULE_ORACLE,
    strongest_rule,
    strongest_rule_ablation,
    strongest_rule_oracle,
)

# what --policy takes besides a model (and the ablations below); strongest-rule-oracle is a bound, as the
# baselines' oracles are
POLICY_NAMES = (*BASELINES, STRONGEST_RULE, STRONGEST_RULE_ORACLE)
ABLATION_NAMES = tuple(STRONGEST_RULE_ABLATIONS)  # strongest-rule with one part out (or the held targets in)


def native_config(name: str) -> EnvConfig:
    """The world a baseline (the paper's) or a model folder (its checkpoint's) runs in, without loading weights."""
    if name in POLICY_NAMES or name in ABLATION_NAMES:
        return EnvConfig()
    try:
        folder = resolve_model(name)
    except CheckpointError:
        return EnvConfig()  # make_policy names the problem
    return EnvConfig.from_dict(read_config(folder)["env"]) if folder.is_dir() else EnvConfig()


def make_policy(name: str, seed: int = 0, tie_break: str = "random", env_cfg: EnvConfig | None = None):
    """A baseline by name or a model folder, and the env config to run it in (the model's, or the paper's)."""
    if name in BASELINES:
        return Baseline(name, seed=seed, tie_break=tie_break), env_cfg or EnvConfig()
    if name == STRONGEST_RULE:
        cfg = env_cfg or EnvConfig()
        return strongest_rule(cfg, seed), cfg
    if name == STRONGEST_RULE_ORACLE:
        cfg = env_cfg or EnvConfig()
        return strongest_rule_oracle(cfg, seed), cfg
    if name in ABLATION_NAMES:
        cfg = env_cfg or EnvConfig()
        return strongest_rule_ablation(name, cfg, seed), cfg
    try:
        folder = resolve_model(name)
    except CheckpointError:
        folder = Path(name)
    if folder.is_dir():
        policy = load_policy(folder, env_cfg, seed=seed)
        return policy, env_cfg or policy.cfg
    raise ValueError(f"--policy {name!r} is neither a baseline ({', '.join(POLICY_NAMES)}), an ablation of "
                     f"{STRONGEST_RULE} ({', '.join(ABLATION_NAMES)}) nor a model folder or shipped model's name")
