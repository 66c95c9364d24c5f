"""Where the room between strongest-rule and the team-union oracle lies: five measurements for docs/experiments.md
(issue "Learning that beats every rule"), each against strongest-rule on the same maps and starts.

    .venv/bin/python scripts/oracle_room.py corrected            # the oracle only corrects targets a teammate mapped
    .venv/bin/python scripts/oracle_room.py comm --when target   # comm when a teammate's map would change a target
    .venv/bin/python scripts/oracle_room.py comm --when news --news 50   # ... when it holds >= 50 cells I lack
    .venv/bin/python scripts/oracle_room.py rendezvous --reach 30  # walk to a teammate that mapped my target
    .venv/bin/python scripts/oracle_room.py predict --weight 2 5 10 20   # learn P(mapped) from the union map
    .venv/bin/python scripts/oracle_room.py ghost-rendezvous --threshold 0.6   # walk to a ghost when it pays

`corrected`, `comm` and `rendezvous` are reference bounds that read what no deployed agent has (the union map, maps
of teammates in range); `predict` asks whether an agent's own inputs carry what the first needs: it records, on
the trainers' validation maps, the inputs of every candidate at strongest-rule's decisions (the actor's and
what the agent remembers) and whether the team's union map has that candidate mapped, fits a network on one part,
reports its area under the ROC curve on the next, and runs strongest-rule with `weight` x that learned probability
added to each candidate's utility cost on a third part (and, with --paired, on the --family maps);
`ghost-rendezvous` is the decentralised rendezvous: the same learned probability (fitted on --maps validation
maps) as the trigger, and the agent's own ghost of a teammate as where it walks.

Each runs in strongest-rule's world on the paired maps unless told otherwise: `--family` (an evaluation set of
`dmarl compare`), `--agents`, `--grid-size`, `--comm-range`, `--detection-range` and `--horizon` give another,
as they do to `dmarl compare` (`predict` then records and fits on that world's validation maps)."""

from __future__ import annotations

import argparse

import numpy as np
import torch
from scipy import ndimage

from dmarl_agent.frontier import Candidates, FrontierMemory, choices_to_actions
from dmarl_agent.frontier_layout import COMM_CHOICE, DIST_SCALE, SENSE_SIDE, SIGHT_DECAY, STAY_CHOICE, UTILITY_SLOT
from dmarl_agent.policy import Draws, FrontierDecision, FrontierOptions, FrontierView, carry_out, frontier_options
from dmarl_core.cells import OCCUPIED, UNKNOWN
from dmarl_core.config import EVAL_HORIZON, GAIN_WEIGHT, EnvConfig
from dmarl_sim.baselines import frontier_cells
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import EVAL_SETS, eval_set_maps
from dmarl_tools.cli import add_world_arguments, world_overrides
from dmarl_tools.compare import compare, report
from dmarl_train.named_policies import make_policy, native_config
from dmarl_train.run import validation_maps
from dmarl_train.teacher import STRONGEST_RULE, STRONGEST_RULES, Teacher, TeacherPolicy


def is_frontier(maps: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """(R,) whether cells[r] [y, x] is a frontier cell (free, an unknown 8-neighbour) of maps[r] (R, H, W)."""
    return frontier_cells(maps)[np.arange(len(cells)), cells[:, 0], cells[:, 1]]


def rule_choices(cand: Candidates, comm: np.ndarray) -> np.ndarray:
    """strongest-rule's choices: the utility candidate (stay where there is none), comm where `comm` says."""
    choices = np.where(cand.valid[:, UTILITY_SLOT].numpy(), UTILITY_SLOT, STAY_CHOICE).astype(np.int64)
    choices[comm] = COMM_CHOICE
    return choices


class CommOracle(TeacherPolicy):
    """strongest-rule's targets; comm decided by peeking at the maps of the teammates in range: for each pair in
    range, both choose comm when merging their maps would make either one's target no longer a frontier cell
    ('target'), or when one holds at least `news` known cells the other lacks ('news'). Symmetric in the pair,
    so both sides choose comm in the same step."""

    def __init__(self, cfg: EnvConfig, when: str, news: int):
        super().__init__(Teacher("utility", 0), cfg, name=f"strongest-rule, oracle comm ({when})", seed=0,
                         rules=STRONGEST_RULES)
        self.when, self.news = when, news

    def decide(self, view: FrontierView, draws: Draws) -> FrontierDecision:
        options = frontier_options(self.actor, self.memory, view, draws, self.env.cfg.comm_cells, self.allow_comm)
        choices = rule_choices(options.candidates, options.comm_allowed & self.comm_wanted(view, options.candidates))
        return carry_out(options, choices, self.memory, view, draws)

    def comm_wanted(self, view: FrontierView, cand: Candidates) -> np.ndarray:
        """(M,) bool: the oracle would have the agent communicate now."""
        B, N = self.env.num_worlds, self.env.num_agents
        maps = view.global_map.reshape(B, N, *view.global_map.shape[1:])
        worlds, ks, js = np.nonzero(self.env.within & ~np.eye(N, dtype=bool)[None])
        want = np.zeros((B, N), dtype=bool)
        if len(worlds):
            merged = np.minimum(maps[worlds, ks], maps[worlds, js])  # the cell-wise union of two maps
            if self.when == "target":
                target = cand.cells.numpy()[:, UTILITY_SLOT].reshape(B, N, 2)
                has = cand.valid[:, UTILITY_SLOT].numpy().reshape(B, N)
                pair = ((has[worlds, ks] & ~is_frontier(merged, target[worlds, ks]))
                        | (has[worlds, js] & ~is_frontier(merged, target[worlds, js])))
            else:
                unknown = (merged == UNKNOWN).sum((1, 2))
                lack = np.maximum((maps[worlds, ks] == UNKNOWN).sum((1, 2)), (maps[worlds, js] == UNKNOWN).sum((1, 2)))
                pair = lack - unknown >= self.news
            want[worlds[pair], ks[pair]] = True
        return want.reshape(-1)


def walk_towards(view: FrontierView, rows: np.ndarray, goal: np.ndarray, actions: np.ndarray) -> None:
    """Overwrite actions[rows] with the move that shortens the walk to goal (R, 2) [y, x] over each row's free
    and unknown cells."""
    from dmarl_agent.frontier_scan import wavefront
    from dmarl_core.actions import ACTION_DELTAS, NUM_MOVES

    if not rows.size:
        return
    H, W = view.global_map.shape[1:]
    at_goal = np.zeros((len(rows), H, W), dtype=bool)
    at_goal[np.arange(len(rows)), goal[:, 0], goal[:, 1]] = True
    passable = np.ascontiguousarray(view.global_map[rows] != OCCUPIED)  # free or unknown on its own map
    to_goal = wavefront(passable, at_goal)
    for i, row in enumerate(rows):
        y, x = view.position[row]
        allowed = np.flatnonzero(np.asarray(view.action_mask[row, :NUM_MOVES]).astype(bool))
        if allowed.size == 0:
            continue
        ny = np.clip(y + ACTION_DELTAS[allowed, 0], 0, H - 1)
        nx = np.clip(x + ACTION_DELTAS[allowed, 1], 0, W - 1)
        actions[row] = allowed[to_goal[i, ny, nx].argmin()]


def carry_out_walking(options: FrontierOptions, choices: np.ndarray, memory: FrontierMemory, view: FrontierView,
                      draws: Draws, rows: np.ndarray, goal: np.ndarray) -> FrontierDecision:
    """`policy.carry_out` for strongest-rule's choices (no held targets), except that rows[i] walks towards
    goal[i] (`walk_towards`); the move taken is what the memory records."""
    cand = options.candidates
    actions = choices_to_actions(cand, choices, view.position, view.action_mask, memory.collided(view.position),
                                 draws.move)
    walk_towards(view, rows, goal, actions)
    memory.remember(actions, view.position, (view.global_map == UNKNOWN).reshape(len(view.position), -1).sum(1))
    log_prob = options.log_probs.gather(1, torch.from_numpy(choices)[:, None]).squeeze(1)
    return FrontierDecision(actions, choices, cand, options.mask, log_prob)


class RendezvousOracle(TeacherPolicy):
    """strongest-rule, except that an agent whose target a teammate out of range has already mapped (the union
    map says so) walks towards that teammate (its true cell; the nearest such teammate within `reach` cells,
    over the agent's free and unknown cells) until the two are in range, where comm on arrival (or `comm`'s
    oracle) brings the map. What moving for information could at most be worth, timed by an oracle: the room a
    learned rendezvous has."""

    def __init__(self, cfg: EnvConfig, reach: float, comm: CommOracle | None = None):
        super().__init__(Teacher("utility", 0), cfg, seed=0, rules=STRONGEST_RULES,
                         name=f"strongest-rule, oracle rendezvous within {reach:g} cells"
                              + (f", oracle comm ({comm.when})" if comm else ""))
        self.reach, self.comm = reach, comm

    def decide(self, view: FrontierView, draws: Draws) -> FrontierDecision:
        options = frontier_options(self.actor, self.memory, view, draws, self.env.cfg.comm_cells, self.allow_comm)
        cand = options.candidates
        if self.comm is not None:
            self.comm.env = self.env
        wanted = cand.arrived if self.comm is None else self.comm.comm_wanted(view, cand)
        choices = rule_choices(cand, options.comm_allowed & wanted)
        N = self.env.num_agents
        rows = np.flatnonzero(choices == UTILITY_SLOT)
        target = cand.cells.numpy()[rows, UTILITY_SLOT]
        union = self.env.state()[:, 0]
        mapped = ~is_frontier(union[rows // N], target)
        rows, target = rows[mapped], target[mapped]
        goal = np.full((len(rows), 2), -1)
        for i, (row, cell) in enumerate(zip(rows, target)):
            b, k = divmod(int(row), N)
            best = self.reach
            for j in range(N):
                if j == k or self.env.within[b, k, j]:
                    continue
                merged = np.minimum(view.global_map[row], view.global_map[b * N + j])[None]
                gap = float(np.abs(self.env.pos[b, j] - self.env.pos[b, k]).max())
                if gap <= best and not is_frontier(merged, cell[None])[0]:
                    best, goal[i] = gap, self.env.pos[b, j]
        walk = goal[:, 0] >= 0
        rows, goal = rows[walk], goal[walk]
        return carry_out_walking(options, choices, self.memory, view, draws, rows, goal)


def remembered(cand: Candidates, memory: FrontierMemory) -> np.ndarray:
    """(M, K, 5) what each agent remembers about each of its candidates beyond the actor's inputs: the freshness
    of its latest teammate sighting within 10 and within 20 cells of the candidate, steps since its last comm, its
    clock, and how many cells it saw a teammate on in the last 30 steps."""
    M, K = cand.valid.shape
    cells = cand.cells.numpy()
    fresh = []
    for radius in (10, 20):
        latest = ndimage.maximum_filter(memory.sighted, size=(1, 2 * radius + 1, 2 * radius + 1), mode="nearest")
        at = latest[np.arange(M)[:, None], cells[..., 0], cells[..., 1]]
        fresh.append(np.exp(-(memory.t[:, None] - at) / SIGHT_DECAY))
    per_agent = np.stack([np.minimum(memory.t - memory.last_comm, 200) / 200.0, memory.t / 200.0,
                          (memory.sighted > memory.t[:, None, None] - 30).reshape(M, -1).sum(1) / 100.0], 1)
    return np.concatenate([np.stack(fresh, -1), np.broadcast_to(per_agent[:, None], (M, K, 3))], -1)


def candidate_inputs(cand: Candidates, memory: FrontierMemory) -> np.ndarray:
    """(M, K, 34) float32: each candidate's features, the agent's context, what it remembers (`remembered`)."""
    M, K = cand.valid.shape
    context = np.broadcast_to(cand.context.numpy()[:, None], (M, K, cand.context.shape[1]))
    return np.concatenate([cand.features.numpy(), context, remembered(cand, memory)], -1).astype(np.float32)


class MappedCost(TeacherPolicy):
    """strongest-rule whose target is the candidate of least own-map utility cost (teammates in range closer,
    path length, minus GAIN_WEIGHT x unknown cells in its window, as the utility pick) plus `weight` x the learned
    probability that a teammate has mapped it (`net`, fitted on the union map); comm on arrival. With
    `record=True` it records each valid candidate's inputs and whether the union map has it mapped."""

    def __init__(self, cfg: EnvConfig, net: torch.nn.Module | None = None, weight: float = 0.0,
                 record: bool = False):
        super().__init__(Teacher("utility", 0), cfg, seed=0, rules=STRONGEST_RULES,
                         name=f"strongest-rule + {weight:g} x learned P(mapped)")
        self.net, self.weight, self.record = net, weight, record
        self.rows: list[np.ndarray] = []

    def decide(self, view: FrontierView, draws: Draws) -> FrontierDecision:
        options = frontier_options(self.actor, self.memory, view, draws, self.env.cfg.comm_cells, self.allow_comm)
        cand = options.candidates
        valid = cand.valid.numpy()
        choices = rule_choices(cand, options.comm_allowed & cand.arrived)
        if self.record:
            rows, slots = np.nonzero(valid)
            union = self.env.state()[:, 0][rows // self.env.num_agents]
            mapped = ~is_frontier(union, cand.cells.numpy()[rows, slots])
            inputs = candidate_inputs(cand, self.memory)[rows, slots]
            self.rows.append(np.concatenate([inputs, mapped[:, None]], 1).astype(np.float32))
        elif self.net is not None and self.weight > 0:
            with torch.no_grad():
                p_mapped = torch.sigmoid(self.net(torch.from_numpy(candidate_inputs(cand, self.memory)))).numpy()
            features = cand.features.numpy()
            closer = np.round(features[..., 4] * 3)  # teammates in range closer (capped at 3): first, as the rule
            cost = (closer * 1e6 + features[..., 0] * DIST_SCALE - GAIN_WEIGHT * features[..., 2] * SENSE_SIDE**2
                    + self.weight * p_mapped[..., 0])
            target = np.where(valid, cost, np.inf).argmin(1)
            move = choices != COMM_CHOICE
            choices[move] = np.where(valid.any(1), target, STAY_CHOICE)[move]
        return carry_out(options, choices, self.memory, view, draws)


class GhostRendezvous(TeacherPolicy):
    """The decentralised rendezvous: strongest-rule, except that an agent whose utility target is likely mapped by
    a teammate walks towards the nearest of its ghosts (where it simulates a teammate that left its range) within
    `reach` cells, until the ghost is dropped (in range, or older than strongest-rule's ghost_steps), where comm
    on arrival brings the teammate's map if the teammate is there. 'likely mapped': the learned P(mapped) of
    `net` (the agent's own inputs) above `threshold`; or, with `net` None, the union map (the oracle's trigger,
    so that the ghost's destination is measured alone)."""

    def __init__(self, cfg: EnvConfig, reach: float, net: torch.nn.Module | None = None, threshold: float = 0.5):
        trigger = f"P(mapped) > {threshold:g}" if net is not None else "the union map's trigger"
        super().__init__(Teacher("utility", 0), cfg, seed=0, rules=STRONGEST_RULES,
                         name=f"strongest-rule, rendezvous with a ghost within {reach:g} cells ({trigger})")
        self.reach, self.net, self.threshold = reach, net, threshold

    def decide(self, view: FrontierView, draws: Draws) -> FrontierDecision:
        options = frontier_options(self.actor, self.memory, view, draws, self.env.cfg.comm_cells, self.allow_comm)
        cand = options.candidates
        choices = rule_choices(cand, options.comm_allowed & cand.arrived)
        rows = np.flatnonzero(choices == UTILITY_SLOT)
        if self.net is None:
            union = self.env.state()[:, 0]
            likely = ~is_frontier(union[rows // self.env.num_agents], cand.cells.numpy()[rows, UTILITY_SLOT])
        else:
            with torch.no_grad():
                inputs = torch.from_numpy(candidate_inputs(cand, self.memory)[rows, UTILITY_SLOT])
                likely = torch.sigmoid(self.net(inputs)).numpy()[:, 0] > self.threshold
        rows = rows[likely]
        ghosts = self.memory.ghosts[rows]
        gap = np.abs(ghosts[..., :2] - view.position[rows, None, :]).max(-1).astype(float)
        gap[(ghosts[..., 2] < 0) | (gap > self.reach)] = np.inf
        nearest = gap.argmin(1)
        walk = np.isfinite(gap[np.arange(len(rows)), nearest])
        rows, goal = rows[walk], ghosts[walk, nearest[walk], :2]
        return carry_out_walking(options, choices, self.memory, view, draws, rows, goal)


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """The area under the ROC curve (the Mann-Whitney statistic; ties broken by order)."""
    rank = np.empty(len(score))
    rank[np.argsort(score, kind="stable")] = np.arange(1, len(score) + 1)
    pos = label > 0.5
    return float((rank[pos].sum() - pos.sum() * (pos.sum() + 1) / 2) / (pos.sum() * (~pos).sum()))


def fit_mapped(data: np.ndarray, hidden: int = 64, epochs: int = 6, seed: int = 0) -> torch.nn.Module:
    """A two-layer network from a candidate's inputs (data[:, :-1], standardised inside) to the logit of
    P(mapped) (data[:, -1]), by binary cross-entropy."""
    torch.manual_seed(seed)
    x, y = torch.from_numpy(data[:, :-1]), torch.from_numpy(data[:, -1])
    mean, std = x.mean(0), x.std(0) + 1e-6

    class Standardise(torch.nn.Module):
        def forward(self, v: torch.Tensor) -> torch.Tensor:
            return (v - mean) / std

    net = torch.nn.Sequential(Standardise(), torch.nn.Linear(x.shape[1], hidden), torch.nn.ReLU(),
                              torch.nn.Linear(hidden, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, 1))
    optim = torch.optim.Adam(net.parameters(), 1e-3)
    for _epoch in range(epochs):
        order = torch.randperm(len(x))
        for i in range(0, len(x), 1024):
            batch = order[i : i + 1024]
            loss = torch.nn.functional.binary_cross_entropy_with_logits(net(x[batch]).squeeze(1), y[batch])
            optim.zero_grad()
            loss.backward()
            optim.step()
    return net


def recorded_candidates(cfg: EnvConfig, cases: list) -> np.ndarray:
    """(R, 35) every valid candidate's inputs at strongest-rule's decisions on `cases`, with whether the union
    map has it mapped (last column)."""
    recorder = MappedCost(cfg, record=True)
    evaluate(recorder, cfg, cases, record=None)
    return np.concatenate(recorder.rows)


def ghost_rendezvous(cfg: EnvConfig, maps: int, reach: float, thresholds: list[float], family: str,
                     family_maps: int) -> None:
    """Fit P(mapped) on `maps` validation maps of `cfg`'s world, then `GhostRendezvous` at each threshold (and
    with the union map's trigger) against strongest-rule on `family_maps` maps of `family`."""
    net = fit_mapped(recorded_candidates(cfg, validation_maps(cfg, maps)))
    cases = eval_set_maps(family, family_maps, cfg)
    for policy in [GhostRendezvous(cfg, reach)] + [GhostRendezvous(cfg, reach, net, t) for t in thresholds]:
        reference, _ = make_policy(STRONGEST_RULE, 0, "random", cfg)
        print(report(compare(policy, reference, cfg, cases)))


def predict(cfg: EnvConfig, maps: int, weights: list[float], family: str | None, family_maps: int = 100) -> None:
    """Fit P(mapped) on `maps` validation maps of `cfg`'s world, its AUC on the next `maps`, then the cost policy
    at each weight against strongest-rule on the `maps` validation maps after those (and on `family_maps` maps of
    the evaluation set `family` where given)."""
    cases = validation_maps(cfg, 3 * maps)
    fit, test = (recorded_candidates(cfg, part) for part in (cases[:maps], cases[maps : 2 * maps]))
    net = fit_mapped(fit)
    with torch.no_grad():
        p = torch.sigmoid(net(torch.from_numpy(test[:, :-1]))).numpy()[:, 0]
    calls = p > 0.5
    print(f"P(mapped) fitted on {len(fit)} candidates ({maps} validation maps), tested on {len(test)} (the next "
          f"{maps}); mapped: {fit[:, -1].mean():.3f} / {test[:, -1].mean():.3f}; AUC {roc_auc(p, test[:, -1]):.3f}; "
          f"'mapped' called on {calls.mean():.3f}, right on {test[calls, -1].mean():.2f} of them")
    for weight in weights:
        sets = [("validation maps", cases[2 * maps :])]
        if family is not None:
            sets.append((f"{family} maps", eval_set_maps(family, family_maps, cfg)))
        for name, part in sets:
            reference, _ = make_policy(STRONGEST_RULE, 0, "random", cfg)
            print(f"weight {weight:g}, {name}:")
            print(report(compare(MappedCost(cfg, net, weight), reference, cfg, part)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("corrected", "comm", "rendezvous", "predict", "ghost-rendezvous"),
                        help="the measurement")
    parser.add_argument("--reach", type=float, default=30.0,
                        help="rendezvous: how far (cells, Chebyshev) an agent walks to a teammate that mapped its "
                        "target")
    parser.add_argument("--oracle-comm", action="store_true",
                        help="rendezvous: comm by the oracle of `comm` (--when, --news) instead of on arrival")
    parser.add_argument("--when", choices=("target", "news"), default="target", help="comm: the oracle's rule")
    parser.add_argument("--news", type=int, default=50, help="comm --when news: cells a teammate holds that I lack")
    parser.add_argument("--maps", type=int, default=100,
                        help="paired maps (corrected, comm, rendezvous), or validation maps per part (predict, "
                        "ghost-rendezvous)")
    parser.add_argument("--threshold", type=float, nargs="*", default=[0.6],
                        help="ghost-rendezvous: the learned P(mapped) of the target above which the agent walks")
    parser.add_argument("--weight", type=float, nargs="*", default=[5.0],
                        help="predict: the cost of a certainly mapped candidate, cells of path (one run each)")
    parser.add_argument("--paired", action="store_true",
                        help="predict: the cost policy on the --family maps too")
    parser.add_argument("--paired-maps", type=int, default=100,
                        help="predict --paired, ghost-rendezvous: how many --family maps")
    parser.add_argument("--family", choices=tuple(EVAL_SETS), default="paired",
                        help="the evaluation set whose maps the measurement runs on, and whose world it is")
    parser.add_argument("--agents", type=int, default=None, help="team size (default: strongest-rule's world)")
    parser.add_argument("--grid-size", type=int, default=None, help="map side in cells")
    add_world_arguments(parser)
    parser.add_argument("--horizon", type=int, default=EVAL_HORIZON, help="steps before a run counts failed")
    args = parser.parse_args()
    if min(args.maps, args.paired_maps, args.news, args.horizon, args.agents or 1, args.grid_size or 1) < 1:
        parser.error("--maps, --paired-maps, --news, --horizon, --agents and --grid-size must be >= 1")
    world = native_config(STRONGEST_RULE).replace(**EVAL_SETS[args.family][0], **world_overrides(args))
    reference, cfg = make_policy(STRONGEST_RULE, 0, "random", world)
    cfg = cfg.replace(horizon=args.horizon)
    if args.what == "predict":
        predict(cfg, args.maps, args.weight, args.family if args.paired else None, args.paired_maps)
        return
    if args.what == "ghost-rendezvous":
        if not all(0.0 < t < 1.0 for t in args.threshold):
            parser.error(f"--threshold must lie in (0, 1), got {args.threshold}")
        ghost_rendezvous(cfg, args.maps, args.reach, args.threshold, args.family, args.paired_maps)
        return
    if args.what == "corrected":
        policy: TeacherPolicy = TeacherPolicy(Teacher("oracle-corrected", 0), cfg, seed=0, rules=STRONGEST_RULES,
                                              name="strongest-rule, oracle-corrected targets")
    elif args.what == "rendezvous":
        policy = RendezvousOracle(cfg, args.reach, CommOracle(cfg, args.when, args.news) if args.oracle_comm else None)
    else:
        policy = CommOracle(cfg, args.when, args.news)
    print(report(compare(policy, reference, cfg, eval_set_maps(args.family, args.maps, cfg))))


if __name__ == "__main__":
    main()
