"""Every random stream of the project, named in one place.

Each stream is a numpy SeedSequence whose entropy is a list of words: a namespace word where the stream must
never meet another, then the indices that pick one draw. The entropies below are frozen: the shipped test maps,
the evaluation sets of docs/results.md, the shipped models' training runs and every recorded deployment were
drawn from them, so changing one changes a published figure. A new stream gets a new name here.

| stream | entropy | used by |
| --- | --- | --- |
| test map i | [TEST_MAPS, i] | `testmaps.make_testset` (frozen into map files) |
| evaluation set s, map i | [EVAL_SETS, EVAL_SET_IDS[s], i] | `testmaps.eval_set_maps` |
| starts on map file i of a folder | [seed, i] | `dmarl eval --maps-dir`, the simulator's `map` (i = 0) |
| generated map from a seed | seed | the simulator's `map_seed`, `dmarl maps generate` |
| training maps of an iteration | [seed, iteration] | both trainers, `dmarl reward-check` |
| validation map i | [VALIDATION, i] | both trainers' `eval/…` metrics |
| an iteration's rollout choices | [seed, iteration, 1] | `iteration_generators` (torch) |
| an iteration's minibatch order | [seed, iteration, 2] | `iteration_generators` (torch's global generator) |
| an iteration's agent order | [seed, iteration, 3] | HAPPO's sequential update |
| an iteration's team and map size | [seed, iteration, 4] | the frontier trainer |
| agent k's choices in world b | [seed, b, k] | every policy; the deployed agent k is world 0 |
| agent k's lossy radio | [seed, 7, k] | the agent node's `drop_rate` |
| a BatchEnv world drawn without a map | seed b (one per world), or SeedSequence(seed).spawn(B)[b] | `BatchEnv.reset` |
| a baseline's tie-breaks and random moves | seed | `baselines.Baseline` |
| the bootstrap resamples of a paired comparison | [BOOTSTRAP, seed] | `dmarl compare` |
"""

from __future__ import annotations

import numpy as np

TEST_MAPS = 0x7E57_0001  # namespace of the held-out test maps
EVAL_SETS = 0xFA11_0001  # namespace of the generated evaluation sets
VALIDATION = 0x0A11_DA7E  # namespace of the trainers' validation maps: neither test nor training maps

# An evaluation set's maps are seeded by its name through this table, so adding a set changes no other set's
# maps. The ids are the positions the sets had when their maps were first drawn; a new set takes a new id.
EVAL_SET_IDS = {"dense": 0, "clustered": 1, "rooms": 2, "rect": 3, "paired": 4}

ROLLOUT, MINIBATCH, AGENT_ORDER, TRAIN_SETTING = 1, 2, 3, 4  # the per-iteration streams of a training run
RADIO_DROPS = 7  # second word of an agent's lossy-radio stream
BOOTSTRAP = 0xB007_0001  # namespace of the bootstrap resamples of `dmarl compare`


def _rng(*words: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(w) for w in words]))


def heldout_map_rng(index: int) -> np.random.Generator:
    """Map and starts of held-out test map `index`."""
    return _rng(TEST_MAPS, index)


def eval_set_rng(name: str, index: int) -> np.random.Generator:
    """Map and starts of map `index` of evaluation set `name`."""
    if name not in EVAL_SET_IDS:
        raise ValueError(f"evaluation set {name!r} has no stream id in seeds.EVAL_SET_IDS")
    return _rng(EVAL_SETS, EVAL_SET_IDS[name], index)


def map_file_starts_rng(seed: int, index: int) -> np.random.Generator:
    """Start cells on the `index`-th map file of a folder (a single map file is index 0)."""
    return _rng(seed, index)


def generated_map_rng(seed: int) -> np.random.Generator:
    """A map (and its starts) generated from a user's seed."""
    return np.random.default_rng(seed)


def training_maps_rng(seed: int, iteration: int) -> np.random.Generator:
    """The fresh maps and starts of one training iteration."""
    return _rng(seed, iteration)


def validation_map_rng(index: int) -> np.random.Generator:
    return _rng(VALIDATION, index)


def iteration_seed(seed: int, iteration: int, stream: int) -> int:
    """One 32-bit seed of a per-iteration stream (ROLLOUT, MINIBATCH): for torch generators."""
    return int(np.random.SeedSequence([seed, iteration, stream]).generate_state(1)[0])


def iteration_rng(seed: int, iteration: int, stream: int) -> np.random.Generator:
    """A per-iteration numpy stream (AGENT_ORDER, TRAIN_SETTING)."""
    return np.random.default_rng([seed, iteration, stream])


def world_rngs(seed: int | list[int], count: int) -> list[np.random.Generator]:
    """The streams of `count` BatchEnv worlds: one per seed of a list, or `count` children of one seed (the
    PettingZoo env's world under `reset(seed=s)` is `world_rngs([s], 1)[0]`)."""
    if isinstance(seed, (list, tuple, np.ndarray)):
        return [np.random.default_rng(int(s)) for s in seed]
    return [np.random.default_rng(c) for c in np.random.SeedSequence(int(seed)).spawn(count)]


def baseline_rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def agent_rng(seed: int, world: int, agent: int) -> np.random.Generator:
    """Agent `agent`'s choices in world `world` (a deployed agent is world 0)."""
    return np.random.default_rng([seed, world, agent])


def bootstrap_rng(seed: int) -> np.random.Generator:
    return _rng(BOOTSTRAP, seed)


def radio_drop_rng(seed: int, agent: int) -> np.random.Generator:
    return np.random.default_rng([seed, RADIO_DROPS, agent])
