"""A search's record: what each generation logs, what a search returns, and the per-generation history."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np
from flax import struct


@struct.dataclass
class GenerationLog:
  best_fitness: jax.Array  # best-so-far after this generation
  generation_best: jax.Array  # lowest fitness scored in this generation
  num_diverged: jax.Array  # rollouts that diverged in this generation
  living_fraction: jax.Array  # share of this generation's stepped env steps with the robot standing (NaN: unknown)
  rollouts: jax.Array  # [] rollouts stepped in this generation


@dataclasses.dataclass
class SearchResult:
  """What a search returns: the best δ, its fitness, the final state, and the history.

  For a sweep (:func:`mjx_attack.search.make_sweep`) ``best_params`` is [K, D],
  ``best_fitness`` an array [K] and the per-lane history arrays [G, K].

  ``history`` maps names to per-generation numpy arrays: generation,
  best_fitness, generation_best, num_diverged, living_fraction (NaN where the
  objective reports none), evaluations, rollouts, env_steps (cumulative) and
  elapsed_s (search seconds, interpolated inside a chunk); with an
  :class:`ObjectiveChoice` also objective (the index into ``objective_names``
  of the objective that scored the generation; −1: not recorded).

  ``compile_seconds`` sums the compiles of every objective that was picked
  (``compile_seconds_by_objective``); ``search_seconds`` excludes them.
  """

  best_params: np.ndarray
  best_fitness: float
  state: Any
  history: dict[str, np.ndarray]
  stopped_by: str
  compile_seconds: float
  search_seconds: float
  objective_names: tuple[str, ...] = ()
  compile_seconds_by_objective: dict[str, float] = dataclasses.field(default_factory=dict)
  lane_generations: np.ndarray | None = None  # lanes: the generations each lane ran (see lane_history)


def lane_history(result: SearchResult, lane: int) -> dict[str, np.ndarray]:
  """Lane ``lane``'s history in a lanes search: its own column of every per-lane log, up to its own last
  generation (a lane stood still once its budget was spent)."""
  count = int(result.lane_generations[lane])
  return {name: (values[:count, lane] if values.ndim > 1 else values[:count]) for name, values in result.history.items()}


LOG_NAMES = ("best_fitness", "generation_best", "num_diverged", "living_fraction", "rollouts")  # besides elapsed_s


def missing_log(name: str, best_fitness: list, rollouts_per_generation: int, lanes: int = 0) -> list:
  """A log a resumed snapshot predates, for its generations: living_fraction NaN (per lane), objective −1,
  rollouts the fixed count a generation (per lane for lanes)."""
  if name == "objective":
    return [-1] * len(best_fitness)
  if name == "rollouts":
    return [[rollouts_per_generation] * lanes if lanes else rollouts_per_generation] * len(best_fitness)
  return np.full(np.shape(best_fitness), np.nan).tolist()


def history_arrays(logs: dict, per_generation: int, rollouts_per_candidate: int, steps_per_rollout: int) -> dict:
  """Per-generation logs as numpy arrays, with cumulative evaluation counts (rollouts: the logged ones, else
  ``per_generation`` · ``rollouts_per_candidate`` a generation)."""
  count = len(logs["best_fitness"])
  generations = np.arange(1, count + 1)
  evaluations = generations * per_generation
  if "rollouts" in logs:
    rollouts = np.cumsum(np.asarray(logs["rollouts"], np.int64), axis=0)  # [G], or [G, L] for lanes
  else:
    rollouts = generations * per_generation * rollouts_per_candidate
  history = {
      "generation": generations,
      "best_fitness": np.asarray(logs["best_fitness"], np.float64),
      "generation_best": np.asarray(logs["generation_best"], np.float64),
      "num_diverged": np.asarray(logs["num_diverged"], np.int64),
      "living_fraction": np.asarray(logs["living_fraction"] if "living_fraction" in logs
                                    else missing_log("living_fraction", logs["best_fitness"], 0), np.float64),
      "evaluations": evaluations,
      "rollouts": rollouts,
      "env_steps": rollouts * steps_per_rollout,
      "elapsed_s": np.asarray(logs["elapsed_s"], np.float64),
  }
  if "objective" in logs:
    history["objective"] = np.asarray(logs["objective"], np.int64)
  return history
