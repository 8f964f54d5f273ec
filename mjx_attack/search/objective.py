"""What the driver scores: an objective, its sizes and its output, and a choice of objectives.

An objective is ``(key, candidates [B, D]) -> fitness [B]``, or an object with a ``mean_return`` [B]
attribute (the fitness) and optionally ``diverged`` [B, ...] (True where a rollout diverged) and
``living_fraction`` [B] (the share of each candidate's stepped env steps in which its robot still stood),
e.g. :class:`mjx_attack.evaluate.Evaluation`. It carries its own sizes as attributes, ``num_rollouts`` (M)
and ``horizon`` (T); without them one candidate counts as one rollout of one step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from mjx_attack import sharding

# (key, [B, D]) -> fitness [B], or an object with .mean_return [B] (optionally .diverged, .living_fraction)
Objective = Callable[[jax.Array, jax.Array], Any]


@dataclasses.dataclass(frozen=True)
class ObjectiveChoice:
  """Interchangeable objectives for one search; ``choose`` picks one before every chunk.

  Meant for objectives that score the same thing at different costs, such as
  the plain and the compacted evaluator: the search's keys do not change with
  the pick, but an evaluator's batch layout may move single episodes (see
  :mod:`mjx_attack.compaction`), so the trajectory depends on the picks.

  Attributes:
    objectives: name -> objective, all with the same sizes (M, T) and mesh.
    choose: ``history -> name``; ``history`` is :func:`~mjx_attack.search.history.history_arrays` of the
      generations before the chunk (a resumed run's included; empty arrays for
      the first chunk), and the name must be a key of ``objectives``.
  """

  objectives: Mapping[str, Objective]
  choose: Callable[[dict], str]

  def __post_init__(self):
    if not self.objectives:
      raise ValueError("an ObjectiveChoice needs at least one objective, got none")
    if not all(isinstance(name, str) for name in self.objectives):
      raise ValueError(f"objective names must be strings, got {list(self.objectives)!r}")

  @property
  def names(self) -> tuple[str, ...]:
    """The objectives' names; ``history['objective']`` holds indices into this."""
    return tuple(self.objectives)


def fitness_and_divergence(result) -> tuple[jax.Array, jax.Array]:
  """(fitness [B], diverged rollouts per candidate [B]) of an objective's output (see the module docstring)."""
  fitness = getattr(result, "mean_return", None)
  if fitness is None:
    fitness = jnp.asarray(result)
    return fitness, jnp.zeros(fitness.shape, jnp.int32)
  fitness = jnp.asarray(fitness)
  diverged = getattr(result, "diverged", None)
  if diverged is None:
    return fitness, jnp.zeros(fitness.shape, jnp.int32)
  diverged = jnp.asarray(diverged).reshape(fitness.shape + (-1,))  # [B, M]
  return fitness, jnp.sum(diverged, axis=-1, dtype=jnp.int32)


def living_fraction(result, count: int) -> jax.Array:
  """[B] each candidate's living-step fraction from an objective's output, NaN where it reports none."""
  living = getattr(result, "living_fraction", None)
  if living is None:
    return jnp.full((count,), jnp.nan, jnp.float32)
  return jnp.asarray(living, jnp.float32).reshape(count)


def objective_sizes(objective: Objective) -> tuple[int, int]:
  """(M, T) for counting: the objective's own ``num_rollouts`` / ``horizon`` attributes, else 1."""
  sizes = []
  for name in ("num_rollouts", "horizon"):
    value = getattr(objective, name, None)
    value = 1 if value is None else value
    if not isinstance(value, (int, np.integer)) or value < 1:
      raise ValueError(f"the objective's {name} must be an integer >= 1, got {value!r}")
    sizes.append(int(value))
  return sizes[0], sizes[1]


def objective_mesh(objective: Objective, mesh: Mesh | None = None) -> Mesh:
  """``mesh``, else the objective's own (a :class:`~mjx_attack.fitness.Fitness` has one), else every device."""
  return sharding.resolve_mesh(mesh if mesh is not None else getattr(objective, "mesh", None))


def common_sizes(objectives: dict) -> tuple[int, int]:
  """(M, T) shared by every objective; ValueError naming the first that differs."""
  sizes = {name: objective_sizes(o) for name, o in objectives.items()}
  first, reference = next(iter(sizes.items()))
  for name, own in sizes.items():
    if own != reference:
      raise ValueError(f"objective {name!r} has (M, T) = {own}, objective {first!r} {reference}; "
                       "the objectives of one search must have the same sizes")
  return reference
