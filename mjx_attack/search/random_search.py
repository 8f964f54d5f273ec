"""Random search (paper Algorithm 1): uniform candidates in the box, best kept."""

from __future__ import annotations

import dataclasses

import jax
from flax import struct

from mjx_attack.perturb import sample_uniform
from mjx_attack.search.base import BestSoFar, SearchMethod, sanitize_fitness, validate_dimension, validate_epsilon


@dataclasses.dataclass(frozen=True)
class RandomSearchConfig:
  """Attributes: epsilon, the box half-width ε; batch_size, candidates per ask."""

  epsilon: float
  batch_size: int = 240

  def __post_init__(self):
    validate_epsilon(self.epsilon)
    if not isinstance(self.batch_size, int) or self.batch_size < 1:
      raise ValueError(f"random search batch_size must be an integer >= 1, got {self.batch_size!r}")


@struct.dataclass
class RandomSearchState:
  best: BestSoFar
  num_evaluations: jax.Array  # [] candidates evaluated so far


def make_random_search(dimension: int, config: RandomSearchConfig) -> SearchMethod:
  """δ⁽ⁿ⁾ ~ U([−ε, ε]^D) in batches of ``config.batch_size``; keeps the lowest fitness."""
  validate_dimension(dimension)

  def init(key: jax.Array) -> RandomSearchState:
    del key  # nothing random before the first ask
    return RandomSearchState(BestSoFar.empty(dimension), jax.numpy.int32(0))

  def ask(key: jax.Array, state: RandomSearchState):
    return sample_uniform(key, (config.batch_size, dimension), config.epsilon), state

  def tell(state: RandomSearchState, candidates: jax.Array, fitness: jax.Array) -> RandomSearchState:
    return RandomSearchState(
        state.best.update(candidates, sanitize_fitness(fitness)),
        state.num_evaluations + candidates.shape[0],
    )

  return SearchMethod("random", init, ask, tell, config.batch_size, dimension)
