"""A model folder as files: its config.json checked, its weights files whole, where a named model is found.

No torch here: a launcher checks a model with `verify_model` before it starts any node, and the nodes load the
weights themselves (`checkpoint.load_model`). The layout of the folder is in `checkpoint`'s docstring.
"""

import hashlib
import json
from pathlib import Path
from typing import Any

from dmarl_core.config import ConfigError, EnvConfig

from .frontier_layout import CANDIDATE_FEATURES, CONTEXT_FEATURES, MAX_CANDIDATES

FORMAT = "dmarl-checkpoint-1"
CODE_VERSION = "0.1.0"


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, or does not fit the environment; the message names it."""


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


MAX_CONFIG_BYTES = 4 << 20  # a config.json is a few kilobytes
MAX_WEIGHTS_BYTES = 1 << 30  # one weights file of a model this project trains is a few megabytes


def regular_file(path: Path, root: Path, limit: int) -> Path:
    """`path` if it is a regular file inside `root` (symlinks resolved) of at most `limit` bytes, else
    CheckpointError: never a device, a FIFO, a folder or a file elsewhere on the machine is read."""
    if not path.exists():
        raise CheckpointError(f"{path}: missing")
    real = path.resolve()
    if not real.is_relative_to(root.resolve()):
        raise CheckpointError(f"{path}: points outside the model folder {root}")
    if not real.is_file():
        raise CheckpointError(f"{path}: not a regular file")
    if real.stat().st_size > limit:
        raise CheckpointError(f"{path}: {real.stat().st_size} bytes, more than the {limit} such a file may have")
    return real


PACKAGE = "dmarl_agent"  # the shipped models are installed in its share folder: share/dmarl_agent/models/<name>
SOURCE_MODELS = Path(__file__).resolve().parents[3] / "models"  # the same models in a source checkout


def model_roots() -> list[Path]:
    """Where a model named without a path is looked up: the installed package's share folder (as colcon
    installs it, found through the ament index), then the source tree's models/ (a checkout used in place)."""
    roots = []
    try:
        from ament_index_python.packages import get_package_share_directory

        roots.append(Path(get_package_share_directory(PACKAGE)) / "models")
    except (ImportError, LookupError, OSError):
        pass  # not installed in an ament prefix (no AMENT_PREFIX_PATH, or the package is not in it)
    return [*roots, SOURCE_MODELS]


def resolve_model(spec: str | Path) -> Path:
    """The model folder a user names: a path to a folder (absolute, or relative to the working folder), or the
    name of a shipped model (`case5_mates`), found in `model_roots()`. CheckpointError says where it looked."""
    path = Path(spec)
    if path.is_dir() or len(path.parts) != 1 or not str(spec):
        return path  # a path: read_config names it if it is not a model folder
    for root in model_roots():
        if (root / path / "config.json").is_file():
            return root / path
    raise CheckpointError(f"{spec}: no such model folder, nor a shipped model of that name (looked in "
                          f"{', '.join(str(r) for r in model_roots())})")


def read_config(model_dir: Path) -> dict[str, Any]:
    path = model_dir / "config.json"
    if not model_dir.is_dir():
        raise CheckpointError(f"{model_dir}: no such model folder")
    try:
        meta = json.loads(regular_file(path, model_dir, MAX_CONFIG_BYTES).read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(meta).__name__}")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    for key in ("env", "layout", "num_agents", "hidden", "files"):
        if key not in meta:
            raise CheckpointError(f"{path}: missing key {key!r}")
    for key, kind in (("env", dict), ("layout", dict), ("files", dict), ("num_agents", int), ("hidden", int)):
        if not isinstance(meta[key], kind) or isinstance(meta[key], bool):
            raise CheckpointError(f"{path}: {key} must be a {kind.__name__}, got {meta[key]!r}")
    weights = meta.get("weights_dir", ".")
    if not isinstance(weights, str) or "/" in weights or weights in ("", ".."):
        raise CheckpointError(f"{path}: weights_dir must name a folder inside the model, got {weights!r}")
    return meta


FIT_FIELDS = ("num_agents", "reward_case", "cell_size", "detection_range", "comm_range", "grid_size")
# what a frontier model's features assume: its candidates' unknown counts are taken over the sensing window of the
# cells and detection range it was trained with (frontier_layout.SENSE_RADIUS); team size, map size and r_c (the
# world's comm_cells, an input of the candidates) may differ
FRONTIER_FIT_FIELDS = ("cell_size", "detection_range")
WHY_FIELD_FITS = {
    "cell_size": "its inputs are counted in cells of that size",
    "detection_range": "its candidates' features count unknown cells over the sensing window of that range",
    "num_agents": "it has one actor per agent (a frontier model runs any team size)",
    "grid_size": "its inputs are the whole map (a frontier model runs any map size)",
    "comm_range": "its transmission-map input marks the agents within that range (a frontier model runs any r_c)",
    "reward_case": "its critic learned that reward's values",
}


def check_env_fits(meta: dict[str, Any], env_cfg: EnvConfig | None, path: Path,
                   fields: tuple[str, ...] = FIT_FIELDS) -> EnvConfig:
    """The checkpoint's env config; if `env_cfg` is given, every field of `fields` (those that shape the
    observations or rewards the policy was trained on) must match, else CheckpointError names the field."""
    try:
        saved = EnvConfig.from_dict(meta["env"])
    except (ConfigError, TypeError) as exc:
        raise CheckpointError(f"{path}/config.json: bad env config ({exc})") from None
    if meta["num_agents"] != saved.num_agents:
        raise CheckpointError(f"{path}/config.json: num_agents {meta['num_agents']} but env has {saved.num_agents}")
    if env_cfg is not None:
        for name in fields:
            a, b = getattr(saved, name), getattr(env_cfg, name)
            if a != b:
                why = f": {WHY_FIELD_FITS[name]}" if name in WHY_FIELD_FITS else ""
                raise CheckpointError(f"{path}: checkpoint was trained with {name}={a!r}, the environment has "
                                      f"{b!r}{why}")
    return saved


def verify_model(model_dir: str | Path) -> dict[str, Any]:
    """The config of a model folder after checking, without building its networks, that every weights file it
    names is there and has the sha256 config.json records (what a launcher checks before it starts processes
    that each load the model). Raises CheckpointError naming the problem. `model_dir` may be a shipped model's
    name."""
    model_dir = resolve_model(model_dir)
    meta = read_config(model_dir)
    check_env_fits(meta, None, model_dir)
    if meta.get("action_space") == "frontier":
        check_frontier_layout(meta, model_dir)
    for name in weights_files(meta):
        path = model_dir / meta.get("weights_dir", ".") / name
        real = regular_file(path, model_dir, MAX_WEIGHTS_BYTES)
        if name not in meta["files"] or file_sha256(real) != meta["files"][name]:
            raise CheckpointError(f"{path}: contents differ from the sha256 in config.json (truncated or replaced)")
    return meta


def weights_files(meta: dict[str, Any]) -> list[str]:
    """The weights files a model's config needs, inside its weights_dir."""
    if meta.get("action_space") == "frontier":
        return ["actor_0.safetensors", "critic.safetensors"]
    return [*(f"actor_{k}.safetensors" for k in range(meta["num_agents"])), "critic.safetensors"]


def copy_verified_model(model_dir: str | Path, dest: Path) -> Path:
    """A copy of a model holding only what it needs, verified (`verify_model`): its config and its weights files as
    regular files of the model folder, each copied by content (no link is followed out, no other file goes along),
    each copy's sha256 checked again. `dest` must not exist yet."""
    model_dir = resolve_model(model_dir)
    meta = verify_model(model_dir)
    weights = meta.get("weights_dir", ".")
    (dest / weights).mkdir(parents=True)
    (dest / "config.json").write_text(json.dumps(meta, indent=1))  # the config that was verified, as it was read
    for name in weights_files(meta):
        real = regular_file(model_dir / weights / name, model_dir, MAX_WEIGHTS_BYTES)
        copy = dest / weights / name
        copy.write_bytes(real.read_bytes())
        if file_sha256(copy) != meta["files"][name]:
            raise CheckpointError(f"{real}: changed while it was copied to {copy}")
    return dest


def check_frontier_layout(meta: dict[str, Any], model_dir: Path) -> None:
    """A frontier model's candidate set and features must be this version's (CheckpointError says to retrain)."""
    layout = meta["layout"]
    if (layout.get("candidates"), layout.get("features")) != (MAX_CANDIDATES, CANDIDATE_FEATURES):
        raise CheckpointError(
            f"{model_dir}/config.json: trained on {layout.get('candidates')} candidates with "
            f"{layout.get('features', 10)} features each; this version offers {MAX_CANDIDATES} with "
            f"{CANDIDATE_FEATURES} (retrain with `dmarl train --action-space frontier`)")
    context = layout.get("context")
    if context != CONTEXT_FEATURES:
        raise CheckpointError(f"{model_dir}/config.json: layout.context is {context!r}; this version reads "
                              f"{CONTEXT_FEATURES} context features (retrain with `dmarl train --action-space "
                              "frontier`)")
