"""`dmarl eval`, `dmarl compare` and `dmarl bench env` write the documented JSON."""

import json

import numpy as np
import pytest

from dmarl_core.config import EnvConfig
from dmarl_core.maps import generate_map, write_map_yaml
from dmarl_sim.baselines import Baseline
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import eval_set_maps, load_testset
from dmarl_tools.cli import main
from dmarl_tools.compare import paired_difference


def test_eval_json_keys_and_picture(tmp_path, capsys):
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    assert main(["eval", "--policy", "frontier", "--maps", "3", "--out", str(out), "--png", str(png)]) == 0
    stdout = capsys.readouterr().out
    data = json.loads(out.read_text())
    for key in ("policy", "maps", "n_steps", "jaccard", "ig", "robustness"):
        assert key in data
    assert set(data["n_steps"]) >= {"mean", "std", "per_map"} and len(data["n_steps"]["per_map"]) == 3
    assert data["maps"] == ["map_00", "map_01", "map_02"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "frontier" in stdout and "robust" in stdout


def test_eval_on_a_folder_of_map_server_files(tmp_path):
    for i in range(2):
        write_map_yaml(tmp_path / "maps" / f"m{i}.yaml", generate_map(np.random.default_rng(i), 30, 0.2), 0.5)
    out = tmp_path / "r.json"
    assert main(["eval", "--policy", "minpos", "--maps-dir", str(tmp_path / "maps"), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["maps"] == ["m0", "m1"]


def test_frontier_explores_and_random_walk_does_not_beat_it():
    cases = load_testset(limit=4)
    cfg = EnvConfig(horizon=400)
    frontier = evaluate(Baseline("frontier"), cfg, cases)
    rand = evaluate(Baseline("random"), cfg, cases)
    assert frontier["robustness"] == 1.0 and frontier["n_steps"]["mean"] < 300
    assert rand["n_steps"]["mean"] > frontier["n_steps"]["mean"]
    assert frontier["ig"]["mean"] > 0  # the frontier baseline communicates through comm


def test_bench_env_keys(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "env", "--seconds", "0.3", "--worlds", "16", "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    data = json.loads(out.read_text())
    assert {"batch_agent_steps_per_s", "pettingzoo_agent_steps_per_s", "ratio"} <= set(data)
    assert data["batch_agent_steps_per_s"] > 0 and data["pettingzoo_agent_steps_per_s"] > 0
    # the figures are what the benchmark prints (speed targets are read from it, not asserted by a timed test)
    assert json.loads(stdout[stdout.index("{"):]) == data


def test_reward_check_writes_each_case_and_policy_and_ranks_by_the_reward_case(tmp_path, capsys):
    from dmarl_tools.reward_check import POLICIES

    out = tmp_path / "rc.json"
    assert main(["reward-check", "--team-sizes", "2", "--worlds", "1", "--horizon", "30", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert sorted(data) == ["1", "2", "3", "4", "5"]
    assert all(sorted(data[c]["2"]) == sorted([*POLICIES, "ranks_as_steps"]) for c in data)
    # a fixed behaviour explores the same whatever it is paid: the steps agree across the cases, the returns do not
    for policy in POLICIES:
        assert len({data[case]["2"][policy]["steps"] for case in data}) == 1, policy
    for case in data:  # the verdict is the orders' agreement, as the figures show it (ties of 1 % aside)
        row = {p: data[case]["2"][p] for p in POLICIES}
        agree = all((row[a]["steps"] < row[b]["steps"]) == (row[a]["return"] > row[b]["return"])
                    for a in POLICIES for b in POLICIES
                    if abs(row[a]["steps"] - row[b]["steps"]) > 0.01 * max(row[a]["steps"], row[b]["steps"]))
        assert data[case]["2"]["ranks_as_steps"] == agree
    assert data["4"]["2"]["minpos"]["return"] != data["1"]["2"]["minpos"]["return"]
    assert main(["reward-check", "--team-sizes", "0"]) == 2
    assert "--team-sizes must be >= 1" in capsys.readouterr().err


def test_paired_difference_of_a_constant_shift_and_of_a_policy_with_itself():
    rng = np.random.default_rng(0)
    reference = rng.integers(100, 300, size=50).astype(float)
    shifted = paired_difference(reference - 7.0, reference)
    assert shifted["mean_difference"] == -7.0 and shifted["difference_interval"] == [-7.0, -7.0]
    assert shifted["maps_better"] == 50 and shifted["ratio_interval"][1] < 1.0
    noisy = reference + rng.normal(-5.0, 20.0, size=50)
    d = paired_difference(noisy, reference)
    lo, hi = d["difference_interval"]
    assert lo < d["mean_difference"] < hi and hi - lo < 20.0  # the spread of the pairs, not of the maps (about 100)
    assert paired_difference(noisy, reference) == d, "the bootstrap has its own fixed stream"
    with pytest.raises(ValueError, match="two equal lists"):
        paired_difference(noisy[:3], reference)


def test_compare_runs_both_policies_on_the_same_maps_as_eval_does(tmp_path, capsys):
    out = tmp_path / "c.json"
    argv = ["compare", "--policy", "minpos", "--with", "frontier", "--maps", "3", "--grid-size", "30", "--horizon",
            "300", "--out", str(out)]
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert data["maps"] == [f"paired_{i:02d}" for i in range(3)] and data["paired"]["maps"] == 3
    cfg = EnvConfig(grid_size=30, horizon=300)
    cases = eval_set_maps("paired", 3, cfg)
    for name, role in (("minpos", "policy"), ("frontier", "reference")):
        alone = evaluate(Baseline(name), cfg, cases, record=None)
        assert data["per_map_steps"][role] == alone["n_steps"]["per_map"], name
    steps = np.array(data["per_map_steps"]["policy"]) - np.array(data["per_map_steps"]["reference"])
    assert data["paired"]["mean_difference"] == pytest.approx(steps.mean())
    assert "paired difference" in capsys.readouterr().out
    assert main(["compare", "--policy", "minpos", "--with", "no-such-policy", "--maps", "2"]) == 2


def test_a_reward_ranks_as_steps_when_every_clear_difference_in_steps_is_one_in_return():
    from dmarl_tools.reward_check import ranks_as_steps

    row = {"a": {"steps": 100.0, "return": 5.0}, "b": {"steps": 150.0, "return": 2.0},
           "c": {"steps": 100.5, "return": 6.0}}  # a and c are a tie (0.5 %): either order is fine
    assert ranks_as_steps(row)
    row["b"]["return"] = 5.5  # b is clearly slower but earns more than a
    assert not ranks_as_steps(row)


def test_the_strongest_rule_is_the_shipped_models_rules_as_a_policy_of_its_own(tmp_path, capsys):
    from dmarl_agent.frontier_layout import CandidateRules
    from dmarl_agent.model_folder import read_config, resolve_model
    from dmarl_train.teacher import STRONGEST_RULES

    shipped = CandidateRules.from_meta(read_config(resolve_model("case5_mates")))
    assert (STRONGEST_RULES.ghost_steps, STRONGEST_RULES.random_ties, STRONGEST_RULES.mate_windows) == (
        shipped.ghost_steps, shipped.random_ties, shipped.mate_windows)
    out = tmp_path / "r.json"
    assert main(["eval", "--policy", "strongest-rule", "--maps", "2", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["policy"] == "strongest-rule" and result["robustness"] == 1.0
    assert result["action_shares"]["comm"] > 0  # it communicates when a teammate arrives in range
    assert main(["compare", "--policy", "case5_mates", "--with", "strongest-rule", "--maps", "2"]) == 0
    assert "strongest-rule:" in capsys.readouterr().out


def test_each_ablation_of_the_strongest_rule_takes_out_its_part_alone():
    from dataclasses import asdict

    from dmarl_train.named_policies import make_policy
    from dmarl_train.teacher import STRONGEST_RULE_ABLATIONS

    full, _ = make_policy("strongest-rule")
    parts = {"ghost_steps", "mate_windows", "random_ties", "target", "comm_period", "hold_steps", "heading_cost"}
    for name in STRONGEST_RULE_ABLATIONS:
        ablated, _ = make_policy(name)
        before = {**asdict(full.rules), **asdict(full.teacher)}
        after = {**asdict(ablated.rules), **asdict(ablated.teacher)}
        changed = {k for k in before if before[k] != after[k]}
        assert len(changed) == 1 and changed <= parts, (name, changed)  # one part out, the rest as it was
    with pytest.raises(ValueError, match="strongest-rule-no-ghosts"):  # the names are listed for a wrong one
        make_policy("strongest-rule-no-such-part")


def test_strongest_rule_held_keeps_its_targets_as_the_models_do_and_strongest_rule_never():
    """strongest-rule-held holds the utility target (HOLD_CHOICE) as case5_mates does (its hold_steps); the rule
    itself chooses anew every step. On a real test map, a hundred steps of each."""
    from dmarl_agent.frontier_layout import HOLD_CHOICE, CandidateRules
    from dmarl_agent.model_folder import read_config, resolve_model
    from dmarl_agent.policy import FrontierView
    from dmarl_sim.batch_env import BatchEnv
    from dmarl_sim.testmaps import load_testset
    from dmarl_train.named_policies import make_policy

    case = load_testset(limit=1)[0]
    held_steps = CandidateRules.from_meta(read_config(resolve_model("case5_mates"))).hold_steps
    for name, expect_holds in (("strongest-rule-held", True), ("strongest-rule", False)):
        policy, cfg = make_policy(name)
        assert policy.rules.hold_steps == (held_steps if expect_holds else 0)
        env = BatchEnv(cfg, 1, autoreset=False)
        obs = env.reset(maps=[case.grid], starts=[case.starts])
        policy.reset(env)
        holds = 0
        for _ in range(100):
            decision = policy.decide(FrontierView.of_batch(obs), policy.draws())
            holds += int((decision.choices == HOLD_CHOICE).sum())
            obs, _r, terminated, _t, _info = env.step(decision.actions.reshape(1, -1))
            if terminated.all():
                break
        assert (holds > 0) == expect_holds, (name, holds)


def test_eval_and_compare_take_the_worlds_radio_and_sensing_range(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["eval", "--policy", "case5_mates", "--comm-range", "2.5", "--family", "rooms", "--agents", "6",
                 "--maps", "1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["world"]["comm_range"] == 2.5
    assert main(["compare", "--policy", "case5_mates", "--comm-range", "2.5", "--maps", "2"]) == 0
    capsys.readouterr()
    assert main(["eval", "--policy", "case5_mates", "--detection-range", "1.5", "--maps", "1"]) == 2
    err = capsys.readouterr().err
    assert "trained with detection_range=1.0, the environment has 1.5: its candidates' features count" in err
    assert main(["eval", "--policy", "minpos-gain", "--detection-range", "1.5", "--maps", "1"]) == 0  # a rule: any
