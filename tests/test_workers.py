"""Rollout workers on Ray (`--workers N`): the same weights for any N, a worker killed mid-run replaced with the
same result, two raylets of one cluster on loopback with workers on both, and evaluation split across workers.
Every cluster a test starts is stopped by it (`LoopbackCluster` checks that none of its processes is left)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dmarl_train.ray_node import LoopbackCluster, cluster_processes

ROOT = Path(__file__).resolve().parents[1]
# Ray clusters of their own (processes, mostly CPU): `pytest -m "not ros"` skips them; scripts/test.sh runs them
# beside the pure cores
pytestmark = [pytest.mark.ros, pytest.mark.cluster]
ES_ITERATIONS = 4  # after one imitation iteration; each scores 2 x 2 members on 4 maps: 16 worlds, 4 shards
TINY_ES = ["--action-space", "frontier", "--frontier-learner", "es", "--team-sizes", "2", "--grid-size", "16",
           "--horizon", "30", "--imitation-iterations", "1", "--es-pairs", "2", "--num-worlds", "4",
           "--shard-worlds", "4", "--hidden", "16", "--epochs", "1", "--eval-interval", "100", "--eval-maps", "1",
           "--eval-horizon", "30", "--checkpoint-interval", "100", "--no-log-tensorboard", "--threads", "1",
           "--no-eval-at-end", "--seed", "3", "--total-steps", str(4 * 30 + ES_ITERATIONS * 16 * 30)]
TINY_PRIMITIVE = ["--grid-size", "16", "--horizon", "30", "--num-worlds", "4", "--shard-worlds", "2", "--hidden",
                  "16", "--epochs", "1", "--eval-interval", "100", "--eval-maps", "1", "--eval-horizon", "30",
                  "--no-log-tensorboard", "--threads", "1", "--no-eval-at-end", "--seed", "3", "--total-steps",
                  str(2 * 4 * 30)]


def weights(model: Path) -> dict[str, bytes]:
    meta = json.loads((model / "config.json").read_text())
    return {f.name: f.read_bytes() for f in sorted((model / meta["weights_dir"]).iterdir())}


@pytest.fixture(scope="module", autouse=True)
def empty_home(tmp_path_factory):
    """Every test here runs as on a fresh machine: HOME an empty folder (no ~/.ray/auth_token), and none is left."""
    home, before = tmp_path_factory.mktemp("home"), os.environ.get("HOME")
    os.environ["HOME"] = str(home)
    try:
        yield home
    finally:
        os.environ["HOME"] = before or ""
    assert not (home / ".ray").exists(), "a Ray token or state was written to HOME"


@pytest.fixture(scope="module")
def cluster():
    """Two raylets (one CPU each) of one cluster on 127.0.0.1."""
    with LoopbackCluster(nodes=2, cpus=1) as c:
        yield c


def test_the_cluster_token_is_its_own_and_private(cluster):
    token = Path(cluster.token_path)
    assert token.parent == Path(cluster.temp_dir) and len(token.read_text()) == 64
    assert token.stat().st_mode & 0o777 == 0o600
    assert os.environ["RAY_AUTH_TOKEN_PATH"] == str(token)  # what the drivers of this process join with


def train_in_one_process(*runs: list[str]) -> str:
    """`dmarl train` once per argument list, one after another in one fresh Python process; says whether Ray was
    imported."""
    code = (f"import sys\nfrom dmarl_tools.cli import main\nfor args in {[['train', *r] for r in runs]!r}:\n"
            "    assert main(args) == 0\nprint('ray imported' if 'ray' in sys.modules else 'no ray')")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def in_process(tmp_path_factory) -> dict[str, Path]:
    """The tiny ES and primitive runs without workers; such runs never import Ray."""
    out = tmp_path_factory.mktemp("in_process")
    assert train_in_one_process([*TINY_ES, "--out", str(out / "es")],
                                [*TINY_PRIMITIVE, "--out", str(out / "primitive")]) == "no ray"
    return {"es": out / "es", "primitive": out / "primitive"}


def test_the_same_weights_with_0_1_and_2_workers_and_workers_on_both_raylets(tmp_path, cluster, in_process):
    on_cluster = ["--ray-address", cluster.address]
    train_in_one_process([*TINY_ES, "--workers", "1", *on_cluster, "--out", str(tmp_path / "one")],
                         [*TINY_ES, "--workers", "2", *on_cluster, "--out", str(tmp_path / "two")],
                         [*TINY_PRIMITIVE, "--workers", "2", *on_cluster, "--out", str(tmp_path / "primitive")])
    reference = weights(in_process["es"])
    assert weights(tmp_path / "one") == reference
    assert weights(tmp_path / "two") == reference
    assert weights(tmp_path / "primitive") == weights(in_process["primitive"])
    # the placement: one worker on each raylet of the cluster (the nodes as Ray's node table lists them)
    placed = json.loads((tmp_path / "two" / "logs" / "workers.json").read_text())
    assert len(placed["nodes"]) == 2 and {w["node_id"] for w in placed["workers"]} == set(placed["nodes"])
    # what travelled, as the trainer counted it
    metrics = (tmp_path / "two" / "logs" / "metrics.csv").read_text().splitlines()
    header, last = metrics[0].split(","), metrics[-1].split(",")
    assert int(last[header.index("charts/worker_bytes_out")]) > 0
    assert int(last[header.index("charts/worker_restarts")]) == 0
    # a model trained with workers is a model like any other: it loads and evaluates
    from dmarl_agent.policy import load_policy
    from dmarl_sim.evaluation import evaluate
    from dmarl_sim.testmaps import eval_set_maps

    policy = load_policy(tmp_path / "two")
    assert evaluate(policy, policy.cfg, eval_set_maps("rect", 1, policy.cfg), record=None)["robustness"] >= 0


def test_a_worker_killed_mid_run_is_replaced_and_training_ends_with_the_same_weights(tmp_path, cluster,
                                                                                     in_process):
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "dmarl_tools.cli", "train", *TINY_ES, "--workers", "2", "--ray-address",
               cluster.address, "--out", str(out)]
    run = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        deadline = time.monotonic() + 120
        metrics = out / "logs" / "metrics.csv"
        while time.monotonic() < deadline and not (metrics.exists() and len(metrics.read_text().splitlines()) >= 3):
            assert run.poll() is None, run.stdout.read()
            time.sleep(0.05)
        victim = json.loads((out / "logs" / "workers.json").read_text())["workers"][0]["pid"]
        os.kill(victim, signal.SIGKILL)  # after ES iteration 1 was logged: in the middle of the next one
        log, _ = run.communicate(timeout=240)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 0, log[-3000:]
    assert f"(pid {victim}) was lost" in log
    rows = metrics.read_text().splitlines()
    header, last = rows[0].split(","), rows[-1].split(",")
    assert int(last[header.index("charts/worker_restarts")]) == 1
    replaced = json.loads((out / "logs" / "workers.json").read_text())["workers"]
    assert victim not in [w["pid"] for w in replaced] and len(replaced) == 2
    assert weights(out) == weights(in_process["es"])


def test_eval_and_results_with_workers_give_the_same_json_as_in_process(tmp_path, cluster):
    from dmarl_core.config import EnvConfig
    from dmarl_sim.evaluation import public
    from dmarl_sim.testmaps import EVAL_SETS, eval_set_maps, load_testset
    from dmarl_tools.cli import main
    from dmarl_tools.results import run_groups
    from dmarl_train.workers import EvalJob, LocalPool, RayPool

    # `dmarl eval`: the maps split across the workers of a local cluster the command starts itself
    alone, split = tmp_path / "alone.json", tmp_path / "workers.json"
    assert main(["eval", "--policy", "case5_mates", "--maps", "2", "--out", str(alone)]) == 0
    assert main(["eval", "--policy", "case5_mates", "--maps", "2", "--workers", "2", "--out", str(split)]) == 0
    assert alone.read_bytes() == split.read_bytes()
    # `dmarl results`: its evaluations as one batch of jobs on the workers (a learned policy, split, and a
    # baseline; on test maps and on a family)
    model = str(ROOT / "models" / "case5_mates")
    groups = {}
    for group, cases, overrides in (("test", load_testset(limit=2), {}),
                                    ("dense", eval_set_maps("dense", 2), EVAL_SETS["dense"][0])):
        cfg = EnvConfig(horizon=300, **overrides)
        groups[group] = {"case5_mates": EvalJob(model, cfg, cases, world=cfg),
                         "minpos": EvalJob("minpos", cfg, cases)}
    alone = run_groups(LocalPool(), groups)
    pool = RayPool(2, cluster.address)
    try:
        split = run_groups(pool, groups)
    finally:
        pool.close()
    as_json = {name: json.dumps({g: {p: public(r) for p, r in runs.items()} for g, runs in ran.items()})
               for name, ran in (("alone", alone), ("split", split))}
    assert as_json["alone"] == as_json["split"] and set(alone["dense"]) == {"case5_mates", "minpos"}


def test_the_cluster_listens_on_loopback_only_and_stops_whole(cluster):
    ours = set(cluster_processes(cluster.temp_dir, cluster.address))
    assert ours
    listening = subprocess.run(["ss", "-Hltnp"], capture_output=True, text=True, check=True).stdout.splitlines()
    for line in listening:
        pids = {int(p.split("=")[1]) for p in line.split("users:")[-1].split(",") if p.startswith("pid=")}
        if pids & ours:
            assert line.split()[3].startswith(("127.0.0.1:", "[::ffff:127.0.0.1]:")), line


def test_the_cluster_file_for_ray_up_is_valid_for_ray():
    """docs/ray-cluster.yaml passes Ray's own cluster-file schema (what `ray up` checks before it connects)."""
    import yaml

    from dmarl_train.workers import import_ray

    import_ray()
    from ray.autoscaler._private.util import prepare_config, validate_config

    config = yaml.safe_load((ROOT / "docs" / "ray-cluster.yaml").read_text())
    validate_config(prepare_config(config))
    assert config["provider"]["type"] == "local" and "RAY_USAGE_STATS_ENABLED=0" in config["head_start_ray_commands"][1]
