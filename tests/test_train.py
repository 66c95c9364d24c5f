"""The HAPPO trainer end to end on a small map: checkpoints that load and act, determinism, resume, bad fits."""

import hashlib
import itertools
import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from dmarl_agent.checkpoint import CheckpointError, load_model, write_model
from dmarl_agent.policy import load_policy
from dmarl_core.config import EnvConfig
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import MapCase
from dmarl_train.train_config import HappoConfig, PolicyConfig, RunConfig, TrainConfig
from dmarl_train.train_primitive import train_primitive as train

SMALL = TrainConfig(env=EnvConfig(reward_case=4, horizon=40, grid_size=16),
                    run=RunConfig(total_steps=4 * 4 * 40, num_worlds=4, eval_interval=2, eval_maps=2, eval_horizon=40,
                                  checkpoint_interval=2, threads=1, log_tensorboard=False),
                    happo=HappoConfig(epochs=2),
                    policy=PolicyConfig(hidden=32))


@pytest.fixture(scope="module")
def trained_small(tmp_path_factory) -> Path:
    """One real SMALL training run for the tests that only need a model to load, break or export again."""
    return train(SMALL.updated(out=str(tmp_path_factory.mktemp("small") / "m")), log=lambda *_: None)


@pytest.fixture
def small_model(trained_small, tmp_path) -> Path:
    """This test's own copy of the SMALL model (it may change or break it)."""
    import shutil

    return Path(shutil.copytree(trained_small, tmp_path / "m", symlinks=True))


def weights(folder: Path) -> Path:
    """The folder holding the model's weights files (config.json names it)."""
    return folder / json.loads((folder / "config.json").read_text()).get("weights_dir", ".")


def weights_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(weights(folder).glob("*.safetensors")):
        h.update(p.read_bytes())
    return h.hexdigest()


def test_training_runs_the_whole_loop_and_the_checkpoint_loads_and_acts(tmp_path):
    out = train(SMALL.updated(out=str(tmp_path / "m")), log=lambda *_: None)
    expected = ["config.json", "logs/metrics.csv"]
    files = ["critic.safetensors"] + [f"actor_{k}.safetensors" for k in range(4)]
    expected += [f"{weights(out).name}/{n}" for n in files]
    for name in expected:
        assert (out / name).exists(), name
    csv = (out / "logs" / "metrics.csv").read_text()
    for key in ("charts/share_move", "charts/share_stay", "charts/share_comm", "charts/collisions_per_episode",
                "charts/coverage_at_horizon", "losses/policy", "losses/value", "eval/robustness"):
        assert key in csv.splitlines()[0]
    assert len(csv.splitlines()) == 1 + 4
    policy = load_policy(out)
    cfg = policy.cfg
    assert cfg.grid_size == 16 and cfg.reward_case == 4
    grid = np.zeros((16, 16), dtype=np.int8)
    grid[5:8, 5:8] = 1
    case = MapCase("open", grid, np.array([[1, 1], [1, 14], [14, 1], [14, 14]]))
    result = evaluate(policy, cfg.replace(horizon=60), [case])
    assert result["per_map"][0]["n_steps"] >= 1 and 0 < result["per_map"][0]["coverage"] <= 1
    assert abs(sum(result["action_shares"].values()) - 1) < 1e-9


def test_same_seed_same_weights_and_resume_ends_where_an_uninterrupted_run_ends(tmp_path, trained_small):
    a = trained_small  # SMALL, seed 0
    b = train(SMALL.updated(out=str(tmp_path / "b")), log=lambda *_: None)
    assert weights_digest(a) == weights_digest(b)
    c = train(SMALL.updated(out=str(tmp_path / "c"), seed=1), log=lambda *_: None)
    assert weights_digest(c) != weights_digest(a)
    # stop after 2 of 4 iterations, then resume
    half = train(SMALL.updated(out=str(tmp_path / "r"), total_steps=SMALL.run.total_steps // 2), log=lambda *_: None)
    assert weights_digest(half) != weights_digest(a)
    resumed = train(SMALL.updated(out=str(tmp_path / "r"), resume=True), log=lambda *_: None)
    assert weights_digest(resumed) == weights_digest(a)
    rows = (resumed / "logs" / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["0", "1", "2", "3"]


def test_checkpoint_that_does_not_fit_is_named(tmp_path, small_model):
    out = small_model
    with pytest.raises(CheckpointError, match="trained with reward_case=4, the environment has 2"):
        load_model(out, EnvConfig(grid_size=16, reward_case=2))
    with pytest.raises(CheckpointError, match="trained with num_agents=4, the environment has 3"):
        load_model(out, EnvConfig(grid_size=16, num_agents=3))
    with pytest.raises(CheckpointError, match="grid_size=16, the environment has 50"):
        load_model(out, EnvConfig())
    # a truncated weights file
    path = weights(out) / "actor_1.safetensors"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="actor_1.safetensors: contents differ from the sha256"):
        load_model(out)
    with pytest.raises(CheckpointError, match="no such model folder"):
        load_model(tmp_path / "absent")


def test_loading_never_unpickles(tmp_path, small_model):
    out = small_model
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (Path.touch, (marker,))

    (weights(out) / "critic.safetensors").write_bytes(pickle.dumps(Evil()))
    torch.save({"x": Evil()}, weights(out) / "actor_0.safetensors")
    import json

    meta = json.loads((out / "config.json").read_text())
    meta["files"] = {}  # skip the hash check so the loader has to parse the files
    (out / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_model(out)
    assert not marker.exists()
    src = Path(__file__).resolve().parents[1] / "src"
    assert not [p for p in src.rglob("*.py") if "torch.load(" in p.read_text() or "pickle.load" in p.read_text()]


def test_wrong_shapes_layout_and_missing_files_are_named(tmp_path, small_model):
    import json

    from safetensors.torch import load_file, save_file

    out = small_model
    meta = json.loads((out / "config.json").read_text())

    def rewrite(mutate):
        m = json.loads(json.dumps(meta))
        mutate(m)
        (out / "config.json").write_text(json.dumps(m))

    rewrite(lambda m: m["layout"].update(kind="plain"))
    with pytest.raises(CheckpointError, match="actor_0.safetensors: tensors do not fit the network"):
        load_model(out)
    rewrite(lambda m: m.update(hidden=64))
    with pytest.raises(CheckpointError, match=r"tensor body.0.\w+ has shape \(32.*\), the network needs \(64"):
        load_model(out)
    rewrite(lambda m: m["layout"].update(kind="spiral"))
    with pytest.raises(CheckpointError, match="bad observation layout"):
        load_model(out)
    rewrite(lambda m: None)
    backup = (weights(out) / "actor_3.safetensors").read_bytes()
    (weights(out) / "actor_3.safetensors").unlink()
    with pytest.raises(CheckpointError, match="actor_3.safetensors: missing"):
        load_model(out)
    (weights(out) / "actor_3.safetensors").write_bytes(backup)
    tensors = load_file(str(weights(out) / "actor_2.safetensors"))
    tensors["head.weight"] = tensors["head.weight"][:5]
    save_file(tensors, str(weights(out) / "actor_2.safetensors"))
    rewrite(lambda m: m["files"].pop("actor_2.safetensors"))
    with pytest.raises(CheckpointError, match=r"actor_2.safetensors: tensor head.weight has shape \(5, 32\)"):
        load_model(out)
    (out / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="config.json: not valid JSON"):
        load_model(out)


def test_a_folder_that_holds_a_model_is_refused_unless_resumed_or_overwritten(tmp_path):
    out = train(SMALL.updated(out=str(tmp_path / "m")), log=lambda *_: None)
    before = weights_digest(out)
    with pytest.raises(ValueError, match="already holds a model or training run .*--resume.*--overwrite"):
        train(SMALL.updated(out=str(out), seed=1), log=lambda *_: None)
    assert weights_digest(out) == before  # nothing was touched
    again = train(SMALL.updated(out=str(out), seed=1, overwrite=True), log=lambda *_: None)
    assert weights_digest(again) != before
    assert sorted(p.name for p in (out / "checkpoints").glob("it_*")) == ["it_000001", "it_000003"]


def test_resume_refuses_a_changed_setting_and_names_it(tmp_path):
    half = SMALL.updated(out=str(tmp_path / "r"), total_steps=SMALL.run.total_steps // 2)
    train(half, log=lambda *_: None)
    with pytest.raises(ValueError, match=r"trained with env.reward_case=4, not 1"):
        train(half.updated(resume=True, env=SMALL.env.replace(reward_case=1)), log=lambda *_: None)
    with pytest.raises(ValueError, match=r"trained with policy.layout='centred', not 'plain'"):
        train(half.updated(resume=True, layout="plain"), log=lambda *_: None)
    train(half.updated(resume=True, total_steps=SMALL.run.total_steps), log=lambda *_: None)  # a bigger budget is fine


def test_threads_beyond_the_cores_are_refused():
    import os

    with pytest.raises(ValueError, match=r"--threads must be in 1\.\."):
        SMALL.updated(threads=(os.cpu_count() or 1) + 1).validate()


def test_an_export_killed_at_any_moment_leaves_a_loadable_model(tmp_path, small_model):
    """SIGKILL a process that exports the model over and over: the folder always loads (all-or-nothing)."""
    import signal
    import time

    out = small_model
    actors, critic, meta = load_model(out)
    rng = np.random.default_rng(0)
    exported = []
    for _ in range(6):
        ready, told = os.pipe()
        pid = os.fork()  # a child of this process (torch already imported): no second start-up per kill
        if pid == 0:
            try:
                os.close(ready)
                for i in itertools.count(10**6):  # iterations no training wrote
                    meta["train"]["iterations"] = i
                    write_model(out, actors, critic, meta)
                    if i == 10**6:
                        os.write(told, b"r")  # one whole export done: now kill it at any moment
            finally:
                os._exit(1)
        os.close(told)
        assert os.read(ready, 1) == b"r"
        os.close(ready)
        time.sleep(float(rng.uniform(0.05, 0.4)))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        exported.append(load_model(out)[2]["train"]["iterations"])  # CheckpointError if a mixed or half-written set
        assert len([p for p in out.glob("weights_*") if p.is_dir()]) <= 2
    assert min(exported) >= 10**6  # the loaded model is one the children exported


def test_hostile_model_folders_are_named_before_anything_is_read(tmp_path, small_model):
    """Weights that are a device, a link out of the model folder, a huge config.json, NaN weights with their
    sha256 updated: each refused with a CheckpointError naming the file, before any unbounded read."""
    import shutil

    from safetensors.torch import load_file, save_file

    actor = weights(small_model) / "actor_1.safetensors"
    good = actor.read_bytes()
    for target, message in ((Path("/dev/zero"), "points outside the model folder"),
                            (tmp_path / "elsewhere.safetensors", "points outside the model folder")):
        (tmp_path / "elsewhere.safetensors").write_bytes(good)
        actor.unlink()
        actor.symlink_to(target)
        with pytest.raises(CheckpointError, match=message):
            load_model(small_model)
    actor.unlink()
    actor.write_bytes(good)
    load_model(small_model)  # whole again
    config = small_model / "config.json"
    backup = config.read_text()
    config.write_text(backup[:-1] + " " * (5 << 20) + "}")
    with pytest.raises(CheckpointError, match="config.json: .* bytes, more than"):
        load_model(small_model)
    config.write_text(backup)
    tensors = load_file(str(actor))
    tensors["head.weight"][0, 0] = float("nan")
    save_file(tensors, str(actor))
    meta = json.loads(backup)
    meta["files"]["actor_1.safetensors"] = hashlib.sha256(actor.read_bytes()).hexdigest()
    config.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"actor_1.safetensors: non-finite values .*head.weight"):
        load_model(small_model)
    outside = tmp_path / "outside"
    shutil.copytree(weights(small_model), outside)
    shutil.rmtree(weights(small_model))
    weights(small_model).symlink_to(outside)  # the whole weights folder elsewhere
    with pytest.raises(CheckpointError, match="points outside the model folder"):
        load_model(small_model)


def test_a_run_for_another_team_size_ends_with_its_evaluation_on_maps_of_its_own_world(tmp_path, capsys):
    """The end-of-run evaluation of a model whose world is not the test maps' (here 3 agents on 16 x 16 cells) runs
    on maps drawn for that world, and says so, instead of failing after the whole run on the 4-agent test maps."""
    from dmarl_tools.cli import main

    out = tmp_path / "three"
    assert main(["train", "--action-space", "frontier", "--team-sizes", "3", "--num-agents", "3", "--grid-size",
                 "16", "--horizon", "30", "--imitation-iterations", "1", "--num-worlds", "2", "--hidden", "16",
                 "--epochs", "1", "--eval-interval", "100", "--eval-maps", "1", "--eval-horizon", "30",
                 "--no-log-tensorboard", "--threads", "1", "--total-steps", str(2 * 30), "--out", str(out)]) == 0
    result = json.loads((out / "eval.json").read_text())
    assert result["maps_are"].startswith("25 maps of evaluation set 'rect' for its world (3 agents, 16 x 16 cells")
    assert len(result["per_map"]) == 25
    assert "evaluating on 25 maps of evaluation set 'rect'" in capsys.readouterr().out


def test_a_robots_copy_of_a_model_holds_its_verified_files_only(tmp_path, small_model):
    """What `dmarl launch --hosts` gives each robot: config.json and the weights it names, by content; a link to a
    device or to a secret beside them is not followed, and a copy of a model that fails its check is refused."""
    from dmarl_agent.model_folder import copy_verified_model, weights_files

    (small_model / "notes.bin").symlink_to("/dev/zero")
    (small_model / "shadow").symlink_to("/etc/shadow")
    meta = json.loads((small_model / "config.json").read_text())
    copy = copy_verified_model(small_model, tmp_path / "copy")
    held = sorted(str(p.relative_to(copy)) for p in copy.rglob("*") if p.is_file())
    assert held == sorted(["config.json", *(f"{meta['weights_dir']}/{n}" for n in weights_files(meta))])
    assert not any(p.is_symlink() for p in copy.rglob("*"))
    load_model(copy)
    (weights(small_model) / "critic.safetensors").write_bytes(b"replaced")
    with pytest.raises(CheckpointError, match="critic.safetensors: contents differ from the sha256"):
        copy_verified_model(small_model, tmp_path / "copy2")
