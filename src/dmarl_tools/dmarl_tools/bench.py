"""Benchmarks that print figures. Ratios are measured against a baseline in the same run."""

from __future__ import annotations

import os
import platform
import time
from typing import Any

import numpy as np

from dmarl_core.actions import COMM
from dmarl_core.config import EnvConfig
from dmarl_sim.batch_env import BatchEnv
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


def bench_train(iterations: int = 3, num_worlds: int = 16, horizon: int = 200) -> dict[str, Any]:
    """Agent-samples/s of the rollout (env + features + actors) and of the HAPPO update (actors + critic,
    all epochs), measured over a few real training iterations in one process."""
    import tempfile

    from dmarl_train.train_config import RunConfig, TrainConfig
    from dmarl_train.train_primitive import train_primitive

    with tempfile.TemporaryDirectory() as tmp:
        tc = TrainConfig(env=EnvConfig(horizon=horizon),
                         run=RunConfig(total_steps=iterations * num_worlds * horizon, num_worlds=num_worlds, out=tmp,
                                       eval_interval=10**6, checkpoint_interval=10**6, log_tensorboard=False))
        start = time.perf_counter()
        train_primitive(tc, log=lambda *_: None)
        wall = time.perf_counter() - start
        import csv

        rows = list(csv.DictReader(open(f"{tmp}/logs/metrics.csv")))
    roll = [float(r["charts/rollout_samples_per_s"]) for r in rows]
    upd = [float(r["charts/update_samples_per_s"]) for r in rows]
    return {
        "rollout_samples_per_s": round(float(np.median(roll))),
        "update_samples_per_s": round(float(np.median(upd))),
        "env_steps_per_s_end_to_end": round(iterations * num_worlds * horizon / wall),
        "iterations": iterations, "num_worlds": num_worlds, "horizon": horizon,
        "note": "agent-samples: one agent's observation-action pair; update counts every epoch's pass",
        "torch_threads": __import__("torch").get_num_threads(),
    }


def bench_workers(workers: list[int], iterations: int = 2, num_agents: int = 4, shard_worlds: int = 8
                  ) -> dict[str, Any]:
    """Agent-samples/s of the ES scoring of the shipped frontier recipe (8 members x 8 maps of 50 x 50, horizon
    400) on N Ray workers for each N of `workers`, one local cluster for all (loopback, as many CPUs as the
    largest N), and in this process (N = 0); the ratio of each N to the first; the bytes a training iteration sends
    to the workers and gets back, for an ES iteration and for a frontier HAPPO rollout. Each pool scores one
    iteration first (its workers load torch and the compiled kernels), then `iterations` timed ones."""
    import torch

    from dmarl_agent.frontier import FrontierActor
    from dmarl_train.es import es_fitness
    from dmarl_train.frontier_rollout import collect_shards
    from dmarl_train.run import training_maps
    from dmarl_train.train_config import EsConfig, FrontierConfig, HappoConfig, PolicyConfig, RunConfig, TrainConfig
    from dmarl_train.workers import LocalPool, RayPool, ray_init

    cfg = EnvConfig(num_agents=num_agents, horizon=400)
    tc = TrainConfig(env=cfg,
                     policy=PolicyConfig(action_space='frontier', hidden=64),
                     frontier=FrontierConfig(frontier_learner='es'),
                     es=EsConfig(pairs=4),
                     run=RunConfig(num_worlds=8, shard_worlds=shard_worlds),
                     happo=HappoConfig(gamma=0.95))
    actor = FrontierActor(tc.policy.hidden)
    torch.manual_seed(0)
    population = actor.preference.detach() + 0.5 * torch.randn(2 * tc.es.pairs, actor.preference.numel())
    cases = training_maps(0, 0, cfg, tc.run.num_worlds)

    def score(pool) -> tuple[float, dict]:
        """Agent-samples/s of `iterations` ES iterations on the pool, and the bytes of one."""
        es_fitness(pool, tc, cfg, actor, population, cases, torch.Generator().manual_seed(0))  # warm-up
        before = (pool.bytes_out, pool.bytes_in)
        start, samples = time.perf_counter(), 0.0
        for i in range(iterations):
            _, steps = es_fitness(pool, tc, cfg, actor, population, cases, torch.Generator().manual_seed(i))
            samples += float(steps.sum()) * len(cases) * num_agents
        rate = samples / (time.perf_counter() - start)
        per_iteration = {"out": pool.bytes_out - before[0], "in": pool.bytes_in - before[1]}
        return rate, {k: v // iterations for k, v in per_iteration.items()}

    ray = ray_init(num_cpus=max(workers))
    rates, traffic = {}, {}
    try:
        rates[0], _ = score(LocalPool())
        for n in workers:
            pool = RayPool(n, log=lambda *_: None)
            try:
                rates[n], traffic[n] = score(pool)
                if n == workers[-1]:
                    before = (pool.bytes_out, pool.bytes_in)
                    collect_shards(pool, tc, cfg, actor, cases, torch.Generator().manual_seed(0), teacher=False)
                    happo = {"out": pool.bytes_out - before[0], "in": pool.bytes_in - before[1]}
            finally:
                pool.close()
    finally:
        ray.shutdown()
    first = workers[0]
    return {
        "agent_samples_per_s": {f"workers_{n}": round(rates[n]) for n in workers},
        "agent_samples_per_s_in_process": round(rates[0]),
        "ratio_to_first": {f"workers_{n}": round(rates[n] / rates[first], 2) for n in workers},
        "bytes_per_es_iteration": {"to_workers": traffic[workers[-1]]["out"],
                                   "from_workers": traffic[workers[-1]]["in"]},
        "bytes_per_happo_rollout": {"to_workers": happo["out"], "from_workers": happo["in"]},
        "setting": f"ES scoring, {2 * tc.es.pairs} members x {tc.run.num_worlds} maps, {num_agents} agents, 50 x 50, "
                   f"horizon 400, shards of {shard_worlds} worlds",
        "timed_iterations": iterations, "cpus": os.cpu_count(),
    }


def bench_frontier(num_worlds: int = 16, num_agents: int = 4, warmup_steps: int = 40, seconds: float = 2.0
                   ) -> dict[str, Any]:
    """Candidate computation of the frontier policy (BFS wavefront, tiles, features) for B x N agents: one call over
    the (B*N, H, W) stack against one call per agent, and the baselines' per-agent scipy BFS alone, on the maps
    of a MinPos-driven run after `warmup_steps` steps. Figures are agent-rows per second."""
    from dmarl_agent.frontier import FrontierMemory, candidates
    from dmarl_sim.baselines import GridGraph
    from dmarl_train.teacher import Teacher, TeacherPolicy

    cfg = EnvConfig(num_agents=num_agents)
    env = BatchEnv(cfg, num_worlds, autoreset=False)
    obs = env.reset(seed=0)
    teacher = TeacherPolicy(Teacher(), cfg)
    teacher.reset(env)
    for _ in range(warmup_steps):
        obs, *_ = env.step(teacher.act(obs))
    M = num_worlds * num_agents
    maps = obs.maps.reshape(M, 3, env.height, env.width).copy()
    pos = obs.position.reshape(M, 2).copy()
    comm = obs.action_mask.reshape(M, -1)[:, COMM].astype(bool)
    mem = FrontierMemory(M, env.height, env.width)
    ones = [FrontierMemory(1, env.height, env.width) for _ in range(M)]
    graph = GridGraph(env.height, env.width)

    def stacked() -> None:
        candidates(maps[:, 1], maps[:, 2], pos, mem, comm, cfg.comm_cells)

    def one_by_one() -> None:
        for m in range(M):
            candidates(maps[m:m + 1, 1], maps[m:m + 1, 2], pos[m:m + 1], ones[m], comm[m:m + 1], cfg.comm_cells)

    def scipy_bfs() -> None:
        for m in range(M):
            graph.distances(maps[m, 1], np.array([pos[m, 0] * env.width + pos[m, 1]]))

    rates = {}
    for name, fn in (("stacked", stacked), ("one_by_one", one_by_one), ("scipy_bfs_only", scipy_bfs)):
        n, dt = _timed(fn, seconds)
        rates[name] = n * M / dt
    return {
        "candidate_rows_per_s_stacked": round(rates["stacked"]),
        "candidate_rows_per_s_one_by_one": round(rates["one_by_one"]),
        "bfs_rows_per_s_scipy_per_agent": round(rates["scipy_bfs_only"]),
        "stacked_over_one_by_one": round(rates["stacked"] / rates["one_by_one"], 2),
        "rows": M, "grid": env.height, "after_steps": warmup_steps,
    }


def bench_launch(policy, steps: int = 300, hosts: bool = False) -> dict[str, Any]:
    """Steps/s of the deployed system (simulator + one rclpy process per agent, loopback) as a user runs it, of
    the same deployment recorded (`--record`: one more reader on every topic), and of the in-process env with the
    same actors on the same map; bytes on the wire per step from the recording. `hosts`: the same run on one
    network host per robot as well (`dmarl launch --hosts`), on the bare bridge and over the WireGuard overlay
    (what `--hosts` runs), and over the overlay again with an outsider on the bridge (`dmarl_tools.outsider`),
    with what each bridge carried and what the radio rules cost."""
    import tempfile
    from pathlib import Path

    from dmarl_agent.policy import load_policy
    from dmarl_bringup.launch import LaunchRequest, launch
    from dmarl_sim.evaluation import evaluate
    from dmarl_sim.testmaps import load_testset

    with tempfile.TemporaryDirectory() as tmp:
        plain = launch(LaunchRequest(Path(policy), Path(tmp) / "plain", horizon=steps, progress=False))
        across = _bench_hosts(policy, steps, Path(tmp), plain) if hosts else {}
        rec = Path(tmp) / "bag"
        metrics = launch(LaunchRequest(Path(policy), Path(tmp) / "out", horizon=steps, record=rec, progress=False))
        from mcap.reader import make_reader

        total, n_msgs = 0, 0
        from dmarl_bringup.record import bag_file

        with open(bag_file(rec), "rb") as fh:
            for _schema, channel, message in make_reader(fh).iter_messages():
                if channel.topic not in ("/map", "/rosout"):
                    total += len(message.data)
                    n_msgs += 1
    n = metrics["per_map"][0]["n_steps"]
    import torch

    torch.set_num_threads(1)  # as each agent node does; small batches gain nothing from more threads
    policy_obj = load_policy(policy)
    start = time.perf_counter()
    evaluate(policy_obj, policy_obj.cfg.replace(horizon=steps), load_testset(limit=1))
    inproc = n / (time.perf_counter() - start)
    return {
        **across,
        "deployed_steps_per_s": round(plain["deployed"]["steps_per_s"], 1),
        "deployed_recorded_steps_per_s": round(metrics["deployed"]["steps_per_s"], 1),
        "inprocess_steps_per_s": round(inproc, 1),
        "bytes_per_step": round(total / max(n, 1)),
        "messages_per_step": round(n_msgs / max(n, 1), 1),
        "steps": n,
        "agents": len(metrics["global_maps"]),
        "note": "deployed: without recording; bytes and messages: payload of every topic but /map (CDR), from the "
        "MCAP recording of the recorded run" + ("; hosts_wire_bytes: Ethernet frames into the bridge (RTPS headers, "
                                                "acknowledgements, discovery and, over the overlay, WireGuard's "
                                                "own included)" if hosts else ""),
    }


def _bench_hosts(policy, steps: int, tmp, loopback: dict, repeats: int = 3) -> dict[str, Any]:
    """The `--hosts` part of `bench_launch`: the bare bridge, the overlay and the overlay with an outsider
    `repeats` times each, alternated (medians; `sent` and `dropped_by_source` of the first outsider run), then a
    run sampled for each peer's busiest second and one with a compromised robot."""
    import json
    import statistics
    import subprocess
    import sys
    import threading
    from pathlib import Path

    from dmarl_bringup.launch import LaunchRequest, launch
    from dmarl_msgs_py import ros
    from dmarl_tools import outsider

    def hosted(name: str, overlay: bool, attack: str = "", sample: bool = False) -> tuple[dict, dict]:
        """One run on hosts; `attack`: "outsider" (a host without a key on the bridge) or "compromised" (robot
        1's host, its key and DDS profile, flooding 10^7-cell maps); `sample`: each peer's busiest second."""
        out, seen = tmp / name, {}

        def run_beside() -> None:
            while not (out / "hosts.json").exists():
                time.sleep(0.05)
            net = json.loads((out / "hosts.json").read_text())
            if attack == "outsider":
                addresses = [h["address"] for h in net["hosts"].values()]
                with outsider.plugged_in(net["switch"], net["bridge"], 0, addresses, [net["hosts"]["a0"]["address"]],
                                         num_agents=len(addresses) - 1) as done:
                    while not (out / "metrics.json").exists():
                        time.sleep(0.1)
                seen.update(done)
            elif attack == "compromised":
                sim_log, done = out / "hosts" / "sim" / "sim.log", out / "metrics.json"
                while not (sim_log.is_file() and "running" in sim_log.read_text()) and not done.exists():
                    time.sleep(0.05)
                profile = out / "hosts" / "a1" / "fastdds.xml"  # the robot's own: DDS on its overlay address
                env = {**ros.hosts_environment(0), "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)}  # domain 0 on hosts
                flood = subprocess.Popen(["ip", "netns", "exec", net["hosts"]["a1"]["netns"], "nice", "-n", "19",
                                          sys.executable, "-m", "dmarl_tools.flood", "huge", "600", "4", "0"],
                                         stdout=subprocess.DEVNULL, env=env)
                while not done.exists():
                    time.sleep(0.1)
                flood.kill()
                flood.wait()
            elif sample:
                seen.update(_busiest_second_by_peer(net, out))

        thread = threading.Thread(target=run_beside) if attack or sample else None
        if thread is not None:
            thread.start()
        try:
            metrics = launch(LaunchRequest(Path(policy), out, horizon=steps, progress=False, hosts=True,
                                           overlay=overlay))
        finally:
            if thread is not None:
                thread.join(timeout=120)
        return metrics, seen

    # alternated, and the median of each: one run's steps/s on a shared 2-core machine varies by up to 1.5 x
    bares, overs, attacks = [], [], []
    for r in range(repeats):
        bares.append(hosted(f"bare{r}", overlay=False)[0])
        overs.append(hosted(f"overlay{r}", overlay=True)[0])
        attacks.append(hosted(f"outsider{r}", overlay=True, attack="outsider"))
    over = overs[0]
    attacked, sent = attacks[0]
    _, busiest = hosted("overlay_sampled", overlay=True, sample=True)
    compromised, _ = hosted("compromised", overlay=True, attack="compromised")

    def wire(m: dict) -> dict:
        h, n = m["hosts"], m["per_map"][0]["n_steps"]
        ports = [p for role, p in h["ports"].items() if role in h["hosts"]]  # the run's own hosts' ports
        return {"steps_per_s": round(m["deployed"]["steps_per_s"], 1),
                "wire_bytes_per_step": round(sum(p["rx_bytes"] for p in ports) / max(n, 1)),
                "packets_per_step": round(sum(p["rx_packets"] for p in ports) / max(n, 1), 1)}

    def median_of(runs: list[dict]) -> dict:
        each = [wire(m) for m in runs]
        return {**{k: statistics.median(w[k] for w in each) for k in each[0]},
                "steps_per_s_each": [w["steps_per_s"] for w in each]}

    b, o, a = median_of(bares), median_of(overs), median_of([m for m, _sent in attacks])
    h = over["hosts"]
    return {"hosts_steps_per_s": o["steps_per_s"], "hosts_wire_bytes_per_step": o["wire_bytes_per_step"],
            "hosts_packets_per_step": o["packets_per_step"], "overlay": o,
            "bare_bridge": b,
            "overlay_steps_per_s_ratio": round(o["steps_per_s"] / b["steps_per_s"], 2),
            "overlay_bytes_per_step_ratio": round(o["wire_bytes_per_step"] / b["wire_bytes_per_step"], 2),
            "hosts_same_run": all(m["trajectories_yx"] == loopback["trajectories_yx"] for m in bares + overs),
            "outsider": {**a, "steps_per_s_ratio": round(a["steps_per_s"] / o["steps_per_s"], 2),
                         "same_run_step_for_step": all(m["trajectories_yx"] == over["trajectories_yx"]
                                                       and m["per_map"] == over["per_map"] for m, _sent in attacks),
                         "sent": sent, "dropped_by_source": attacked["hosts"]["dropped"]["outsiders"],
                         "disturbed": [m["disturbed"] for m, _sent in attacks]},
            "compromised_robot": {**wire(compromised), "n_steps": compromised["per_map"][0]["n_steps"],
                                  "alone_n_steps": over["per_map"][0]["n_steps"],
                                  "success": compromised["per_map"][0]["success"],
                                  "disturbed": compromised["disturbed"]},
            "peer_busiest_second_bytes": busiest,
            "peer_rate_limits": overlay_limits(over),
            "radio_link_changes": over["deployed"]["radio"]["link_changes"],
            "radio_apply_ms_mean": h["radio_apply_ms"]["mean"], "radio_apply_ms_max": h["radio_apply_ms"]["max"],
            "radio_wait_ms_per_step": over["deployed"]["radio"]["wait_ms_per_step"],
            "radio_dropped_packets": sum(h["radio_dropped_packets"].values()),
            "machine_interface_bytes_during_hosts_run": (h["machine_interfaces"]["rx_bytes"]
                                                         + h["machine_interfaces"]["loopback_rx_bytes"]),
            "machine_udp_datagrams_during_hosts_run": (h["machine_interfaces"]["udp_in"]
                                                       + h["machine_interfaces"]["udp_out"])}


def _busiest_second_by_peer(net: dict, out) -> dict[str, int]:
    """{"robot": bytes, "sim": bytes}: the most WireGuard bytes any host received from one robot (one simulator)
    in one second of the run, from `wg show all transfer` every 0.2 s (what `overlay.peer_rates` is sized from)."""
    import subprocess

    from dmarl_bringup.overlay import role_kind
    from dmarl_msgs_py import ros

    keys = {h["public_key"]: role for role, h in net["overlay"]["hosts"].items()}
    series: dict[tuple[str, str], list[tuple[float, int]]] = {}
    while not (out / "metrics.json").exists():
        now = time.monotonic()
        shown = subprocess.run(["wg", "show", "all", "transfer"], capture_output=True, text=True,
                               env=ros.loopback_environment()).stdout
        for line in shown.splitlines():
            iface, key, rx, _tx = line.split("\t")
            if key in keys:
                series.setdefault((iface, keys[key]), []).append((now, int(rx)))
        time.sleep(0.2)
    busiest = {"robot": 0, "sim": 0}
    for (_iface, sender), points in series.items():
        first = 0
        for last in range(len(points)):
            while points[last][0] - points[first][0] > 1.0:
                first += 1
            kind = role_kind(sender)
            busiest[kind] = max(busiest[kind], points[last][1] - points[first][1])
    return busiest


def overlay_limits(metrics: dict) -> dict[str, int]:
    """The per-peer rate limits of a run on hosts of this world (`overlay.peer_rates`), by kind of sender."""
    from dmarl_bringup import overlay

    cells = int(np.asarray(metrics["truth"]).size)  # the run's grid
    return {overlay.role_kind(role): rate for role, rate in overlay.peer_rates(["a0", "sim"], cells).items()}


FLOODS = {  # name -> (kind, rounds per second; 0: as fast as the outsider's rclpy publishes)
    "malformed_full_rate": ("malformed", 0.0),
    "malformed_50_rounds_per_s": ("malformed", 50.0),
    "huge_full_rate": ("huge", 0.0),
}


def bench_flood(policy, test_map: int = 0, flood_seconds: float = 120.0) -> dict[str, Any]:
    """The deployed run alone, then the same run while an outsider floods its topics (`dmarl_tools.flood`:
    malformed messages on every topic an agent reads, at full rate and at 50 rounds a second; 10^7-cell grids on
    every /agent_k/global_map at full rate), all in one run. Per flood: steps/s and its ratio to the run alone,
    the agents' peak memory and its ratio, and whether the run is the run alone step for step (per-map record and
    trajectories)."""
    import json
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from dmarl_bringup.launch import LaunchError, LaunchRequest, launch
    from dmarl_msgs_py import ros

    def run(out: Path, domain: int | None = None) -> dict:
        try:
            metrics, failed = launch(LaunchRequest(Path(policy), out, test_map=test_map, domain=domain,
                                                   progress=False)), ""
        except LaunchError as exc:  # a run that finished with agents that failed still has its files
            if not (out / "metrics.json").exists():
                raise
            metrics, failed = json.loads((out / "metrics.json").read_text()), str(exc)
        agents = [json.loads(p.read_text()) for p in sorted(out.glob("agent_*.json"))]
        return {"metrics": metrics, "failed": failed, "agent_rss_mib": max(a["max_rss_mib"] for a in agents),
                "agent_cpu_s": round(sum(a["cpu_s"] for a in agents), 1)}

    result: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        alone = run(Path(tmp) / "alone")
        base = alone["metrics"]
        result["alone"] = {"steps_per_s": round(base["deployed"]["steps_per_s"], 1),
                           "agent_rss_mib": alone["agent_rss_mib"], "agent_cpu_s": alone["agent_cpu_s"],
                           "steps": base["per_map"][0]["n_steps"], "wall_s": base["launch"]["wall_s"]}
        for name, (kind, rate) in FLOODS.items():
            claim = ros.claim_run_domain()
            try:
                flood = subprocess.Popen([sys.executable, "-m", "dmarl_tools.flood", kind, str(flood_seconds),
                                          str(len(base["global_maps"])), str(rate)], stdout=subprocess.PIPE,
                                         text=True, env=ros.loopback_environment(domain=claim.domain))
                assert flood.stdout is not None and flood.stdout.readline().strip() == "attacking"
                try:
                    flooded = run(Path(tmp) / name, claim.domain)
                finally:
                    flood.terminate()  # it reports how many messages it sent
                    sent = flood.communicate(timeout=30)[0].split()[-1]
            finally:
                claim.release()
            m = flooded["metrics"]
            same = (m["per_map"][0] == base["per_map"][0] and m["trajectories_yx"] == base["trajectories_yx"])
            rejected = sum(n for per_agent in m["disturbed"].get("agents_rejected", {}).values()
                           for n in per_agent.values())
            result[name] = {
                "flood_messages_per_s": round(int(sent) / m["launch"]["wall_s"]),
                "steps_per_s": round(m["deployed"]["steps_per_s"], 1),
                "steps_per_s_ratio": round(m["deployed"]["steps_per_s"] / base["deployed"]["steps_per_s"], 2),
                "agent_rss_mib": flooded["agent_rss_mib"],
                "agent_rss_ratio": round(flooded["agent_rss_mib"] / alone["agent_rss_mib"], 2),
                "agent_cpu_s": flooded["agent_cpu_s"],
                "same_run_step_for_step": same, "steps": m["per_map"][0]["n_steps"],
                "agents_rejected_messages": rejected, "wall_s": m["launch"]["wall_s"],
                "missing_actions": m["disturbed"].get("missing_actions", 0),
                "exchange_timeouts": m["disturbed"].get("exchange_timeouts", 0),
                "agents_failed": flooded["failed"],
            }
    result["note"] = ("targets (issue 22): steps_per_s_ratio >= 0.5, agent_rss_ratio <= 1.5, the same run step for "
                      "step; the flood publishes as fast as rclpy lets one process")
    return result


_LOAD_MAP = """import json, resource, sys, time
from dmarl_core.maps import read_map_yaml
start = time.perf_counter()
world = read_map_yaml(sys.argv[1], float(sys.argv[2])) if sys.argv[1] else None
seconds = time.perf_counter() - start
print(json.dumps({"seconds": seconds, "max_rss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "cells": None if world is None else list(world.grid.shape)}))
"""


def bench_map(side_px: int = 10_000, resolution: float = 0.05, cell_size: float = 0.5) -> dict[str, Any]:
    """Loading a SLAM-style map of side_px x side_px pixels (`dmarl_sim.slam_maps`) at `cell_size`: seconds and
    peak memory of a process that loads it, against a process that only imports the loader (the baseline, same
    run), and that memory per pixel of the image."""
    import json
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from dmarl_core.maps import write_map_yaml
    from dmarl_msgs_py.ros import loopback_environment
    from dmarl_sim.slam_maps import SlamStyle, slam_style_map

    with tempfile.TemporaryDirectory(prefix="dmarl-bench-map-") as tmp:
        start = time.perf_counter()
        pixels = slam_style_map(np.random.default_rng(0), SlamStyle(width_px=side_px, height_px=side_px,
                                                                    resolution=resolution))
        path = write_map_yaml(Path(tmp) / "site.yaml", pixels, resolution)
        made = time.perf_counter() - start
        del pixels
        runs = {}
        for name, args in (("import_only", ["", "0"]), ("load", [str(path), str(cell_size)])):
            done = subprocess.run([sys.executable, "-c", _LOAD_MAP, *args], capture_output=True, text=True,
                                  check=True, env=loopback_environment())
            runs[name] = json.loads(done.stdout)
    pixels_n = side_px * side_px
    extra = (runs["load"]["max_rss_kib"] - runs["import_only"]["max_rss_kib"]) * 1024
    return {"pixels": pixels_n, "resolution": resolution, "cell_size": cell_size, "cells": runs["load"]["cells"],
            "image_mb": round(pixels_n / 1e6, 1), "generate_and_write_s": round(made, 1),
            "load_s": round(runs["load"]["seconds"], 2),
            "load_peak_rss_mib": round(runs["load"]["max_rss_kib"] / 1024, 1),
            "import_only_peak_rss_mib": round(runs["import_only"]["max_rss_kib"] / 1024, 1),
            "bytes_per_pixel_over_import": round(extra / pixels_n, 2), "machine": platform.processor() or "?"}


def bench_goal(side_px: int = 600, decisions: int = 40, policy_name: str = "case5_mates") -> dict[str, Any]:
    """The goal interface's time per decision on one core: a SLAM-style map of side_px x side_px pixels at 0.05 m,
    half explored by one robot of the real-time world, given to the brain (resampling included) and decided on,
    `decisions` times as the robot drives on."""
    import torch

    from dmarl_agent.goal_explorer import GoalExplorer, MapImage
    from dmarl_agent.policy import FrontierPolicy, load_policy
    from dmarl_core.cells import FREE
    from dmarl_sim.realtime import RealtimeSettings, RealtimeWorld
    from dmarl_sim.slam_maps import SlamStyle, slam_style_map

    pinned = _pin_one_core()
    torch.set_num_threads(1)
    free = slam_style_map(np.random.default_rng(0), SlamStyle(width_px=side_px, height_px=side_px)) == FREE
    ys, xs = np.nonzero(free)
    k = int(np.argmin((ys - side_px / 2) ** 2 + (xs - side_px / 2) ** 2))
    world = RealtimeWorld(free, 0.05, (0.0, 0.0), 0.5, [((xs[k] + 0.5) * 0.05, (ys[k] + 0.5) * 0.05)],
                          RealtimeSettings())
    policy = load_policy(policy_name)
    if not isinstance(policy, FrontierPolicy):
        raise ValueError(f"{policy_name}: the goal interface needs a frontier model")
    brain = GoalExplorer(policy, 0, map_timeout=0, pose_timeout=0)
    map_s, decide_s = [], []
    for i in range(decisions + 5):  # the first five warm up (numba, torch)
        start = time.perf_counter()
        brain.set_map(MapImage(world.seen[0].copy(), 0.05, (0.0, 0.0)), world.t)
        mid = time.perf_counter()
        brain.set_pose(world.robots[0].x, world.robots[0].y, world.t)
        d = brain.decide(world.t)
        end = time.perf_counter()
        if i >= 5:
            map_s.append(mid - start)
            decide_s.append(end - mid)
        if d.goal is not None and (d.goal_changed or world.idle(0)):
            world.set_goal(0, *d.goal)
        for _ in range(10):
            world.tick()
    total = np.array(map_s) + np.array(decide_s)
    return {"map_pixels": side_px * side_px, "cells": list(brain.shape), "decisions": decisions,
            "resample_ms_mean": round(1000 * float(np.mean(map_s)), 1),
            "decide_ms_mean": round(1000 * float(np.mean(decide_s)), 1),
            "total_ms_mean": round(1000 * float(total.mean()), 1),
            "total_ms_p95": round(1000 * float(np.percentile(total, 95)), 1),
            "coverage_at_end": round(world.coverage(), 3), "cpu": pinned}
