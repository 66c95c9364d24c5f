"""What a frontier-selection model's inputs and outputs are: the sizes of its candidate set, features and choices.

Kept apart from `frontier` (the torch networks and the per-step candidates) so that a model folder can be checked
against them without importing torch (`model_folder.verify_model`, which a launcher runs before any node starts).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from dmarl_core.config import EnvConfig

# The features assume the world of the paper's sensor (EnvConfig's defaults): a model is only loaded into a world
# with the same detection_range and cell_size (model_folder.FRONTIER_FIT_FIELDS), so these follow from them.
SENSE_RADIUS = EnvConfig().sense_pad  # cells; the sensing window a target's unknown count is taken over
SENSE_SIDE = 2 * SENSE_RADIUS + 1  # 5: the paper's 5 x 5 view
WIDE_RADIUS = 3 * SENSE_SIDE // 2  # 7: the 15 x 15 neighbourhood of a target (three sensing windows across)
BLOCK = SENSE_SIDE  # tile side in cells: one candidate per tile, a tile the size of the sensing window
TILE_CANDIDATES = 16  # the nearest tiles offered per step
MAX_CANDIDATES = TILE_CANDIDATES + 1  # K: frontier targets offered per step (the last: the utility pick)
UTILITY_SLOT = TILE_CANDIDATES
DIST_SCALE = 50.0  # cells; distances enter features divided by this (a fixed scale, not the map size)
SIGHT_DECAY = 30.0  # steps; a teammate seen `age` steps ago weighs exp(-age / SIGHT_DECAY)
CLAIM_STEPS = 80  # steps a ghost's claim on an unknown cell lasts (`FrontierMemory`), unless a comm brings news first
COMM_PHASES = 10  # the shared clock modulo this (agents that both choose comm must do so in the same step)
CANDIDATE_FEATURES = 11
CONTEXT_FEATURES = 8 + COMM_PHASES  # ..., the clock's phase (one-hot), a teammate arrived in range
NUM_CHOICES = MAX_CANDIDATES + 2  # K targets, then stay, then comm
STAY_CHOICE, COMM_CHOICE = MAX_CANDIDATES, MAX_CANDIDATES + 1
HOLD_CHOICE = NUM_CHOICES  # not a choice of the actor: the agent keeps going to the target it holds


@dataclass(frozen=True)
class CandidateRules:
    """How a frontier model's agents build their candidates from what they know and how long they hold a target,
    recorded in its config.json (a model keeps its rules when deployed; the defaults are those of a model trained
    before a rule existed)."""

    ghost_steps: int = 0  # > 0: a teammate that left range is simulated this many steps; its cells are left to it
    random_ties: bool = False  # the utility candidate breaks ties at random (the planner's uniform), not lowest index
    mate_windows: bool = False  # the sensing window of a teammate seen in range counts as known to the team
    hold_steps: int = 0  # > 0: a chosen target is kept until reached, no longer a frontier, or this many steps
    # > 0: the heading convention: agent k of a team of n leans towards its own heading (the angle 2 pi k / n),
    # a frontier cell costing up to this many steps of path more the further its bearing turns from it, so that
    # teammates who cannot hear each other spread out by index alone
    heading_cost: float = 0.0

    def __post_init__(self) -> None:
        for name in ("ghost_steps", "hold_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not (math.isfinite(self.heading_cost) and self.heading_cost >= 0):
            raise ValueError(f"heading_cost must be a finite number >= 0, got {self.heading_cost}")

    @classmethod
    def from_meta(cls, meta: dict) -> CandidateRules:
        """The rules a model folder's config.json records (absent keys: the defaults)."""
        return cls(int(meta.get("ghost_steps", 0)), bool(meta.get("random_ties", False)),
                   bool(meta.get("mate_windows", False)), int(meta.get("hold_steps", 0)),
                   float(meta.get("heading_cost", 0.0)))

    def as_meta(self) -> dict:
        meta = asdict(self)
        if not self.heading_cost:
            del meta["heading_cost"]  # as every model trained before the convention records its rules
        return meta


DEFAULT_RULES = CandidateRules()  # the rules of a model that records none
