"""Recipes as files: each shipped model's recipe is the training command its config.json recorded, and a recipe that
does not describe a TrainConfig is refused with a message that names the key."""

import json
import shlex
from dataclasses import asdict
from pathlib import Path

import pytest

from dmarl_tools.cli import build_parser, main
from dmarl_tools.config_args import config_from_args
from dmarl_train.recipe import RecipeError, load_recipe, recipe_names
from dmarl_train.train_config import TrainConfig

ROOT = Path(__file__).resolve().parents[1]
BOOKKEEPING = ("out", "command", "threads")  # where a run wrote and what it was called with, not what it learned
# each shipped model: its recipe and seed (models/README.md lists the same)
SHIPPED = {"case1": ("case1", 0), "case2": ("case2", 0), "case3": ("case3", 0), "case4": ("case4", 0),
           "case4_seed1": ("case4", 1), "case4_seed2": ("case4", 2), "case4_plain": ("case4_plain", 0),
           "case5_mates": ("case5_mates", 0), "case5_mates_seed1": ("case5_mates", 1),
           "case5_mates_seed2": ("case5_mates", 2)}


def recorded(model: str) -> TrainConfig:
    """The TrainConfig of the command line the model's config.json recorded."""
    train = json.loads((ROOT / "models" / model / "config.json").read_text())["train"]
    command = train.get("command") or train["extra"]["command"]
    args = shlex.split(command.replace("--paper-comm", "--no-comm-without-gain-is-stay"))[1:]
    return config_from_args(TrainConfig, build_parser().parse_args(args))


def learned(tc: TrainConfig) -> dict:
    settings = asdict(tc)
    for name in BOOKKEEPING:
        settings["run"].pop(name)
    return settings


def test_every_shipped_model_has_a_recipe_and_the_recipe_is_its_command():
    models = sorted(p.parent.name for p in (ROOT / "models").glob("*/config.json"))
    assert models == sorted(SHIPPED) and sorted(recipe_names()) == sorted({r for r, _ in SHIPPED.values()})
    for model, (recipe, seed) in SHIPPED.items():
        assert learned(load_recipe(recipe).updated(seed=seed)) == learned(recorded(model)), model
    readme = (ROOT / "models" / "README.md").read_text()
    for model, (recipe, seed) in SHIPPED.items():
        assert f"| {model} | `{recipe}` | {seed} |" in readme, model


def test_dmarl_train_takes_a_recipe_with_its_run_settings_only(tmp_path, capsys):
    parser_args = ["train", "--recipe", "case5_mates", "--seed", "2"]
    from dmarl_tools.cli import recipe_config

    args = build_parser().parse_args(parser_args)
    args.argv = parser_args[1:]
    tc = recipe_config(args)
    assert tc.run.seed == 2 and tc.run.out == "out/models/case5_mates_seed2" and tc.es.pairs == 4
    assert main(["train", "--recipe", "case5_mates", "--hidden", "8"]) == 2
    assert "--recipe case5_mates fixes --hidden" in capsys.readouterr().err
    assert main(["train", "--recipe", "case5_mates", "--no-masks"]) == 2
    assert "fixes --masks" in capsys.readouterr().err
    assert main(["train", "--recipe", "case5_mates", "--detection-range", "2"]) == 2
    assert "fixes --detection-range" in capsys.readouterr().err  # the features assume the recipe's sensor
    assert main(["train", "--recipe", "nowhere"]) == 2
    assert "no such recipe (shipped: case1" in capsys.readouterr().err


def test_a_recipe_is_trained_for_the_world_given_beside_it():
    from dmarl_tools.cli import recipe_config

    argv = ["--recipe", "case5_mates", "--comm-range", "2.5", "--num-agents", "6", "--map-family", "rooms",
            "--team-sizes", "6", "--seed", "1"]
    args = build_parser().parse_args(["train", *argv])
    args.argv = argv
    tc = recipe_config(args)
    assert (tc.env.comm_range, tc.env.num_agents, tc.env.map_family) == (2.5, 6, "rooms")
    assert tc.frontier.team_sizes == (6,) and tc.run.seed == 1
    assert tc.es.pairs == 4 and tc.frontier.hold_steps == 8 and tc.env.reward_case == 5  # the rest is the recipe's
    tc.validate()
    argv = ["--recipe", "case5_mates", "--num-agents", "6"]  # the world's team; the iterations keep 2, 4 and 8
    args = build_parser().parse_args(["train", *argv])
    args.argv = argv
    tc = recipe_config(args)
    assert tc.env.num_agents == 6 and tc.frontier.team_sizes == (2, 4, 8)


@pytest.mark.parametrize("text,message", [
    ("[run]\ntotal_steps = 'many'\n", "run.total_steps must be a int, got 'many'"),
    ("[polcy]\nhidden = 8\n", "unknown key\\(s\\) polcy"),
    ("[policy]\naction_space = 'grid'\n", "policy.action_space must be one of 'primitive', 'frontier'"),
    ("[frontier]\nteam_sizes = 4\n", "frontier.team_sizes must be a list, got 4"),
    ("[env]\nnum_agents = 0\n", "num_agents must be"),
    ("[run]\ntotal_steps = 0\n", "--total-steps must be >= 1"),
    ("[run\n", "not valid TOML"),
])
def test_a_bad_recipe_is_named(tmp_path, text, message):
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(RecipeError, match=message):
        load_recipe(tmp_path / "bad.toml")
