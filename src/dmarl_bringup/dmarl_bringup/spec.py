"""A launch as the user asks for it (`LaunchRequest`: every `dmarl launch` flag) and as it will run
(`LaunchSpec`: every value checked, the model's config read once into its world, the team size settled), built
before any process starts so that a bad value is named in the launcher's own terms."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

from dmarl_core.config import EVAL_HORIZON, EnvConfig
from dmarl_core.fileio import check_writable
from dmarl_msgs_py import ros, timing


class LaunchError(RuntimeError):
    """A launch that could not run or finish; the message says which process and why."""


@dataclass(frozen=True)
class LaunchRequest:
    """What `dmarl launch` was asked for (its flags, with their defaults)."""

    policy: Path  # a model folder or a shipped model's name
    out: Path  # the run's folder: metrics.json, final.png, agent_<k>.json, params.yaml, the logs
    agents: int | None = None  # the team size (a frontier model runs any); None: the model's
    test_map: int = 0  # a shipped test map, unless map_file or map_seed
    map_file: Path | None = None  # a map_server YAML
    map_seed: int | None = None  # a generated map
    record: Path | None = None  # a new rosbag2 bag folder for the run's every topic
    domain: int | None = None  # the ROS domain id; None: ROS_DOMAIN_ID, else a free one held for the run
    horizon: int = EVAL_HORIZON
    seed: int = 0  # the agents' sampling seed (the eval seed)
    progress: bool = True  # print the run's progress
    action_timeout: float = timing.ACTION_TIMEOUT_S
    drop_rate: float = 0.0  # a lossy radio: the share of exchanged maps lost
    exchange_timeout: float = timing.EXCHANGE_TIMEOUT_S
    hosts: bool = False  # every node on a network host of its own (root)
    overlay: bool = True  # with hosts: DDS over WireGuard; False (the bare bridge) only for `dmarl bench launch`
    comm_range: float | None = None  # the world's r_c, m; None: the model's
    family: str | None = None  # an evaluation set's world (dense, clustered, rooms, ...) for a generated map
    detection_range: float | None = None  # the world's sensing range, m; None: the model's


@dataclass(frozen=True)
class LaunchSpec:
    """A checked launch: absolute paths a node started anywhere can use, the world the nodes run (the model's,
    with the team size and horizon of the launch), and the domain the user chose (None: a free one is claimed)."""

    request: LaunchRequest
    policy: Path
    out: Path
    world: EnvConfig
    domain: int | None

    @property
    def num_agents(self) -> int:
        return self.world.num_agents

    @property
    def where(self) -> dict:
        """The simulator's map choice as parameters (a map file is its launch argument)."""
        r = self.request
        return {} if r.map_file is not None else {"map_seed": r.map_seed} if r.map_seed is not None else {
            "test_map": r.test_map}

    @classmethod
    def check(cls, request: LaunchRequest) -> LaunchSpec:
        """Every value of the request checked, the model verified and its world built (as the simulator will
        build it), before anything starts; raises LaunchError (or CheckpointError) naming the problem."""
        from dmarl_agent.model_folder import resolve_model, verify_model  # no torch: the nodes start 2 s sooner

        r = request
        check_values(r)
        policy, out = resolve_model(r.policy).resolve(), Path(r.out).resolve()
        try:
            domain = ros.domain_id(r.domain) if r.domain is not None or os.environ.get("ROS_DOMAIN_ID") else None
        except ValueError as exc:
            raise LaunchError(str(exc)) from None
        meta = verify_model(policy)  # every weights file whole (raises CheckpointError naming the problem)
        world = EnvConfig.from_dict(meta["env"]).replace(horizon=r.horizon)
        ranges = {name: value for name, value in (("comm_range", r.comm_range),
                                                  ("detection_range", r.detection_range)) if value is not None}
        if r.family is not None:
            from dmarl_sim.testmaps import EVAL_SETS

            ranges = {**EVAL_SETS[r.family][0], **ranges}  # the family's map generator and starts
        if ranges:
            from dmarl_agent.model_folder import FIT_FIELDS, FRONTIER_FIT_FIELDS, check_env_fits
            from dmarl_core.config import ConfigError

            try:
                world = world.replace(**ranges)
            except ConfigError as exc:
                raise LaunchError(str(exc)) from None
            frontier = meta.get("action_space") == "frontier"
            check_env_fits(meta, world, policy, FRONTIER_FIT_FIELDS if frontier else FIT_FIELDS)  # names the field
        if r.agents is not None and meta.get("action_space") == "frontier":  # one shared actor: any team size
            world = world.replace(num_agents=r.agents)
        elif r.agents is not None and r.agents != world.num_agents:
            raise LaunchError(f"--agents {r.agents}: the checkpoint {policy} has actors for {world.num_agents} "
                              "agents (a frontier-selection model runs any team size)")
        check_world(world, r)
        return cls(r, policy, out, world, domain)


def check_values(r: LaunchRequest) -> None:
    """The request's own values: ranges, files that must exist, places that must be writable."""
    from dmarl_sim.testmaps import TESTSET_SIZE

    if not 0.0 <= r.drop_rate < 1.0:
        raise LaunchError(f"--drop-rate must be in [0, 1), got {r.drop_rate}")
    if r.seed < 0 or (r.map_seed is not None and r.map_seed < 0):
        raise LaunchError(f"--seed and --map-seed must be >= 0, got {r.seed}, {r.map_seed}")
    if r.horizon < 1:
        raise LaunchError(f"--horizon must be >= 1, got {r.horizon}")
    if r.map_file is None and r.map_seed is None and not 0 <= r.test_map < TESTSET_SIZE:
        raise LaunchError(f"--test-map must be in 0..{TESTSET_SIZE - 1}, got {r.test_map}")
    if r.family is not None:
        from dmarl_sim.testmaps import EVAL_SETS

        if r.family not in EVAL_SETS:
            raise LaunchError(f"--family must be one of {tuple(EVAL_SETS)}, got {r.family!r}")
        if r.map_seed is None:
            raise LaunchError(f"--family {r.family} is a generator of maps: give --map-seed (the test maps and a "
                              "map file bring their own)")
    if r.map_file is not None and not Path(r.map_file).is_file():
        raise LaunchError(f"--map {r.map_file}: not a file")
    out, record = Path(r.out), None if r.record is None else Path(r.record)
    if out.exists() and not out.is_dir():
        raise LaunchError(f"--out {out} is a file; name a folder")
    if record is not None:
        check_new_bag(record)
    try:  # a place that cannot be written is named now, not after the run
        check_writable(out / "metrics.json", "--out")
        if record is not None:
            check_writable(record / "metadata.yaml", "--record")
    except OSError as exc:
        raise LaunchError(str(exc)) from None


def check_new_bag(record: Path) -> None:
    """A bag folder that does not exist yet, as `ros2 bag record -o` wants it: never a file, an existing folder (empty
    or not: another run's bag is never mixed in) or a link (whose target could be anywhere)."""
    if record.suffix == ".mcap" or record.is_file():
        raise LaunchError(f"--record {record}: name a bag folder (as `ros2 bag record -o` does), not a file")
    if record.is_symlink():
        raise LaunchError(f"--record {record}: it is a link; name a new bag folder")
    if record.exists():
        raise LaunchError(f"--record {record}: it exists; name a new bag folder (`ros2 bag record -o` refuses an "
                          "existing one too)")


def check_world(world: EnvConfig, r: LaunchRequest) -> None:
    """The world the simulator will build, built here first (the same function), so that a map that does not
    load, or that has no room for the team, is named before any process starts, with the launcher's flags."""
    from dmarl_core.maps import MapFileError
    from dmarl_sim.sim_node import choose_world

    try:
        choose_world(world, r.test_map, str(r.map_file or ""), -1 if r.map_seed is None else r.map_seed, r.seed,
                     report=lambda line: print(line, file=sys.stderr))
    except MapFileError as exc:
        raise LaunchError(f"--map {exc}") from None
    except ValueError as exc:
        message = str(exc).replace("num_agents=", "--agents ").replace("use map_seed or map", "use --map-seed or --map")
        raise LaunchError(message) from None


@dataclass(frozen=True)
class RunContext:
    """Where a run writes and how it is followed: the launcher's settings of one run, on any deployment."""

    out: Path  # the run's folder
    num_agents: int
    record: Path | None  # the bag folder, if recorded
    domain: int  # the run's ROS domain id
    progress: bool  # print the progress
    drop_rate: float  # the lossy radio's share of lost maps (reported)
    params: Path  # the run's params file (reported)
