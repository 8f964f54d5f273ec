"""When a search stops: its budget, and the generation count a budget's limits allow."""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class Budget:
  """When to stop; the first limit reached ends the search (at least one is required).

  ``max_seconds`` counts search time after compilation and is checked between
  chunks, so a run may overshoot it by up to one chunk.
  """

  max_generations: int | None = None
  max_evaluations: int | None = None  # candidates scored
  max_rollouts: int | None = None  # candidates × M
  max_env_steps: int | None = None  # candidates × M × T (steps simulated)
  max_seconds: float | None = None

  def __post_init__(self):
    values = dataclasses.asdict(self)
    if all(v is None for v in values.values()):
      raise ValueError("a budget needs at least one limit (generations, evaluations, rollouts, env steps or seconds)")
    for name, value in values.items():
      if value is not None and not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
        raise ValueError(f"budget {name} must be a positive number, got {value!r}")

  def generation_limit(self, evaluations_per_generation: int) -> int | None:
    """The generation count implied by the count limits (None if only seconds)."""
    limits = [self.max_generations]
    if self.max_evaluations is not None:
      limits.append(math.ceil(self.max_evaluations / evaluations_per_generation))
    limits = [limit for limit in limits if limit is not None]
    return int(min(limits)) if limits else None


def lane_budgets(budget: Budget | list[Budget], lanes: int) -> list[Budget]:
  """One Budget per lane (one for a plain method); ValueError for a list of the wrong length."""
  if isinstance(budget, Budget):
    return [budget] * max(lanes, 1)
  budgets = list(budget)
  if len(budgets) != max(lanes, 1) or not all(isinstance(b, Budget) for b in budgets):
    raise ValueError(f"give one Budget, or a list of one Budget per lane ({max(lanes, 1)}), got {budget!r}")
  return budgets


def generation_limit(budget: Budget, per_generation: int, rollouts_per_generation: int | None,
                      steps_per_rollout: int) -> int | None:
  """The generations ``budget``'s limits allow a search of ``per_generation`` candidates stepping
  ``rollouts_per_generation`` rollouts a generation (None: a varying count, which only the rollout and
  env-step checks between chunks limit). None: no count limit."""
  limit = budget.generation_limit(per_generation)
  if rollouts_per_generation is None:
    return limit
  for count_limit, per in ((budget.max_rollouts, rollouts_per_generation),
                           (budget.max_env_steps, rollouts_per_generation * steps_per_rollout)):
    if count_limit is not None:
      by_count = math.ceil(count_limit / per)
      limit = by_count if limit is None else min(limit, by_count)
  return limit
