"""Rollout workers: the shards of an iteration computed in this process one after another, or in Ray actors.

A shard (`run.Shard`) is the unit of work: a few worlds of an iteration, with the actor's weights, the iteration's
generator state and the worlds' maps. Its result depends on nothing else: every draw is made for the whole
iteration and cut to the shard's rows, and a shard always runs on ROLLOUT_THREADS torch threads. So the trainer
gets the same rollouts, and ends with the same weights, whichever process computed each shard and however many
workers there are (on nodes of one CPU type: a different instruction set may round differently).

`LocalPool` runs the shards here (no Ray import). `RayPool` starts `workers` actors on a Ray cluster (a local one
on loopback, or the one at `address`), hands each free actor the next shard, and when an actor dies (its process
killed, its node gone) starts a new one and gives it the dead one's shard again.
"""

from __future__ import annotations

import atexit
import os
import secrets
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

ROLLOUT_THREADS = 1  # torch threads of every shard, in any process: the same arithmetic everywhere
WORKER_START_TIMEOUT_S = 120.0  # a worker the cluster cannot place (no free CPU) is named after this
RAY_ENVIRONMENT = {
    "RAY_USAGE_STATS_ENABLED": "0",  # usage stats would reach a host outside this machine
    # Ray turns a node IP of 127.0.0.1 into the machine's first interface unless clusters are "unsupported";
    # with this it keeps loopback (and binds nothing else). `dmarl ray` (ray_node.py) starts nodes the same way.
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
    "RAY_AUTH_MODE": "token",  # every process that joins must hold the cluster's token (`cluster_token`)
}
TOKEN_VARIABLES = ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")  # where Ray looks for the token before ~/.ray


def cluster_token(folder: str | Path) -> Path:
    """The token file of the cluster whose temp folder is `folder` (mode 0600: Ray opens its temp folder to every
    user, the file stays its owner's), made if missing.
    Processes are handed it as RAY_AUTH_TOKEN_PATH; Ray itself would look in ~/.ray/auth_token, which a fresh
    machine lacks and which an earlier ray.init() leaves world-readable."""
    folder = Path(folder)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = folder / "auth_token"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        pass
    else:
        with os.fdopen(fd, "w") as token:
            token.write(secrets.token_hex(32))  # 256 bits, as Ray's own generator
    return path


def has_token() -> bool:
    """Whether this process can name a cluster's token (an environment variable or the file Ray reads)."""
    named = os.environ.get("RAY_AUTH_TOKEN") or Path(os.environ.get("RAY_AUTH_TOKEN_PATH") or "/nonexistent").is_file()
    return bool(named) or (Path.home() / ".ray" / "auth_token").is_file()


def payload_bytes(obj: Any) -> int:
    """Bytes of the tensors and arrays in a result or an argument (what travels, without pickling overhead)."""
    if isinstance(obj, torch.Tensor):
        return obj.numel() * obj.element_size()
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if isinstance(obj, dict):
        return sum(payload_bytes(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(payload_bytes(v) for v in obj)
    if is_dataclass(obj) and not isinstance(obj, type):
        return sum(payload_bytes(getattr(obj, f.name)) for f in fields(obj))
    return 0


ShardFn = Callable[..., Any]  # fn(cache, *shared, *call): a module-level function (a worker imports it by name)


def shard_env(cache: dict, cfg, worlds: int):
    """The worker's BatchEnv for (world config, shard size), built once and kept in its cache."""
    from dmarl_sim.batch_env import BatchEnv

    key = ("env", cfg, worlds)
    if key not in cache:
        cache[key] = BatchEnv(cfg, worlds, autoreset=False)
    return cache[key]


def shard_generator(state: torch.Tensor) -> torch.Generator:
    """The iteration's generator, at the state the trainer handed out."""
    gen = torch.Generator()
    gen.set_state(state)
    return gen


NetworkT = TypeVar("NetworkT", bound=torch.nn.Module)


def shard_network(build: Callable[[], NetworkT], weights: dict) -> NetworkT:
    """A network with the given weights. Built with the global generator saved and restored: in the trainer's
    process its initialisation must not move the minibatch order."""
    with torch.random.fork_rng(devices=[]):
        net = build()
    net.load_state_dict(weights)
    return net.eval()


@dataclass
class EvalJob:
    """One evaluation: a baseline name or a model folder, made by `make_policy(name, seed, tie_break, world)` with
    `options` set on it (e.g. allow_comm=False) or, with `teacher`, the frontier model's warm-start teacher acting
    on its candidates (`teacher.TeacherPolicy`), run in `cfg` on `cases`, keeping map `record`."""

    name: str
    cfg: Any  # EnvConfig of the run (horizon included)
    cases: list
    record: int | None = None
    world: Any = None  # EnvConfig the policy is made for (None: a model's own)
    seed: int = 0
    tie_break: str = "random"
    options: dict = field(default_factory=dict)
    teacher: Any = None  # a teacher.Teacher

    def policy(self, first_world: int = 0):
        from .named_policies import make_policy

        policy, _ = make_policy(self.name, self.seed, self.tie_break, self.world)
        if self.teacher is not None:
            from .teacher import TeacherPolicy

            policy = TeacherPolicy.of(policy, self.teacher)
        for key, value in self.options.items():
            setattr(policy, key, value)
        if first_world:
            policy.first_world = first_world
        return policy


def evaluate_shard(cache: dict, job: EvalJob, cases, record: int | None, first_world: int) -> dict:
    """`evaluate` of a job's policy on some of its maps; world b of these is world first_world + b of the whole
    job (its agents' random streams)."""
    from dmarl_sim.evaluation import evaluate

    return evaluate(job.policy(first_world), job.cfg, cases, record)


class LocalPool:
    """The shards in this process, one after another, each on ROLLOUT_THREADS torch threads."""

    workers = 0

    def __init__(self):
        self.cache: dict = {}
        self.restarts = 0
        self.bytes_out = self.bytes_in = 0

    def map(self, fn: ShardFn, calls: Sequence[tuple], shared: tuple = ()) -> list:
        """`fn(cache, *shared, *call)` for each call, results in the order of `calls`."""
        threads = torch.get_num_threads()
        torch.set_num_threads(ROLLOUT_THREADS)
        try:
            return [fn(self.cache, *shared, *call) for call in calls]
        finally:
            torch.set_num_threads(threads)

    def close(self) -> None:
        pass


def import_ray():
    """The ray module, imported after RAY_ENVIRONMENT is set (Ray reads it when imported)."""
    for key, value in RAY_ENVIRONMENT.items():
        os.environ.setdefault(key, value)
    import ray

    return ray


def ray_init(address: str = "", num_cpus: int | None = None):
    """Join the cluster at `address`, or start a local one on loopback (no dashboard, no usage stats); returns
    the ray module. Nothing if this process is connected already."""
    ray = import_ray()

    if ray.is_initialized():
        return ray
    options = {"include_dashboard": False, "log_to_driver": False, "_node_ip_address": "127.0.0.1"}
    if address:
        if not has_token():
            raise RuntimeError(f"--ray-address {address}: the cluster asks for its token; set RAY_AUTH_TOKEN_PATH to "
                               "the token file its head printed (`dmarl ray start --head`) or RAY_AUTH_TOKEN")
        ray.init(address=address, **options)
    else:
        if not has_token():
            folder = tempfile.mkdtemp(prefix="dmarl-ray-token-")
            os.environ["RAY_AUTH_TOKEN_PATH"] = str(cluster_token(folder))  # this local cluster's own token
            atexit.register(shutil.rmtree, folder, ignore_errors=True)
        ray.init(num_cpus=num_cpus, object_store_memory=512 * 2**20, **options)
    return ray


class RayPool:
    """`workers` Ray actors (`_RayWorker`), spread over the cluster's nodes. A shard whose actor dies is
    given to a new actor; `restarts` counts them. `on_change(describe())` is called when the set changes."""

    def __init__(self, workers: int, address: str = "", log: Callable[[str], None] = print,
                 on_change: Callable[[dict], None] | None = None):
        if workers < 1:
            raise ValueError(f"a RayPool needs at least one worker, got {workers}")
        self.owns_ray = not import_ray().is_initialized()  # else whoever connected keeps the connection after close()
        self.ray = ray_init(address, num_cpus=None if address else workers)
        self.address = address or "a local cluster"
        self.log, self.on_change = log, on_change
        self.remote_worker = self.ray.remote(num_cpus=1, scheduling_strategy="SPREAD")(_RayWorker)
        self.actors = [self.remote_worker.remote() for _ in range(workers)]
        self.placement = self._placed(self.actors)
        self.workers = workers
        self.restarts = 0
        self.bytes_out = self.bytes_in = 0
        self._changed()

    def _placed(self, actors: list) -> list[dict]:
        """Each actor's process and node, once it runs; a clear error if the cluster cannot place them."""
        from ray.exceptions import GetTimeoutError

        try:
            return self.ray.get([a.where.remote() for a in actors], timeout=WORKER_START_TIMEOUT_S)
        except GetTimeoutError:
            free = self.ray.available_resources().get("CPU", 0)
            self.close()
            raise RuntimeError(f"{len(actors)} worker(s) did not start on {self.address} within "
                               f"{WORKER_START_TIMEOUT_S:.0f} s: each takes one CPU, and {free:g} CPU(s) are free "
                               "there") from None

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change(self.describe())

    def describe(self) -> dict:
        """The cluster's alive nodes (Ray's node table) and each worker's process and node."""
        nodes = [n["NodeID"] for n in self.ray.nodes() if n["Alive"]]
        return {"nodes": nodes, "workers": [{"worker": i, **p} for i, p in enumerate(self.placement)]}

    def _replace(self, i: int, error: Exception) -> None:
        old = self.placement[i]
        self.log(f"worker {i} (pid {old['pid']}) was lost ({type(error).__name__}); starting a new one, and its "
                 "shard is computed again")
        self.ray.kill(self.actors[i], no_restart=True)
        self.actors[i] = self.remote_worker.remote()
        self.placement[i] = self._placed([self.actors[i]])[0]
        self.restarts += 1
        self._changed()

    def map(self, fn: ShardFn, calls: Sequence[tuple], shared: tuple = ()) -> list:
        """`fn(cache, *shared, *call)` for each call on the next free actor; results in the order of `calls`.
        `shared` is put in the object store once (the weights) and fetched once per node."""
        from ray.exceptions import ActorDiedError, ActorUnavailableError, RayActorError

        lost = (RayActorError, ActorDiedError, ActorUnavailableError)
        shared_refs = [self.ray.put(x) for x in shared]
        self.bytes_out += payload_bytes(shared) * min(self.workers, len(calls)) + payload_bytes(list(calls))
        pending = list(range(len(calls)))[::-1]  # popped from the end: in order
        running: dict = {}  # object ref -> (actor index, call index)
        results: list = [None] * len(calls)
        idle = list(range(self.workers))[::-1]
        while pending or running:
            while pending and idle:
                i, c = idle.pop(), pending.pop()
                ref = self.actors[i].run.remote(fn, *shared_refs, *calls[c])
                running[ref] = (i, c)
            done, _ = self.ray.wait(list(running), num_returns=1)
            i, c = running.pop(done[0])
            try:
                results[c] = self.ray.get(done[0])
            except lost as error:
                self._replace(i, error)
                pending.append(c)
            idle.append(i)
        self.bytes_in += payload_bytes(results)
        return results

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor, no_restart=True)
        if self.owns_ray:
            self.ray.shutdown()


class _RayWorker:
    """A Ray actor: runs shard functions on one torch thread (as LocalPool does), keeping its cache (the envs)
    from call to call."""

    def __init__(self):
        self.cache: dict = {}
        torch.set_num_threads(ROLLOUT_THREADS)

    def run(self, fn: ShardFn, *args):
        return fn(self.cache, *args)

    def where(self) -> dict:
        """This worker's process and Ray node (for the workers file and the placement test)."""
        import ray

        return {"pid": os.getpid(), "node_id": ray.get_runtime_context().get_node_id()}


def evaluate_jobs(pool: LocalPool | RayPool, jobs: Sequence[EvalJob]) -> list[dict]:
    """`evaluate` of every job, records in the order of `jobs`. With workers, all jobs at once: a learned
    policy's maps are cut in consecutive parts (its random streams are per world), one per worker, when they share
    one size; a baseline (one random stream across its batch) or a folder of mixed sizes runs in one piece. The
    records are those of `evaluate` in this process, byte for byte."""
    from dmarl_sim.baselines import BASELINES
    from dmarl_sim.evaluation import evaluate, merge_parts

    if not pool.workers:
        return [evaluate(job.policy(), job.cfg, job.cases, job.record) for job in jobs]
    calls, owners = [], []
    for j, job in enumerate(jobs):
        parts = 1
        if job.name not in BASELINES and len({c.grid.shape for c in job.cases}) == 1:
            parts = min(pool.workers, len(job.cases))
        bounds = [len(job.cases) * i // parts for i in range(parts + 1)]
        for a, b in zip(bounds, bounds[1:]):
            record = job.record - a if job.record is not None and a <= job.record < b else None
            calls.append((replace(job, cases=[]), job.cases[a:b], record, a))  # each part carries its own maps
            owners.append(j)
    results = pool.map(evaluate_shard, calls)
    merged: list[dict[str, Any]] = []
    for j, job in enumerate(jobs):
        pieces = [r for r, owner in zip(results, owners) if owner == j]
        merged.append(pieces[0] if len(pieces) == 1 else merge_parts(pieces, pieces[0]["policy"], job.cfg, job.record))
    return merged


def make_pool(workers: int, address: str = "", log: Callable[[str], None] = print,
              on_change: Callable[[dict], None] | None = None) -> LocalPool | RayPool:
    return RayPool(workers, address, log, on_change) if workers else LocalPool()
