"""Checkpoints: safetensors weights (never unpickled) + config.json, verified at load.

models/NAME/
  config.json               env config, reward case, observation layout, network sizes, steps, seed, version,
                            the folder of the weights and the sha256 of every weights file
  actor_<k>.safetensors     one per agent (shipped models; an export writes them to weights_<NNNNNN>/)
  critic.safetensors
  weights_<NNNNNN>/         an export: a new folder of weights each time; the atomic rename of config.json is
                            the one switch from the old set to the new, so a kill leaves one whole model
  eval.json                 metrics on the 25 test maps (written by `dmarl eval --out` / the trainer)
  checkpoints/it_NNNNNN/    complete training states (weights, optimiser, value normaliser) for --resume
  checkpoints/LATEST        name of the newest complete one, replaced atomically after it is complete
"""

import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save

from dmarl_core.config import EnvConfig
from dmarl_core.fileio import atomic_write, atomic_write_json, fsync_dir

from .features import ObsLayout, critic_dim
from .model_folder import (
    CODE_VERSION,
    FIT_FIELDS,
    FORMAT,
    FRONTIER_FIT_FIELDS,
    MAX_WEIGHTS_BYTES,
    CheckpointError,
    check_env_fits,
    check_frontier_layout,
    file_sha256,
    read_config,
    regular_file,
    resolve_model,
)
from .networks import Actor, Critic


def _save_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    atomic_write(path, save({k: v.detach().contiguous().cpu() for k, v in tensors.items()}))


def write_model(out: Path, actors: Sequence[torch.nn.Module], critic: torch.nn.Module, meta: dict[str, Any]) -> None:
    """Export the policy all-or-nothing: the weights go to a new folder (fsynced), then config.json, which
    names that folder and the hashes, replaces the old one atomically; the previous weights are then removed."""
    out.mkdir(parents=True, exist_ok=True)
    previous = _weights_dir_name(out)
    name = f"weights_{meta.get('train', {}).get('iterations', 0):06d}"
    if name == previous:
        name += "b"
    for stale in out.glob("weights_*"):  # folders of exports killed before their switch: at most one is left
        if stale.is_dir() and stale.name != previous:
            shutil.rmtree(stale, ignore_errors=True)
    folder = out / name
    folder.mkdir()
    hashes = {}
    for k, actor in enumerate(actors):
        path = folder / f"actor_{k}.safetensors"
        _save_tensors(path, actor.state_dict())
        hashes[path.name] = file_sha256(path)
    _save_tensors(folder / "critic.safetensors", critic.state_dict())
    hashes["critic.safetensors"] = file_sha256(folder / "critic.safetensors")
    fsync_dir(folder)
    atomic_write_json(out / "config.json", {**meta, "format": FORMAT, "code_version": CODE_VERSION,
                                            "weights_dir": name, "files": hashes})
    if previous not in (None, ".", name):
        shutil.rmtree(out / previous, ignore_errors=True)
    for stale in out.glob("weights_*"):  # folders of exports killed before their switch
        if stale.is_dir() and stale.name != name:
            shutil.rmtree(stale, ignore_errors=True)


def _weights_dir_name(model_dir: Path) -> str | None:
    try:
        meta = json.loads((model_dir / "config.json").read_text())
    except (OSError, ValueError):
        return None
    return meta.get("weights_dir", ".") if isinstance(meta, dict) else None


def _load_tensors(path: Path, expected_sha: str | None, root: Path) -> dict[str, torch.Tensor]:
    """The tensors of a weights file inside `root`, checked: its sha256 (when given), then every value finite."""
    real = regular_file(path, root, MAX_WEIGHTS_BYTES)
    if expected_sha is not None and file_sha256(real) != expected_sha:
        raise CheckpointError(f"{path}: contents differ from the sha256 in config.json (truncated or replaced)")
    try:
        tensors = load_file(str(real))  # safetensors: tensors only, no code is ever executed
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{path}: not a readable safetensors file ({exc})") from None
    bad = sorted(name for name, t in tensors.items() if t.is_floating_point() and not bool(torch.isfinite(t).all()))
    if bad:
        raise CheckpointError(f"{path}: non-finite values (NaN or inf) in {bad[:3]}")
    return tensors


def _load_into(module: torch.nn.Module, tensors: dict[str, torch.Tensor], path: Path) -> None:
    own = module.state_dict()
    missing = sorted(set(own) - set(tensors))
    extra = sorted(set(tensors) - set(own))
    if missing or extra:
        raise CheckpointError(f"{path}: tensors do not fit the network (missing {missing[:3]}, unexpected {extra[:3]})")
    for name, value in tensors.items():
        if tuple(value.shape) != tuple(own[name].shape):
            raise CheckpointError(
                f"{path}: tensor {name} has shape {tuple(value.shape)}, the network needs {tuple(own[name].shape)}"
            )
    module.load_state_dict(tensors)


def load_model(model_dir: str | Path, env_cfg: EnvConfig | None = None) -> tuple[list[torch.nn.Module], torch.nn.Module,
                                                                            dict]:
    """Actors, critic and config of a model folder, verified; raises CheckpointError naming the problem.
    A primitive-action model has one actor per agent and must fit `env_cfg` in every field of FIT_FIELDS; a
    frontier-selection model (`action_space: frontier`) has one shared actor (the list holds it once) for any team
    and map size, and must fit it in FRONTIER_FIT_FIELDS. `model_dir` may be a shipped model's name."""
    model_dir = resolve_model(model_dir)
    meta = read_config(model_dir)
    frontier = meta.get("action_space") == "frontier"
    saved = check_env_fits(meta, env_cfg, model_dir, FRONTIER_FIT_FIELDS if frontier else FIT_FIELDS)
    weights = model_dir / meta.get("weights_dir", ".")
    actors, critic = _frontier_networks(meta, model_dir) if frontier else _primitive_networks(meta, saved, model_dir)
    names = [f"actor_{k}.safetensors" for k in range(len(actors))]
    extra = sorted(p.name for p in weights.glob("actor_*.safetensors") if p.name not in names)
    if extra:
        raise CheckpointError(f"{model_dir}: {len(extra)} actor files beyond the {len(actors)} of config.json: {extra}")
    for module, name in (*zip(actors, names), (critic, "critic.safetensors")):
        path = weights / name
        _load_into(module, _load_tensors(path, meta["files"].get(name), model_dir), path)
    return [a.eval() for a in actors], critic.eval(), meta


def _primitive_networks(meta: dict, saved: EnvConfig, model_dir: Path) -> tuple[list[Actor], Critic]:
    try:
        layout = ObsLayout(**meta["layout"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{model_dir}/config.json: bad observation layout ({exc})") from None
    size = saved.grid_size
    actors = [Actor(layout, size, size, hidden=meta["hidden"]) for _ in range(saved.num_agents)]
    return actors, Critic(critic_dim(saved.num_agents, layout.coarse), saved.num_agents, hidden=meta["hidden"])


def _frontier_networks(meta: dict, model_dir: Path) -> tuple[list[torch.nn.Module], torch.nn.Module]:
    from .frontier import FrontierActor, FrontierCritic, TeamCritic

    check_frontier_layout(meta, model_dir)
    hidden = meta["hidden"]
    critic = TeamCritic(hidden) if meta.get("critic") == "team" else FrontierCritic(hidden)
    return [FrontierActor(hidden)], critic


# ----------------------------------------------------------------- training states for --resume


def save_training_state(out: Path, iteration: int, tensors: dict[str, torch.Tensor], state: dict[str, Any],
                        keep: int = 2) -> Path:
    """A complete folder checkpoints/it_NNNNNN, then LATEST points at it (atomically)."""
    root = out / "checkpoints"
    name = f"it_{iteration:06d}"
    tmp = root / f".{name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        _save_tensors(tmp / "state.safetensors", tensors)
        atomic_write_json(tmp / "state.json", {**state, "iteration": iteration,
                                               "sha256": file_sha256(tmp / "state.safetensors")})
    except OSError as exc:  # a full disk: this iteration's state is lost, the complete ones before it are not
        shutil.rmtree(tmp, ignore_errors=True)
        latest = root / "LATEST"
        before = (f"{root / latest.read_text().strip()} is kept and --resume continues from it" if latest.exists()
                  else "no earlier checkpoint exists")
        raise OSError(f"could not write the training state of iteration {iteration} in {root} "
                      f"({exc.strerror or exc}): it is lost; {before}") from None
    final = root / name
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    atomic_write(root / "LATEST", name.encode())
    kept = sorted(p for p in root.glob("it_*") if p.is_dir() and p.name <= name)[-keep:]
    for old in root.glob("it_*"):  # older ones, and any of a later iteration (left by another run)
        if old.is_dir() and old not in kept:
            shutil.rmtree(old)
    return final


def load_training_state(out: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]] | None:
    latest = out / "checkpoints" / "LATEST"
    if not latest.exists():
        return None
    folder = out / "checkpoints" / latest.read_text().strip()
    try:
        state = json.loads((folder / "state.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{folder}: unreadable training state ({exc})") from None
    tensors = _load_tensors(folder / "state.safetensors", state.get("sha256"), out)
    return tensors, state


def training_tensors(actors, critic, optims, critic_optim, vnorm) -> dict[str, torch.Tensor]:
    """Everything --resume needs as flat named tensors: weights, Adam states, value normaliser."""
    out: dict[str, torch.Tensor] = {}
    for k, (a, o) in enumerate(zip(actors, optims)):
        out.update({f"actor{k}.{n}": v for n, v in a.state_dict().items()})
        out.update(_optim_tensors(f"optim{k}", o))
    out.update({f"critic.{n}": v for n, v in critic.state_dict().items()})
    out.update(_optim_tensors("critic_optim", critic_optim))
    out.update({"vnorm.mean": vnorm.mean, "vnorm.sq": vnorm.sq, "vnorm.debias": vnorm.debias})
    return out


def _optim_tensors(prefix: str, optim: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    out = {}
    for i, st in optim.state_dict()["state"].items():
        for name, value in st.items():
            out[f"{prefix}.{i}.{name}"] = value if torch.is_tensor(value) else torch.tensor(value)
    return out


def restore_training_tensors(tensors, actors, critic, optims, critic_optim, vnorm) -> None:
    """The inverse of `training_tensors`, in place."""
    for k, (a, o) in enumerate(zip(actors, optims)):
        a.load_state_dict({n[len(f"actor{k}."):]: v for n, v in tensors.items() if n.startswith(f"actor{k}.")})
        _restore_optim(f"optim{k}", o, tensors)
    critic.load_state_dict({n[len("critic."):]: v for n, v in tensors.items() if n.startswith("critic.")})
    _restore_optim("critic_optim", critic_optim, tensors)
    vnorm.mean, vnorm.sq, vnorm.debias = tensors["vnorm.mean"], tensors["vnorm.sq"], tensors["vnorm.debias"]


def _restore_optim(prefix: str, optim: torch.optim.Optimizer, tensors) -> None:
    sd = optim.state_dict()
    state: dict[int, dict] = {}
    for name, value in tensors.items():
        if name.startswith(prefix + "."):
            i, key = name[len(prefix) + 1:].split(".", 1)
            state.setdefault(int(i), {})[key] = value
    sd["state"] = state
    optim.load_state_dict(sd)
