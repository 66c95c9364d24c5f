"""The measurements of `scripts/oracle_room.py` (where the room between strongest-rule and the team-union oracle
lies) and `scripts/heading_sweep.py` run against strongest-rule on real maps and report a paired comparison; an
oracle teacher says what it lacks."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dmarl_train.teacher import union_of

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("args", [
    ["rendezvous", "--reach", "15", "--oracle-comm", "--when", "news", "--news", "20"],
    ["comm", "--when", "target"],
    ["corrected", "--family", "rooms", "--agents", "6", "--comm-range", "2.5"],
    ["predict", "--weight", "5", "--paired", "--paired-maps", "2"],
    ["ghost-rendezvous", "--threshold", "0.5", "--paired-maps", "2", "--family", "rooms", "--agents", "6",
     "--comm-range", "2.5"],
])
def test_an_oracle_of_the_room_runs_against_strongest_rule(args):
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "oracle_room.py"), *args, "--maps", "2"],
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    agents = args[args.index("--agents") + 1] if "--agents" in args else "4"
    assert f"2 maps, {agents} agents, 50 x 50" in out.stdout and "strongest-rule: " in out.stdout
    assert "ratio " in out.stdout and "maps better / equal / worse" in out.stdout


def test_bad_measurement_settings_are_named():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "oracle_room.py"), "corrected", "--maps", "0"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "--maps, --paired-maps, --news, --horizon, --agents and --grid-size must be >= 1" in out.stderr
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "oracle_room.py"), "ghost-rendezvous",
                          "--threshold", "1.5"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--threshold must lie in (0, 1), got [1.5]" in out.stderr


def test_an_oracle_teacher_in_worlds_without_the_teams_state_says_so():
    class Robots:  # what a deployed agent has: cells, no team map
        pos = np.zeros((1, 2, 2), dtype=np.int64)

    with pytest.raises(TypeError, match="an oracle teacher needs worlds with the team's state"):
        union_of(Robots())  # type: ignore[arg-type]


def test_the_heading_sweep_runs_against_strongest_rule_and_refuses_a_bad_cost():
    script = str(ROOT / "scripts" / "heading_sweep.py")
    out = subprocess.run([sys.executable, script, "--cost", "4", "--maps", "2", "--agents", "6"],
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "2 maps, 6 agents, 50 x 50" in out.stdout and "strongest-rule + heading_cost 4: " in out.stdout
    assert "ratio " in out.stdout and "maps better / equal / worse" in out.stdout
    out = subprocess.run([sys.executable, script, "--cost", "0"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--cost values must be > 0, got [0.0]" in out.stderr
