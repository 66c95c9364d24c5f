"""What a frontier agent assumes about teammates it sees (the cells their sensing windows covered, their arrival in
range) and no longer sees (ghosts and their claims), and how its utility candidate breaks ties: the rules
themselves (`CandidateRules`), and that the deployed brain follows them step for step."""

import json
from dataclasses import replace

import numpy as np
import pytest

from dmarl_agent.frontier import UTILITY_SLOT, FrontierMemory, candidates
from dmarl_agent.frontier_layout import CLAIM_STEPS, CONTEXT_FEATURES, CandidateRules
from dmarl_agent.policy import FrontierPolicy, load_policy
from dmarl_core.actions import COMM, STAY
from dmarl_core.cells import AGENT_IN_RANGE, FREE, UNKNOWN
from dmarl_core.config import EnvConfig
from dmarl_sim.baselines import GAIN_WEIGHT, GridGraph
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.testmaps import eval_set_maps
from dmarl_train.train_config import FrontierConfig, HappoConfig, PolicyConfig, RunConfig, TrainConfig
from dmarl_train.train_frontier import train_frontier as train

SIZE = 30


def open_room() -> np.ndarray:
    """A 30 x 30 map known free in rows 10-19 and columns 0-19, unknown elsewhere."""
    grid = np.full((1, SIZE, SIZE), UNKNOWN, dtype=np.int8)
    grid[0, 10:20, :20] = FREE
    return grid


def trans_with(*cells: tuple[int, int]) -> np.ndarray:
    trans = np.zeros((1, SIZE, SIZE), dtype=np.int8)
    for y, x in cells:
        trans[0, y, x] = AGENT_IN_RANGE
    return trans


def decide_step(grid, trans, position, memory, **kw):
    c = candidates(grid, trans, position, memory, np.zeros(1, bool), 10.0, **kw)
    memory.remember(np.array([STAY]), position, (grid == UNKNOWN).reshape(1, -1).sum(1))
    return c


def test_a_teammate_that_leaves_range_becomes_a_ghost_whose_claims_the_candidates_leave_out():
    grid, me = open_room(), np.array([[15, 1]])
    memory = FrontierMemory(1, SIZE, SIZE, CandidateRules(ghost_steps=12))
    decide_step(grid, trans_with((15, 2), (15, 12)), np.array([[15, 2]]), memory)  # in range: 10 cells
    assert not (memory.ghosts[..., 2] >= 0).any(), "a teammate in range is no ghost"
    claimed_seen = []
    for _ in range(8):  # then it is out of sight: a ghost where it was last seen walks on for it
        c = decide_step(grid, trans_with((15, 1)), me, memory)  # both moved apart: it is out of range
        live = memory.ghosts[0][memory.ghosts[0, :, 2] >= 0]
        assert len(live) == 1 and live[0, 2] == 1, "one ghost, born the step the teammate was gone"
        claimed = memory.claimed_at[0] > memory.t[0] - CLAIM_STEPS
        assert not (claimed & (grid[0] != UNKNOWN)).any(), "a ghost claims unknown cells only"
        assert not (c.unknown[0] & claimed).any(), "claimed cells are not the agent's to explore"
        claimed_seen.append(int(claimed.sum()))
    assert claimed_seen[-1] > 0 and claimed_seen == sorted(claimed_seen), "the claims grow as the ghost walks"
    ys, xs = np.nonzero(claimed)
    assert np.maximum(np.abs(ys - 15), np.abs(xs - 12)).max() <= 8 + 2, "within its walk and sensing window"
    pick = tuple(c.cells[0, UTILITY_SLOT].tolist())
    window = c.unknown[0, max(pick[0] - 1, 0):pick[0] + 2, max(pick[1] - 1, 0):pick[1] + 2]
    assert window.any(), "the utility pick borders an unclaimed unknown cell"

    # a comm that brought cells: the claims go (the maps now say what the team knows), the ghost stays
    memory.last_action[:] = COMM
    memory.unknown_at_comm[:] = int((grid == UNKNOWN).sum()) + 5
    decide_step(grid, trans_with((15, 1)), me, memory)
    assert (memory.claimed_at[0] >= memory.t[0] - 1).sum() <= 25, "only the ghost's step after the comm claims"
    for _ in range(12):
        decide_step(grid, trans_with((15, 1)), me, memory)
    assert not (memory.ghosts[..., 2] >= 0).any(), "a ghost lasts ghost_steps steps"


def test_a_ghost_that_would_be_in_range_is_dropped():
    grid, me = open_room(), np.array([[15, 8]])
    memory = FrontierMemory(1, SIZE, SIZE, CandidateRules(ghost_steps=30))
    decide_step(grid, trans_with((15, 8), (15, 17)), me, memory)
    decide_step(grid, trans_with((15, 8)), me, memory)  # gone from sight while 9 cells away: it would be seen
    assert not (memory.ghosts[..., 2] >= 0).any()
    with pytest.raises(ValueError, match="ghost_steps must be >= 0"):
        CandidateRules(ghost_steps=-1)


def test_random_ties_draw_among_the_cells_tied_for_the_utility_and_old_models_keep_the_lowest_index():
    grid = np.full((1, SIZE, SIZE), UNKNOWN, dtype=np.int8)
    grid[0, 10:21, 10:21] = FREE  # a known square in the unknown: its rim cells tie in pairs and more
    me = np.array([[15, 15]])
    d, _ = GridGraph(SIZE, SIZE).distances(grid[0], np.array([15 * SIZE + 15]))
    unknown = grid[0] == UNKNOWN
    keys = {}
    for y, x in np.ndindex(SIZE, SIZE):
        if grid[0, y, x] == FREE and unknown[max(0, y - 1):y + 2, max(0, x - 1):x + 2].any():
            keys[y, x] = d[0, y * SIZE + x] - GAIN_WEIGHT * unknown[max(0, y - 2):y + 3, max(0, x - 2):x + 3].sum()
    best = min(keys.values())
    tied = sorted(cell for cell, key in keys.items() if key == best)  # row-major
    assert len(tied) == 4, "the four corners of the square"

    def pick(u: float, random_ties: bool) -> tuple[int, int]:
        memory = FrontierMemory(1, SIZE, SIZE, CandidateRules(random_ties=random_ties))
        c = candidates(grid, trans_with((15, 15)), me, memory, np.zeros(1, bool), 10.0, np.array([u]))
        return tuple(c.cells[0, UTILITY_SLOT].tolist())

    assert [pick(u, True) for u in (0.0, 0.3, 0.6, 0.99)] == tied
    assert {pick(u, False) for u in (0.0, 0.6, 0.99)} == {tied[0]}, "without random ties: the lowest index"


def test_the_windows_of_teammates_seen_in_range_are_left_to_them_and_remembered():
    grid, me = open_room(), np.array([[15, 5]])
    memory = FrontierMemory(1, SIZE, SIZE, CandidateRules(mate_windows=True))
    plain = decide_step(grid, trans_with((15, 5), (11, 18)), me, FrontierMemory(1, SIZE, SIZE))
    c = decide_step(grid, trans_with((15, 5), (11, 18)), me, memory)  # a teammate near the room's top right corner
    window = np.zeros((SIZE, SIZE), dtype=bool)
    window[9:14, 16:21] = True
    assert (plain.unknown[0] & window).sum() == 5 + 4, "row 9 and column 20 of its window are unknown to me"
    assert not (c.unknown[0] & window).any(), "the cells its window covers are known to the team"
    assert (c.unknown[0] == (plain.unknown[0] & ~window)).all(), "and no other cell"
    assert not (c.valid[0] & (c.cells[0, :, 0] <= 10) & (c.cells[0, :, 1] >= 17)).any(), "no target beside them"
    c = decide_step(grid, trans_with((15, 5)), me, memory)  # it left range: what it sensed stays the team's
    assert not (c.unknown[0] & window).any()
    shut = grid.copy()
    held = FrontierMemory(1, SIZE, SIZE, CandidateRules(mate_windows=True))
    shut[0, 10:20, :] = FREE  # a band across the map
    held.mate_sensed[0] = shut[0] == UNKNOWN  # every unknown cell is in a teammate's windows
    c = decide_step(shut, trans_with((15, 5)), me, held)
    assert c.valid[0].any(), "where teammates hold every frontier, the agent goes on with all of them"


def test_a_teammate_arriving_in_range_is_an_input_both_agents_see_and_the_teacher_comms_on_it():
    from dmarl_agent.frontier import FrontierActor
    from dmarl_agent.policy import Draws, FrontierView
    from dmarl_train.teacher import Teacher

    grid = open_room()
    memory = FrontierMemory(2, SIZE, SIZE)
    me = np.array([[15, 2], [15, 10]])
    far, near = np.zeros((2, SIZE, SIZE), np.int8), np.zeros((2, SIZE, SIZE), np.int8)
    near[0, 15, 10] = near[1, 15, 2] = AGENT_IN_RANGE  # each sees the other
    arrived = []
    for trans in (far, near, near, far, near):
        c = candidates(np.repeat(grid, 2, 0), trans, me, memory, np.ones(2, bool), 10.0)
        arrived.append(c.arrived.tolist())
        assert (c.context[:, CONTEXT_FEATURES - 1].numpy() == c.arrived).all(), "the actor's last context input"
    assert arrived == [[False, False], [True, True], [False, False], [False, False], [True, True]]

    mask = np.ones((2, 10), dtype=bool)
    teacher = FrontierMemory(2, SIZE, SIZE)
    comms = []
    for trans in (far, near, near):
        view = FrontierView(np.repeat(grid, 2, 0), trans, me, mask)
        d = Teacher("utility", comm_period=0).act(FrontierActor(16), teacher, view, Draws(None, np.zeros(2)), 10.0)
        comms.append((d.actions == COMM).tolist())
    assert comms == [[False, False], [True, True], [False, False]], "comm on arrival only"
    with pytest.raises(ValueError, match="--teacher-comm-period must be 0"):
        TrainConfig(policy=PolicyConfig(action_space="frontier"),
                    frontier=FrontierConfig(teacher_comm_period=-1)).validate()


def brains_decide_as_evaluation(actor, cfg: EnvConfig, case, rules: CandidateRules) -> int:
    """Run one map with the batch policy and, beside it, one deployed brain per agent (what the agent node runs),
    asserting that they decide the same at every step; returns how many ghost-steps the team's memory held."""
    from dmarl_agent.agent_node import AgentBrain

    policy = FrontierPolicy(actor, cfg, mode="greedy", rules=rules)
    env = BatchEnv(cfg, 1, autoreset=False)
    obs = env.reset(maps=[case.grid], starts=[case.starts])
    policy.reset(env)
    brains = [AgentBrain(FrontierPolicy(actor, cfg, mode="greedy", rules=rules), k) for k in range(cfg.num_agents)]
    ghosts_seen = 0
    for _ in range(cfg.horizon):
        mine = []
        for k, brain in enumerate(brains):
            maps = obs.maps[0, k]
            brain.observe(maps[0], maps[2], tuple(obs.position[0, k]))
            brain.merge(maps[1])  # what the radio brought (the env's global map holds every merge)
            brain.note_position()
            mine.append(brain.decide())
        actions = policy.act(obs)
        assert mine == actions[0].tolist(), "the deployed brains decide as evaluation does"
        ghosts_seen += int((policy.memory.ghosts[..., 2] >= 0).sum())
        obs, _, term, trunc, _ = env.step(actions)
        if term[0] or trunc[0]:
            break
    return ghosts_seen


def test_the_heading_convention_sends_two_agents_on_one_cell_apart():
    """Two agents on one cell of a known corridor with unknown cells on both sides: by the utility alone both take
    the same neighbour (the lowest index of the tie); with the heading convention agent 0 of 2 (heading +x) goes
    east and agent 1 (heading -x) west. Without the agents' indices the convention is refused by name."""
    grid = np.full((2, SIZE, SIZE), UNKNOWN, dtype=np.int8)
    grid[:, 15, 5:25] = FREE
    position = np.array([[15, 15], [15, 15]])
    picks = {}
    for cost in (0.0, 4.0):
        memory = FrontierMemory(2, SIZE, SIZE, CandidateRules(heading_cost=cost))
        memory.assign_headings(np.arange(2), 2)
        c = candidates(grid, np.zeros_like(grid), position, memory, np.zeros(2, bool), 10.0)
        picks[cost] = c.cells[:, UTILITY_SLOT].numpy()
    assert (picks[0.0][0] == picks[0.0][1]).all()
    assert picks[4.0][0, 1] > 15 > picks[4.0][1, 1], picks[4.0]
    unassigned = FrontierMemory(2, SIZE, SIZE, CandidateRules(heading_cost=4.0))
    with pytest.raises(ValueError, match="needs each agent's index: FrontierMemory.assign_headings"):
        candidates(grid, np.zeros_like(grid), position, unassigned, np.zeros(2, bool), 10.0)
    with pytest.raises(ValueError, match="heading_cost must be a finite number >= 0, got -1"):
        CandidateRules(heading_cost=-1)
    assert "heading_cost" not in CandidateRules().as_meta()  # the rules every older model records
    assert CandidateRules.from_meta(CandidateRules(heading_cost=4.0).as_meta()).heading_cost == 4.0


def test_a_model_with_its_candidate_rules_records_them_and_the_deployed_brains_decide_as_evaluation(tmp_path):

    tc = TrainConfig(env=EnvConfig(grid_size=16, horizon=40),
                     policy=PolicyConfig(action_space='frontier', hidden=16),
                     frontier=FrontierConfig(team_sizes=(3,), imitation_iterations=1, ghost_steps=6, random_ties=True,
                                             mate_windows=True, teacher_comm_period=0),
                     run=RunConfig(total_steps=2 * 4 * 40 * 3, num_worlds=4, eval_interval=10, eval_maps=1,
                                   eval_horizon=40, checkpoint_interval=1, out=str(tmp_path / 'm'),
                                   log_tensorboard=False, threads=1, eval_at_end=False),
                     happo=HappoConfig(epochs=1))
    train(tc, log=lambda *_: None)
    meta = json.loads((tmp_path / "m" / "config.json").read_text())
    assert (meta["ghost_steps"], meta["random_ties"], meta["mate_windows"]) == (6, True, True)
    assert meta["layout"]["context"] == CONTEXT_FEATURES
    loaded = load_policy(tmp_path / "m")
    rules = CandidateRules(ghost_steps=6, random_ties=True, mate_windows=True)
    assert loaded.rules == rules

    cfg = EnvConfig(num_agents=3, grid_size=30, horizon=120)
    case = eval_set_maps("rect", 1, cfg)[0]
    ghosts_seen = brains_decide_as_evaluation(loaded.actor, cfg, case, rules)
    assert ghosts_seen > 0, "the run had teammates out of range"
    # with the heading convention added, each deployed brain takes its own agent's heading as evaluation does
    assert brains_decide_as_evaluation(loaded.actor, cfg, case, replace(rules, heading_cost=4.0)) > 0
    with pytest.raises(ValueError, match="--ghost-steps needs --action-space frontier"):
        TrainConfig(frontier=FrontierConfig(ghost_steps=4)).validate()
    with pytest.raises(ValueError, match="--random-ties needs --action-space frontier"):
        TrainConfig(frontier=FrontierConfig(random_ties=True)).validate()
    with pytest.raises(ValueError, match="--mate-windows needs --action-space frontier"):
        TrainConfig(frontier=FrontierConfig(mate_windows=True)).validate()
    with pytest.raises(ValueError, match="--heading-cost needs --action-space frontier"):
        TrainConfig(frontier=FrontierConfig(heading_cost=4.0)).validate()
    with pytest.raises(ValueError, match="--heading-cost must be a finite number >= 0, got nan"):
        TrainConfig(policy=PolicyConfig(action_space="frontier"),
                    frontier=FrontierConfig(heading_cost=float("nan"))).validate()
    assert TrainConfig(frontier=FrontierConfig(heading_cost=4.0)).candidate_rules().heading_cost == 4.0
