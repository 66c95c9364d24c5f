"""The trainer's typed configuration: validation that names the field, and the command line generated from it."""

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from dmarl_train.train_config import TrainConfig

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "case4"


@pytest.mark.parametrize("section,change,message", [
    ("happo", dict(lr=0.0), "--lr must be positive"), ("run", dict(num_worlds=0), "--num-worlds must be >= 1"),
    ("happo", dict(gamma=1.5), "gamma must be in"), ("policy", dict(layout="spiral"), "--layout must be one of"),
    ("happo", dict(ent_coef=-1.0), "--ent-coef must be >= 0"),
    ("policy", dict(action_space="grid"), "--action-space must be one of primitive, frontier"),
])
def test_train_config_validate_names_the_bad_field(section, change, message):
    tc = TrainConfig()
    with pytest.raises(ValueError, match=message):
        replace(tc, **{section: replace(getattr(tc, section), **change)}).validate()


def test_train_help_lists_every_field_once_with_its_default():
    r = subprocess.run([sys.executable, "-m", "dmarl_tools.cli", "train", "--help"], capture_output=True, text=True,
                       env={"COLUMNS": "400", "PATH": ""})
    assert r.returncode == 0, r.stderr
    entries: list[str] = []  # one per option: its flags line and the help lines under it
    for line in r.stdout.split("options:")[1].splitlines():
        if line.strip().startswith("-"):
            entries.append(line.strip())
        elif entries:
            entries[-1] += " " + line.strip()
    from dmarl_core.config import config_leaves
    from dmarl_tools.config_args import flag_name

    flags = [flag_name(TrainConfig, path) for path, *_ in config_leaves(TrainConfig)]
    assert len(flags) > 60 and {"--es-pairs", "--lr", "--es-lr", "--team-sizes", "--reward-case"} <= set(flags)
    for flag in flags:
        rows = [entry for entry in entries if entry.split()[0].rstrip(",") == flag]
        assert len(rows) == 1, (flag, rows)
        assert "(default: " in rows[0], rows[0]


def test_train_flags_reach_the_nested_env_config():
    from dmarl_tools.cli import build_parser
    from dmarl_tools.config_args import config_from_args

    args = build_parser().parse_args(["train", "--case", "2", "--comm-range", "3.5", "--num-agents", "3",
                                      "--obstacle-density", "0.3", "--r-col", "-5", "--lr", "0.001", "--no-masks"])
    tc = config_from_args(TrainConfig, args)
    assert (tc.env.reward_case, tc.env.comm_range, tc.env.num_agents, tc.env.obstacle_density) == (2, 3.5, 3, 0.3)
    assert tc.env.rewards.r_col == -5 and tc.happo.lr == 0.001 and tc.policy.masks is False
