"""Shipped models evaluate to their eval.json, map for map (behaviour kept across every change): here one model of
each code path (the paper's primitive actions: case4; frontier selection: case5_mates, the main job's model),
within the suite's time; `scripts/check_shipped_evals.py` checks every model."""

from pathlib import Path

import pytest

from dmarl_tools.check_models import check, shipped_models

ROOT = Path(__file__).resolve().parents[1]
MODELS = shipped_models(ROOT / "models")
CHECKED = [m for m in MODELS if m.name in ("case4", "case5_mates")]


def test_the_shipped_models_are_the_paper_cases_and_one_frontier_family():
    names = {m.name for m in MODELS}
    assert {"case1", "case2", "case3", "case4", "case5_mates", "case5_mates_seed1", "case5_mates_seed2"} <= names
    assert not [n for n in names if n.startswith(("case4_frontier", "case5_frontier", "case5_ghosts"))]


@pytest.mark.parametrize("model", CHECKED, ids=[m.name for m in CHECKED])
def test_a_shipped_model_evaluates_to_its_eval_json(model):
    # case4 (primitive actions, 3x slower per map) on its first 8 maps; the main job's model on all 25
    assert check(model, log=lambda _line: None, maps=8 if model.name == "case4" else None) == []
