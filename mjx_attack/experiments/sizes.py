"""The sizes every experiment unit runs at, and the attack strengths and methods the paper compares.

One size type for the reproduction, the audit and any other workflow built on
:mod:`mjx_attack.experiments.units`: a :class:`RobotScale` per robot (every workflow's cpu and paper presets
are :data:`mjx_attack.presets.PRESETS`).
"""

from __future__ import annotations

import dataclasses

EPSILONS = (0.1, 0.2, 0.3, 0.4, 0.5)  # the paper's Figs. 5-6 (ε = 0 is the unattacked policy)
COMPARE_EPSILON = 0.5
COMPARE_METHODS = ("random", "de", "fd")


@dataclasses.dataclass(frozen=True)
class RobotScale:
  """Sizes of one robot's reproduction.

  Attributes:
    population: DE's NP (random search scores 2·NP per generation, the same cost).
    rollouts: M, rollouts per candidate inside the searches (paper: 100).
    horizon: T (paper: 1000).
    sweep_max_generations: cap on the DE generations of the ε sweep.
    stall_window, stall_tolerance: the sweep stops once, in every ε lane, the
      best fitness has improved by less than ``stall_tolerance`` × |unattacked
      in-search return| over the last ``stall_window`` generations.
    compare_env_steps: env steps (candidates × M × T) each of random search,
      DE and FD may spend in the method comparison (equal budgets).
    rescore_rollouts: fresh rollouts per final δ (common random numbers).
    attribution_rollouts: fresh rollouts per joint-attribution candidate.
    policy_seeds: the shipped policy seeds attacked ('<env>/seed<k>').
    search_seeds: seeds of every search.
    chunk_generations: generations per jitted chunk (progress, checkpoints, deadline).
  """

  population: int
  rollouts: int
  horizon: int
  sweep_max_generations: int
  stall_window: int
  stall_tolerance: float
  compare_env_steps: int
  rescore_rollouts: int
  attribution_rollouts: int
  policy_seeds: tuple[int, ...]
  search_seeds: tuple[int, ...]
  chunk_generations: int = 2

  def __post_init__(self):
    for name in ("population", "rollouts", "horizon", "sweep_max_generations", "stall_window", "compare_env_steps",
                 "rescore_rollouts", "attribution_rollouts", "chunk_generations"):
      if getattr(self, name) < 1:
        raise ValueError(f"RobotScale.{name} must be >= 1, got {getattr(self, name)}")
    if self.population < 4:
      raise ValueError(f"RobotScale.population must be >= 4 (DE best/1 needs 3 others), got {self.population}")
    if not self.policy_seeds or not self.search_seeds:
      raise ValueError("RobotScale needs at least one policy seed and one search seed")

  @property
  def generation_env_steps(self) -> int:
    """Env steps of one DE generation at one ε (2·NP candidates × M × T)."""
    return 2 * self.population * self.rollouts * self.horizon
