"""Sizes of the reproduction: the paper's (for a GPU), and toy sizes that test the pipeline on a CPU."""

from __future__ import annotations

import dataclasses

EPSILONS = (0.1, 0.2, 0.3, 0.4, 0.5)  # the paper's Figs. 5-6 (ε = 0 is the unattacked policy)
COMPARE_EPSILON = 0.5
COMPARE_METHODS = ("random", "de", "fd")

# The paper's budgets: minutes of one-core MuJoCo C per search, and what those minutes are in env steps at
# the one-core rates measured here (an estimate: the paper's machine and episode lengths are not ours).
PAPER = {"ant": {"population": 120, "rollouts": 100, "horizon": 1000, "search_minutes": 1250,
                 "estimated_env_steps_per_search": 750_000_000},
         "humanoid": {"population": 255, "rollouts": 100, "horizon": 1000, "search_minutes": 2250,
                      "estimated_env_steps_per_search": 1_200_000_000}}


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


def _paper(env_name: str, compare_generations: int) -> RobotScale:
  population = PAPER[env_name]["population"]
  return RobotScale(population=population, rollouts=100, horizon=1000, sweep_max_generations=40, stall_window=5,
                    stall_tolerance=0.01, compare_env_steps=compare_generations * 2 * population * 100 * 1000,
                    rescore_rollouts=1000, attribution_rollouts=1000, policy_seeds=(0, 1, 2), search_seeds=(0, 1, 2))


SCALES: dict[str, dict[str, RobotScale]] = {
    # The paper's NP, M and T; budgets in generations of DE (Ant 24M, Humanoid 51M env steps each).
    "paper": {"ant": _paper("ant", 20), "humanoid": _paper("humanoid", 12)},
    # A smoke test of the whole pipeline: two policy seeds (the transfer needs two), two search seeds.
    "cpu": {
        "ant": RobotScale(6, 2, 20, 3, 2, 0.01, 2 * 6 * 2 * 20 * 2, 8, 4, (0, 1), (0, 1), chunk_generations=1),
        "humanoid": RobotScale(6, 2, 10, 2, 2, 0.01, 2 * 6 * 2 * 10 * 2, 8, 4, (0, 1), (0, 1), chunk_generations=1),
    },
}
