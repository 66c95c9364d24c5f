"""The `dmarl` command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable
from pathlib import Path

from dmarl_core.config import EVAL_HORIZON, ConfigError, EnvConfig
from dmarl_core.fileio import atomic_write, atomic_write_json, check_writable
from dmarl_core.maps import MapFileError
from dmarl_msgs_py.exit_codes import ExitCode
from dmarl_sim.evaluation import evaluate, public, table
from dmarl_sim.testmaps import EVAL_SETS, TESTSET_SIZE, eval_set_maps, load_map_dir, load_testset, make_testset
from dmarl_train.named_policies import ABLATION_NAMES, POLICY_NAMES
from dmarl_train.train_config import TrainConfig

from .config_args import add_config_arguments, config_from_args


class CliError(Exception):
    """A bad command-line value; the message names it."""


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _add_worker_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=int, default=0,
                        help="Ray actors that evaluate parts of the maps (a learned policy) or whole policies; 0: in "
                             "this process, without Ray. The JSON is the same either way")
    parser.add_argument("--ray-address", default="",
                        help="with --workers: a running Ray cluster to join (host:port); empty: a local one on "
                             "loopback")


def _worker_pool(args: argparse.Namespace):
    from dmarl_train.workers import make_pool

    if args.workers < 0:
        raise CliError(f"--workers must be >= 0, got {args.workers}")
    if args.ray_address and not args.workers:
        raise CliError("--ray-address needs --workers N (the actors to start on that cluster)")
    return make_pool(args.workers, args.ray_address, log=lambda line: print(line, file=sys.stderr))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dmarl", description="D-MARL: multi-agent exploration with communication")
    sub = parser.add_subparsers(dest="command", required=True)

    ev = sub.add_parser("eval", help="evaluate a policy (baseline name or model folder) on the test maps")
    ev.add_argument("--policy", required=True,
                    help=f"a baseline ({', '.join(POLICY_NAMES)}), an ablation of strongest-rule "
                    f"({', '.join(ABLATION_NAMES)}), a model folder or a shipped model's name")
    ev.add_argument("--maps", type=_positive_int, default=TESTSET_SIZE, help="use the first N test maps")
    ev.add_argument("--maps-dir", type=Path, default=None, help="evaluate on every map_server YAML in DIR")
    ev.add_argument("--family", "--eval-set", dest="family", choices=tuple(EVAL_SETS), default=None,
                    help="generated maps of this evaluation set instead of the 25 test maps (default with --agents or "
                    "--grid-size: rect)")
    ev.add_argument("--agents", type=_positive_int, default=None, help="team size (generated maps; default 4)")
    ev.add_argument("--grid-size", type=_positive_int, default=None, help="map side in cells (generated maps)")
    add_world_arguments(ev)
    ev.add_argument("--horizon", type=_positive_int, default=EVAL_HORIZON, help="steps before a run counts failed")
    ev.add_argument("--out", type=Path, default=None, help="write the metrics JSON here")
    ev.add_argument("--png", type=Path, default=None, help="write a picture of the run on the first map")
    ev.add_argument("--seed", type=int, default=0, help="seed of the policy's randomness")
    ev.add_argument("--tie-break", choices=("random", "first"), default="random",
                    help="baselines: among equally near frontier cells take a random one or the first")
    _add_worker_arguments(ev)

    cp = sub.add_parser("compare", help="two policies on the same maps and starts: the paired difference of steps "
                        "with a bootstrap interval")
    cp.add_argument("--policy", required=True, help="a baseline, a model folder or a shipped model's name")
    cp.add_argument("--with", dest="reference", default="minpos-gain", help="the policy to compare against")
    cp.add_argument("--maps", type=_positive_int, default=100, help="maps of the set (default 100)")
    cp.add_argument("--family", "--eval-set", dest="family", choices=tuple(EVAL_SETS), default="paired",
                    help="the evaluation set whose maps both run on (default paired: the test maps' generator on "
                    "a stream of its own)")
    cp.add_argument("--agents", type=_positive_int, default=None, help="team size (default: the policy's world)")
    cp.add_argument("--grid-size", type=_positive_int, default=None, help="map side in cells")
    add_world_arguments(cp)
    cp.add_argument("--horizon", type=_positive_int, default=EVAL_HORIZON, help="steps before a run counts failed")
    cp.add_argument("--seed", type=int, default=0, help="seed of both policies' randomness and of the bootstrap")
    cp.add_argument("--out", type=Path, default=None, help="write the comparison JSON here")

    rt = sub.add_parser("realtime", help="teams on the goal interface in the real-time world (simulated seconds): "
                        "the learned model and the goal-publishing rules from the same starts on one map")
    rt.add_argument("--policy", default="case5_mates", help="a frontier model (name or folder) or a goal rule "
                    "(nearest-frontier, minpos-gain)")
    rt.add_argument("--with", dest="others", default="nearest-frontier,minpos-gain",
                    help="comma-separated policies to run beside it on the same map and starts ('' for none)")
    rt.add_argument("--map", type=Path, default=None, help="a map_server YAML (default: a generated SLAM-style map)")
    rt.add_argument("--map-seed", type=int, default=0, help="the generated SLAM-style map's seed (without --map)")
    rt.add_argument("--agents", type=_positive_int, default=3, help="robots")
    rt.add_argument("--speed", type=float, default=0.5, help="m/s a robot drives")
    rt.add_argument("--sense-range", type=float, default=3.0, help="m a robot sees (walls occlude)")
    rt.add_argument("--comm-range", type=float, default=None, help="m within which robots hear each other "
                    "(default: the model's r_c)")
    rt.add_argument("--decision-rate", type=float, default=2.0, help="decisions per simulated second")
    rt.add_argument("--share-in-range", action="store_true", help="a model also shares its map whenever a teammate "
                    "is in range, as the rules do (default: when it chooses comm)")
    rt.add_argument("--target", type=float, default=0.9, help="share of the reachable free space that ends a run")
    rt.add_argument("--horizon", type=float, default=3600.0, help="simulated seconds before a run counts failed")
    rt.add_argument("--seed", type=int, default=0, help="the start cells and the policies' randomness")
    rt.add_argument("--out", type=Path, default=None, help="folder for realtime.json and final.png")

    bl = sub.add_parser("baselines", help="every baseline (MinPos, frontier and their variants) on the test maps")
    bl.add_argument("--out", type=Path, default=Path("out"), help="folder for JSON, table and pictures")
    bl.add_argument("--maps", type=_positive_int, default=TESTSET_SIZE)

    tr = sub.add_parser("train", help="train a policy: a recipe (--recipe NAME), or every setting as a flag",
                        description="`dmarl train --recipe NAME [--seed S] [--out DIR]` trains a shipped model's "
                        "recipe (recipes/NAME.toml). Without --recipe every TrainConfig field and every field of "
                        "its EnvConfig (the training world) is one flag below; docs/training.md says what they do.")
    tr.add_argument("--recipe", default=None, help="a recipe's name (recipes/NAME.toml) or a .toml file; beside it "
                    f"only {as_flags(RECIPE_MAY_CHANGE)} and the world's {as_flags(RECIPE_WORLD)} may be given "
                    "(default --out: out/models/NAME, NAME_seedS for a seed other than 0)")
    add_config_arguments(tr, TrainConfig, aliases={"reward_case": ["--case"]})

    la = sub.add_parser("launch", help="deploy: the simulator node and one process per agent over DDS")
    la.add_argument("--policy", type=Path, required=True,
                    help="a model folder or a shipped model's name, e.g. case5_mates")
    la.add_argument("--agents", type=_positive_int, default=None,
                    help="team size: any for a frontier-selection model, the checkpoint's for a primitive one")
    where = la.add_mutually_exclusive_group()
    where.add_argument("--test-map", type=int, default=None, help="index of a shipped test map (default 0)")
    where.add_argument("--map-seed", type=int, default=None, help="generate the map from this seed")
    where.add_argument("--map", type=Path, default=None,
                       help="a map_server YAML, resampled to the policy's cells (what was done is printed)")
    la.add_argument("--out", type=Path, default=Path("out/launch"),
                    help="folder for metrics.json, final.png, agent_<k>.json, params.yaml and the logs")
    la.add_argument("--record", type=Path, default=None, metavar="BAG",
                    help="record every topic of the run and /rosout to this rosbag2 bag folder (BAG/metadata.yaml, "
                         "BAG/BAG_0.mcap), as `ros2 bag record -s mcap -o BAG` would")
    la.add_argument("--horizon", type=_positive_int, default=EVAL_HORIZON,
                    help="steps before the run is cut (it ends earlier at the target coverage)")
    la.add_argument("--seed", type=int, default=0, help="action-sampling seed (the eval seed)")
    la.add_argument("--domain", type=int, default=None,
                    help="ROS domain id (default: ROS_DOMAIN_ID if set, else a free one in 1..100 held for this run)")
    la.add_argument("--drop-rate", type=float, default=0.0, help="lossy radio: share of exchanged maps lost")
    add_world_arguments(la)
    la.add_argument("--family", choices=tuple(EVAL_SETS), default=None,
                    help="with --map-seed: the map generated as this evaluation set's (rooms, dense, ...)")
    la.add_argument("--hosts", action="store_true",
                    help="every node on a network host of its own (a network namespace per robot and one for the "
                         "simulator, on a bridge of the run's own; needs root, ip, nft, wireguard-go and wg), every "
                         "DDS packet over a WireGuard overlay between the run's hosts, the radio range enforced by "
                         "nftables rules; docs/deployment.md, 'One host per robot'")
    rt_l = la.add_argument_group("the real-time world (--realtime): robots, lidar, SLAM, nav2 and radio stand-ins; "
                                 "agents on the goal interface")
    rt_l.add_argument("--realtime", action="store_true",
                      help="robots that drive to the agents' goals in simulated seconds (--map or --map-seed: a "
                           "map_server YAML or a generated SLAM-style map); --policy also takes the goal rules "
                           "frontier (nearest frontier, explore_lite's) and minpos-gain")
    rt_l.add_argument("--speed-up", type=float, default=None, help="simulated seconds per wall second (default 4)")
    rt_l.add_argument("--speed", type=float, default=None, help="m/s a robot drives (default 0.5)")
    rt_l.add_argument("--sense-range", type=float, default=None, help="m a robot's lidar sees (default 3)")
    rt_l.add_argument("--horizon-s", type=float, default=None, help="simulated seconds before the run counts as "
                      "failed (default 1800)")
    rt_l.add_argument("--target", type=float, default=None, help="share of the reachable free space that ends the "
                      "run (default 0.9)")
    rt_l.add_argument("--map-latency", type=float, default=None, help="simulated seconds each map comes late")
    rt_l.add_argument("--share-in-range", action="store_true", help="a model's agents also share their maps whenever "
                      "a teammate is in range, as the rules do (the agents' share_in_range)")
    rt_l.add_argument("--kill", action="append", default=[], metavar="ROBOT@S",
                      help="SIGKILL robot ROBOT's agent at S simulated seconds (repeatable)")
    rt_l.add_argument("--rejoin", action="append", default=[], metavar="ROBOT@S",
                      help="start a killed robot's agent again at S simulated seconds (repeatable)")

    pf = sub.add_parser("params-file", help="write the team's params file (the world once under /**) for "
                        "launch/team.launch.py: the shipped one, or one for a model's own world")
    pf.add_argument("--policy", help="a model folder or a shipped model's name (its world, its team size); "
                    "without it: the paper's world, as the shipped params/team.params.yaml")
    pf.add_argument("--out", type=Path, help="the file to write (default out/params/<model>.params.yaml)")
    pf.add_argument("--horizon", type=_positive_int, default=EVAL_HORIZON)

    rf = sub.add_parser("recording", help="recordings: finish one cut by a crash (BAG/BAG_0.mcap.part)")
    rfs = rf.add_subparsers(dest="what", required=True)
    fin = rfs.add_parser("finish", help="rewrite a .part recording as a complete MCAP and bag (keeps every "
                         "finished chunk)")
    fin.add_argument("partial", type=Path, help="the BAG/BAG_0.mcap.part file a killed launch left")
    fin.add_argument("--out", type=Path, default=None, help="default: the name without .part")

    rs = sub.add_parser("results", help="regenerate docs/results.md and its figures from models/")
    only = rs.add_mutually_exclusive_group()
    only.add_argument("--frontier-only", action="store_true",
                      help="regenerate only the learned-frontier section (docs/results_frontier.json)")
    only.add_argument("--main-only", action="store_true",
                      help="regenerate only the paper's study (Table I, families, figures); the frontier section "
                           "already in docs/results.md is kept")
    rs.add_argument("--models", type=Path, default=Path("models"))
    rs.add_argument("--docs", type=Path, default=Path("docs"))
    _add_worker_arguments(rs)

    rl = sub.add_parser("reliability", help="lossy-radio degradation curve of the deployed system; docs/reliability.md")
    rl.add_argument("--policy", type=Path, default=Path("models/case4"))
    rl.add_argument("--maps", type=_positive_int, default=5)
    rl.add_argument("--rates", default="0,0.1,0.3,0.5", help="comma-separated drop rates in [0, 1)")

    bench = sub.add_parser("bench", help="benchmarks that print figures")
    bsub = bench.add_subparsers(dest="what", required=True)
    be = bsub.add_parser("env", help="batch env vs PettingZoo loop, agent-steps/s on one core")
    be.add_argument("--out", type=Path, default=None)
    be.add_argument("--worlds", type=_positive_int, default=256)
    be.add_argument("--seconds", type=float, default=3.0)

    bd = bsub.add_parser("ros", help="numpy <-> OccupancyGrid, rclpy serialization; messages/s between processes")
    bd.add_argument("--out", type=Path, default=None)
    bd.add_argument("--seconds", type=float, default=2.0)

    bt = bsub.add_parser("train", help="agent-samples/s of rollout and HAPPO update")
    bt.add_argument("--out", type=Path, default=None)
    bt.add_argument("--iterations", type=_positive_int, default=3)
    bt.add_argument("--workers", default="", help="comma-separated worker counts, e.g. 1,2: instead, agent-samples/s "
                    "of the ES scoring on that many Ray workers each (a local cluster), their ratio, and the bytes "
                    "an iteration sends")

    bl2 = bsub.add_parser("launch", help="deployed steps/s vs in-process env on the same run")
    bl2.add_argument("--out", type=Path, default=None)
    bl2.add_argument("--policy", type=Path, default=Path("models/case4"))
    bl2.add_argument("--steps", type=_positive_int, default=300)
    bl2.add_argument("--hosts", action="store_true", help="the same run on one network host per robot too "
                     "(dmarl launch --hosts: root, ip, nft, wireguard-go, wg): the bare bridge against the "
                     "overlay (medians of 3 each), an outsider on the bridge, a compromised robot, each peer's "
                     "busiest second beside its rate limit, and the radio rules' cost")

    bm = bsub.add_parser("map", help="loading a SLAM-style map_server map of SIDE x SIDE pixels: seconds, peak "
                         "memory against a process that only imports the loader")
    bm.add_argument("--out", type=Path, default=None)
    bm.add_argument("--side", type=_positive_int, default=10_000, help="pixels a side (10000: 10⁸ pixels)")
    bm.add_argument("--resolution", type=float, default=0.05, help="metres per pixel")
    bm.add_argument("--cell-size", type=float, default=0.5, help="metres per cell of the world")

    bg = bsub.add_parser("goal", help="the goal interface's time per decision (map resampling included) on one "
                         "core, on a SLAM-style map")
    bg.add_argument("--out", type=Path, default=None)
    bg.add_argument("--side", type=_positive_int, default=600, help="pixels a side at 0.05 m")
    bg.add_argument("--decisions", type=_positive_int, default=40)

    bf = bsub.add_parser("flood", help="deployed run alone vs flooded by an outsider: steps/s, agent memory, parity")
    bf.add_argument("--out", type=Path, default=None)
    bf.add_argument("--policy", type=Path, default=Path("models/case4"))
    bf.add_argument("--test-map", type=int, default=0)

    rc = sub.add_parser("reward-check", help="per-agent discounted return of each reward case for fixed behaviours "
                                             "(MinPos, minpos-gain, the frontier teacher) beside their steps")
    rc.add_argument("--team-sizes", default="2,4,8", help="comma-separated team sizes")
    rc.add_argument("--worlds", type=_positive_int, default=16, help="training-distribution maps per team size")
    rc.add_argument("--horizon", type=_positive_int, default=400)
    rc.add_argument("--out", type=Path, default=None, help="also write the figures as JSON")

    ry = sub.add_parser("ray", help="Ray's own `ray` command (start, stop, status) with every node on loopback: "
                        "a cluster of several raylets on this machine for --workers (docs/training.md)")
    ry.add_argument("ray_args", nargs=argparse.REMAINDER, help="what `ray` takes, e.g. start --head --port 6379")

    mp = sub.add_parser("maps", help="map files")
    msub = mp.add_subparsers(dest="what", required=True)
    mt = msub.add_parser("make-testset", help="regenerate a test set folder from its seeds")
    mt.add_argument("--out", type=Path, required=True)
    mg = msub.add_parser("generate", help="write one generated map as map_server YAML + PGM")
    mg.add_argument("--seed", type=int, required=True)
    mg.add_argument("--out", type=Path, required=True)
    mg.add_argument("--density", type=float, default=0.2)
    mg.add_argument("--family", default="rect")
    mg.add_argument("--size", type=_positive_int, default=50)
    return parser


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--comm-range", type=float, default=None, help="r_c, m: robots within it can exchange maps "
                        "(default: the policy's world)")
    parser.add_argument("--detection-range", type=float, default=None, help="sensing range, m, a whole number of "
                        "cells (default: the policy's world)")


def world_overrides(args: argparse.Namespace) -> dict:
    """The world's fields a command line gives (team size, map side, radio and sensing ranges)."""
    return {**({"num_agents": args.agents} if args.agents else {}),
            **({"grid_size": args.grid_size} if args.grid_size else {}),
            **({"comm_range": args.comm_range} if args.comm_range is not None else {}),
            **({"detection_range": args.detection_range} if args.detection_range is not None else {})}


def _eval_cases(args: argparse.Namespace, cfg: EnvConfig):
    if args.maps_dir is not None:
        return load_map_dir(args.maps_dir, cfg.num_agents, cfg, seed=args.seed,
                            report=lambda line: print(f"map {line}", file=sys.stderr))[: args.maps]
    if args.family is not None or args.agents is not None or args.grid_size is not None:
        return eval_set_maps(args.family or "rect", args.maps, cfg)
    return load_testset(limit=args.maps)


def cmd_eval(args: argparse.Namespace) -> int:
    from dmarl_train.named_policies import make_policy, native_config
    from dmarl_train.workers import EvalJob, evaluate_jobs

    if args.maps_dir is not None and (args.family or args.grid_size):
        raise CliError("--maps-dir brings its own maps: it cannot be combined with --family or --grid-size")
    overrides = {**(EVAL_SETS[args.family][0] if args.family else {}), **world_overrides(args)}
    # the world to run in (the model's own, or the paper's, with the overrides); a model that cannot run there
    # says which field it was trained with
    for place, flag in ((args.out, "--out"), (args.png, "--png")):  # named now, not after the evaluation
        if place is not None:
            check_writable(place, flag)
    world = native_config(args.policy).replace(**overrides) if overrides else None
    _, cfg = make_policy(args.policy, args.seed, args.tie_break, world)  # refuses a model that cannot run there
    cfg = cfg.replace(horizon=args.horizon)
    cases = _eval_cases(args, cfg)
    job = EvalJob(args.policy, cfg, cases, record=0, world=world, seed=args.seed, tie_break=args.tie_break)
    pool = _worker_pool(args)
    try:
        [result] = evaluate_jobs(pool, [job])
    finally:
        pool.close()
    result["policy"] = args.policy
    result["world"] = cfg.to_dict()  # the world it ran in: the policy's own with the command line's fields
    print(table([result]))
    if result["ig"]["mean"] is None:
        print("IG -: no map exchange added a cell on these maps (the policy never formed a cluster)")
    if args.out:
        atomic_write_json(args.out, public(result))
        print(f"wrote {args.out}")
    if args.png:
        from .results import write_run_picture

        write_run_picture(args.png, result, cfg.cell_size)
        print(f"wrote {args.png}")
    return 0


def cmd_realtime(args: argparse.Namespace) -> int:
    from dmarl_agent.goal_explorer import RULE_MODEL, goal_rule_of
    from dmarl_agent.policy import load_policy
    from dmarl_sim.realtime import RealtimeSettings

    from .realtime_eval import Pace, compare_realtime, trajectories_figure

    if args.out is not None:
        check_writable(args.out / "realtime.json", "--out")
    policies = [args.policy] + [p.strip() for p in args.others.split(",") if p.strip()]
    model = next((p for p in policies if not goal_rule_of(p)), RULE_MODEL)
    cfg = load_policy(model).cfg
    try:
        settings = RealtimeSettings(speed=args.speed, sense_range=args.sense_range,
                                    comm_range=args.comm_range if args.comm_range is not None else cfg.comm_range,
                                    target=args.target, horizon=args.horizon)
        pace = Pace(decision_rate=args.decision_rate, share_in_range=args.share_in_range)
        if not pace.decision_rate > 0:
            raise ValueError(f"--decision-rate must be > 0, got {args.decision_rate}")
    except ValueError as exc:
        raise CliError(str(exc)) from None
    map_path = args.map
    if map_path is None:
        import tempfile

        import numpy as np

        from dmarl_core.maps import write_map_yaml
        from dmarl_sim.slam_maps import slam_style_map

        folder = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="dmarl-realtime-"))
        folder.mkdir(parents=True, exist_ok=True)
        map_path = write_map_yaml(folder / f"slam_{args.map_seed}.yaml",
                                  slam_style_map(np.random.default_rng(args.map_seed)), 0.05)
        print(f"dmarl realtime: a generated SLAM-style map (seed {args.map_seed}): {map_path}", file=sys.stderr)
    result = compare_realtime(policies, map_path, args.agents, settings, pace, args.seed,
                              log=lambda line: print(line, file=sys.stderr))
    if args.out is not None:
        atomic_write_json(args.out / "realtime.json", result)
        trajectories_figure(args.out / "final.png", map_path, result)
    summary = {name: {k: run[k] for k in ("seconds_to_target", "success", "coverage", "distance_m", "shares",
                                           "real_time_factor")} for name, run in result["runs"].items()}
    print(json.dumps({"ratio_to_first": result["ratio_to_first"], "runs": summary}, indent=2))
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from dmarl_train.named_policies import make_policy, native_config

    from .compare import compare, report

    if args.out is not None:
        check_writable(args.out, "--out")
    overrides = {**EVAL_SETS[args.family][0], **world_overrides(args)}
    world = native_config(args.policy).replace(**overrides)
    policy, cfg = make_policy(args.policy, args.seed, "random", world)
    reference, _ = make_policy(args.reference, args.seed, "random", cfg)
    cfg = cfg.replace(horizon=args.horizon)
    result = compare(policy, reference, cfg, eval_set_maps(args.family, args.maps, cfg), seed=args.seed)
    result["policy"]["policy"], result["reference"]["policy"] = args.policy, args.reference
    result["family"], result["world"] = args.family, cfg.to_dict()
    print(report(result))
    if args.out:
        atomic_write_json(args.out, result)
        print(f"wrote {args.out}")
    return 0


def cmd_baselines(args: argparse.Namespace) -> int:
    from .results import baseline_report

    baseline_report(args.out, args.maps)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import bench_env

    if args.what == "env":
        result = bench_env(num_worlds=args.worlds, seconds=args.seconds)
    elif args.what == "ros":
        from .bench_ros import bench_ros

        result = bench_ros(seconds=args.seconds)
    elif args.what == "launch":
        from .bench import bench_launch

        result = bench_launch(args.policy, steps=args.steps, hosts=args.hosts)
    elif args.what == "map":
        from .bench import bench_map

        result = bench_map(args.side, args.resolution, args.cell_size)
    elif args.what == "goal":
        from .bench import bench_goal

        result = bench_goal(args.side, args.decisions)
    elif args.what == "flood":
        from .bench import bench_flood

        result = bench_flood(args.policy, test_map=args.test_map)
    elif args.what == "train" and args.workers:
        from .bench import bench_workers

        try:
            counts = [int(n) for n in args.workers.split(",")]
        except ValueError:
            raise CliError(f"--workers must be comma-separated whole numbers, got {args.workers!r}") from None
        if any(n < 1 for n in counts):
            raise CliError(f"--workers: every count must be >= 1, got {counts}")
        result = bench_workers(counts, iterations=args.iterations)
    elif args.what == "train":
        from .bench import bench_frontier, bench_train

        result = bench_train(iterations=args.iterations)
        result["frontier_candidates"] = bench_frontier()
    else:  # pragma: no cover - argparse restricts choices
        raise CliError(f"unknown benchmark {args.what!r}")
    if args.out:
        atomic_write_json(args.out, result)
    print(json.dumps(result, indent=2))
    return 0


def cmd_maps(args: argparse.Namespace) -> int:
    from dmarl_core import seeds
    from dmarl_core.maps import generate_map, write_map_yaml

    if args.what == "make-testset":
        out = make_testset(args.out, EnvConfig())
        print(f"wrote {out}")
    else:
        cfg = EnvConfig(grid_size=args.size, obstacle_density=args.density, map_family=args.family)
        grid = generate_map(seeds.generated_map_rng(args.seed), cfg.grid_size, cfg.obstacle_density, cfg.map_family)
        print(f"wrote {write_map_yaml(args.out, grid, cfg.cell_size)}")
    return 0


def trainer_for(tc: TrainConfig):
    """The trainer of the config's action space (each imports the shared HAPPO parts, never the other)."""
    if tc.policy.action_space == "frontier":
        from dmarl_train.train_frontier import train_frontier

        return train_frontier
    from dmarl_train.train_primitive import train_primitive

    return train_primitive


def as_flags(names: Iterable[str]) -> str:
    """'--seed, --out, ...' for the field names ('seed', 'out', ...)."""
    return ", ".join("--" + n.replace("_", "-") for n in names)


RECIPE_MAY_CHANGE = ("seed", "out", "resume", "overwrite", "workers", "ray_address", "log_tensorboard", "eval_at_end")
# The world a recipe may be trained for (generated maps): its team, map size, radio, obstacles and starts. The
# sensor and cell size stay the recipe's (a frontier model's features assume them), as do rewards and horizon.
RECIPE_WORLD = ("comm_range", "num_agents", "grid_size", "obstacle_density", "map_family", "start_placement",
                "team_sizes", "grid_sizes")


def recipe_config(args: argparse.Namespace) -> TrainConfig:
    """The recipe's TrainConfig with the run settings and the world's fields given beside --recipe (any other
    flag is refused: a recipe fixes what is learned; edit a copy of it instead). The world's flags replace the
    recipe's world: `--num-agents` and `--grid-size` set its validation and end-of-run maps, `--team-sizes` and
    `--grid-sizes` what the iterations draw (the recipe's, unless given)."""
    from dmarl_core.config import config_leaves
    from dmarl_train.recipe import find_recipe, load_recipe

    from .config_args import flag_name

    flags = {flag_name(TrainConfig, path): path for path, *_ in config_leaves(TrainConfig)}
    given = {token.split("=")[0] for token in args.argv if token.startswith("--")} - {"--recipe"}
    given = {"--" + f[5:] if f.startswith("--no-") and "--" + f[5:] in flags else f for f in given}
    flags["--case"] = ("env", "reward_case")
    may = RECIPE_MAY_CHANGE + RECIPE_WORLD
    refused = sorted(f for f in given if f in flags and flags[f][-1] not in may)
    if refused:
        raise CliError(f"--recipe {args.recipe} fixes {', '.join(refused)}: beside a recipe only "
                       f"{as_flags(may)} may be given "
                       "(or train from a copy of the recipe file)")
    flat = config_from_args(TrainConfig, args)
    changes = {path[-1]: getattr(getattr(flat, path[0]), path[-1]) for f, path in flags.items() if f in given}
    tc = load_recipe(args.recipe)
    if "--out" not in given:
        name = find_recipe(args.recipe).stem
        changes["out"] = f"out/models/{name}" + (f"_seed{changes['seed']}" if changes.get("seed") else "")
    return tc.updated(**changes)


def cmd_train(args: argparse.Namespace) -> int:
    from dmarl_agent.policy import load_policy

    tc = recipe_config(args) if args.recipe else config_from_args(TrainConfig, args)
    tc.validate()
    check_writable(Path(tc.run.out) / "config.json", "--out")  # named now, not after the training run
    if not tc.run.command:
        tc.run.command = "dmarl " + " ".join(args.argv)
    out = trainer_for(tc)(tc)
    print(f"wrote {out}")
    stale = out / "eval.json"
    if stale.exists():  # it measured the weights this run replaced (a --resume): kept, but not beside them
        stale.replace(out / "eval.previous.json")
        print(f"moved {stale} to eval.previous.json: it measured the weights before this run")
    if tc.run.eval_at_end:
        from dmarl_sim.testmaps import world_maps

        policy = load_policy(out)
        what, cases = world_maps(policy.cfg)  # a team size or world of its own: maps drawn for it
        print(f"evaluating on {what}")
        result = evaluate(policy, policy.cfg.replace(horizon=EVAL_HORIZON), cases)
        result["maps_are"] = what
        print(table([result]))
        atomic_write_json(out / "eval.json", public(result))
        print(f"wrote {out / 'eval.json'}")
    return 0


REALTIME_FLAGS = ("speed_up", "speed", "sense_range", "horizon_s", "target", "map_latency")


def cmd_launch(args: argparse.Namespace) -> int:
    from dmarl_agent.model_folder import CheckpointError
    from dmarl_bringup.hosts import HostsError
    from dmarl_bringup.launch import LaunchError, LaunchRequest, launch

    if args.realtime:
        return cmd_launch_realtime(args)
    given = [name for name in REALTIME_FLAGS if getattr(args, name) is not None] + [
        name for name in ("kill", "rejoin", "share_in_range") if getattr(args, name)]
    if given:
        raise CliError(f"{as_flags(given)}: only with --realtime")
    try:
        metrics = launch(LaunchRequest(args.policy, args.out, agents=args.agents,
                                       test_map=args.test_map if args.test_map is not None else 0,
                                       map_file=args.map, map_seed=args.map_seed, record=args.record,
                                       domain=args.domain, horizon=args.horizon, seed=args.seed,
                                       drop_rate=args.drop_rate, hosts=args.hosts, comm_range=args.comm_range,
                                       detection_range=args.detection_range, family=args.family))
    except (LaunchError, CheckpointError, HostsError) as exc:
        print(f"dmarl launch: error: {exc}", file=sys.stderr)
        return ExitCode.FAILED
    m = metrics["per_map"][0]
    print(f"{m['map']}: n_steps {m['n_steps']} success {m['success']} coverage {m['coverage']:.3f} "
          f"jaccard {m['jaccard']:.2f} IG {m['ig']} collisions {m['collisions']}")
    d = metrics["deployed"]
    print(f"deployed: {d['steps_per_s']:.1f} steps/s, missing actions {len(d['missing_actions'])}, "
          f"died {metrics['launch']['died'] or 'none'}, exchanges {metrics['exchanges']}")
    if args.record:
        print(f"wrote {args.record} ({metrics['launch']['recorded_messages']} messages)")
    print(f"wrote {args.out}/metrics.json, final.png, agent_*.json, *.log")
    if metrics["disturbed"]:  # finished, but not the clean run it would be alone (metrics.json: "disturbed")
        print(f"dmarl launch: the run finished but was disturbed: {json.dumps(metrics['disturbed'])}",
              file=sys.stderr)
        return ExitCode.DISTURBED
    return ExitCode.OK


def cmd_launch_realtime(args: argparse.Namespace) -> int:
    from dmarl_agent.model_folder import CheckpointError
    from dmarl_bringup.realtime_launch import Fault, LaunchError, RealtimeRequest, launch_realtime

    if args.hosts:
        raise CliError("--realtime runs on this machine; --hosts is for the lockstep simulator")
    if args.test_map is not None or args.horizon != EVAL_HORIZON or args.family is not None:
        raise CliError("--realtime takes --map or --map-seed (not --test-map or --family) and --horizon-s (not "
                       "--horizon)")
    given = {name: getattr(args, name) for name in (*REALTIME_FLAGS, "comm_range") if getattr(args, name) is not None}
    if args.detection_range is not None:
        raise CliError("--realtime: the robots' lidar range is --sense-range (the cells' detection range is the "
                       "model's)")
    try:
        faults = tuple(Fault.parse("kill", f) for f in args.kill) + tuple(Fault.parse("rejoin", f) for f in args.rejoin)
        request = RealtimeRequest(
            str(args.policy), args.out, agents=args.agents or 3, map_file=args.map,
            map_seed=args.map_seed if args.map_seed is not None else 1, seed=args.seed, record=args.record,
            domain=args.domain, drop_rate=args.drop_rate, faults=faults, share_in_range=args.share_in_range,
            **{("horizon" if k == "horizon_s" else k): v for k, v in given.items()})
        metrics = launch_realtime(request)
    except (LaunchError, CheckpointError) as exc:
        print(f"dmarl launch: error: {exc}", file=sys.stderr)
        return ExitCode.FAILED
    m = metrics
    print(f"{Path(m['map']).stem}: {m['seconds_to_target']:.1f} simulated s to {m['settings']['target']:.0%} "
          f"({'reached' if m['success'] else 'not reached'}: {m['end']}), coverage {m['coverage']:.3f}, "
          f"{sum(m['distance_m']):.0f} m driven, goals {m['goals']}, exchanges {m['exchanges']}, "
          f"{m['real_time_factor']} x real time")
    if m["launch"]["faults"]:
        print(f"faults: {json.dumps(m['launch']['faults'])}")
    if args.record:
        print(f"wrote {args.record} ({m['launch']['recorded_messages']} messages)")
    print(f"wrote {args.out}/metrics.json, final.png, agent_*.json, *.log")
    if m["disturbed"]:
        print(f"dmarl launch: the run finished but was disturbed: {json.dumps(m['disturbed'])}", file=sys.stderr)
        return ExitCode.DISTURBED
    return ExitCode.OK


def cmd_params_file(args: argparse.Namespace) -> int:
    from dmarl_agent.model_folder import read_config, resolve_model
    from dmarl_bringup.team import PARAMS_FILE, SHIPPED_HEADER, RunSettings, run_parameters, shipped_parameters

    if args.policy is None:
        params, name = shipped_parameters(), "team"
        header = SHIPPED_HEADER
    else:
        folder = resolve_model(args.policy)
        meta, name = read_config(folder), folder.name
        world = EnvConfig.from_dict(meta["env"]).replace(horizon=args.horizon)
        params = run_parameters(world, {"test_map": 0}, RunSettings(sim_out=f"dmarl_run/{name}/metrics.json"))
        header = f"# `dmarl params-file --policy {args.policy}`: the world of {name} for launch/team.launch.py\n"
    out = args.out or Path("out/params") / f"{name}.params.yaml"
    atomic_write(out, params.as_yaml(header).encode())
    policy = f" policy:={args.policy}" if args.policy else ""
    print(f"wrote {out}\nros2 launch dmarl_bringup team.launch.py{policy} params_file:={out.resolve()}"
          + ("" if args.policy else f"\n(the shipped file is {PARAMS_FILE})"))
    return 0


def cmd_recording(args: argparse.Namespace) -> int:
    from dmarl_bringup.record import finish_partial

    if not args.partial.is_file():
        raise CliError(f"{args.partial}: no such recording")
    path, count = finish_partial(args.partial, args.out)
    print(f"wrote {path} ({count} messages)")
    return 0


def cmd_results(args: argparse.Namespace) -> int:
    from .results import frontier_report, make_results

    pool = _worker_pool(args)
    try:
        if not args.frontier_only:
            print(f"wrote {make_results(args.models, args.docs, pool=pool)}")
        if not args.main_only:
            print(f"wrote {frontier_report(args.models, args.docs, pool=pool)} (frontier section)")
    finally:
        pool.close()
    return 0


def cmd_reliability(args: argparse.Namespace) -> int:
    from .reliability import make_reliability

    try:
        rates = [float(r) for r in args.rates.split(",")]
    except ValueError:
        raise CliError(f"--rates must be comma-separated numbers, got {args.rates!r}") from None
    bad = [r for r in rates if not 0 <= r < 1]
    if bad:
        raise CliError(f"--rates must be in [0, 1), got {bad}")
    print(f"wrote {make_reliability(args.policy, rates, args.maps)}")
    return 0


def cmd_reward_check(args: argparse.Namespace) -> int:
    from .reward_check import reward_check

    try:
        sizes = tuple(int(n) for n in args.team_sizes.split(","))
    except ValueError:
        raise CliError(f"--team-sizes must be comma-separated whole numbers, got {args.team_sizes!r}") from None
    if any(n < 1 for n in sizes):
        raise CliError(f"--team-sizes must be >= 1, got {sizes}")
    if args.out:
        check_writable(args.out, "--out")  # named now, not after the runs
    result = reward_check(sizes, args.worlds, args.horizon)
    if args.out:
        atomic_write_json(args.out, result)
    return 0


def cmd_ray(args: argparse.Namespace) -> int:
    from dmarl_train.ray_node import main as ray_main

    return ray_main(args.ray_args)


COMMANDS = {
    "reliability": cmd_reliability, "results": cmd_results, "launch": cmd_launch, "train": cmd_train,
    "params-file": cmd_params_file, "recording": cmd_recording,
    "eval": cmd_eval, "compare": cmd_compare, "realtime": cmd_realtime, "baselines": cmd_baselines,
    "bench": cmd_bench, "maps": cmd_maps,
    "reward-check": cmd_reward_check, "ray": cmd_ray,
}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # as given (dmarl train records it)
    try:
        return COMMANDS[args.command](args)
    except (CliError, ConfigError, MapFileError, ValueError, OSError) as exc:
        print(f"dmarl {args.command}: error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        print(f"dmarl {args.command}: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
