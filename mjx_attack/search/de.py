"""Differential evolution, best/1/bin (paper Algorithm 2).

Each generation asks for 2·NP candidates: the NP trial vectors followed by the NP
current targets, so trial and target are scored on the *same* rollouts (Alg. 2
line 7: both are evaluated every generation). Choices the paper leaves open:

* F is drawn per trial vector, F ~ U(0.5, 1] (``dither_per_individual``; False
  draws one F per generation, as scipy's ``mutation=(0.5, 1)`` dithering does).
* r1 ≠ r2 are drawn from the population without the target i itself.
* The base vector is the best ever seen, never re-scored (``base="best_ever"``, the
  paper's reading). Under noise that best is often a lucky draw that later
  rescoring would not confirm; ``base="population_best"`` takes instead the
  current population's best member by its latest score (the two coincide
  unless targets are re-scored on a noisy objective). Before anything is
  scored (the first generation) the base is a random population member.
* The best is kept over every candidate ever scored, trials and re-scored
  targets alike ("the best individual from all generation populations").

``rescore_targets=False`` gives classic DE for deterministic objectives (scipy's):
NP candidates a generation, targets keep the fitness they were scored with, and
the first generation scores the initial population itself.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from mjx_attack.perturb import project, sample_uniform
from mjx_attack.search.base import BestSoFar, SearchMethod, sanitize_fitness, validate_dimension, validate_epsilon

BASES = ("best_ever", "population_best")


@dataclasses.dataclass(frozen=True)
class DEConfig:
  """Differential evolution constants (the paper's defaults)."""

  epsilon: float
  population_size: int = 120
  crossover_rate: float = 0.7
  f_low: float = 0.5  # F ~ U(f_low, f_high]
  f_high: float = 1.0
  dither_per_individual: bool = True
  rescore_targets: bool = True  # Alg. 2 line 7; False for deterministic objectives
  base: str = "best_ever"  # the best/1 base vector: one of BASES (see the module docstring)

  def __post_init__(self):
    validate_epsilon(self.epsilon)
    if not isinstance(self.population_size, int) or self.population_size < 3:
      raise ValueError(
          f"population too small: DE best/1 needs NP >= 3 (target, r1, r2 distinct), got {self.population_size!r}"
      )
    if not 0.0 <= self.crossover_rate <= 1.0:
      raise ValueError(f"crossover_rate (CR) must be in [0, 1], got {self.crossover_rate}")
    if not 0.0 <= self.f_low < self.f_high <= 2.0:
      raise ValueError(f"F range must satisfy 0 <= f_low < f_high <= 2, got ({self.f_low}, {self.f_high}]")
    if self.base not in BASES:
      raise ValueError(f"DE base must be one of {', '.join(map(repr, BASES))}, got {self.base!r}")


@struct.dataclass
class DEState:
  population: jax.Array  # [NP, D]
  fitness: jax.Array  # [NP] fitness of each target at its last scoring (+inf before any)
  best: BestSoFar
  generation: jax.Array  # [] generations told
  num_evaluations: jax.Array  # [] candidates evaluated so far


def _distinct_partners(key: jax.Array, population_size: int) -> jax.Array:
  """[NP, 2] indices r1 ≠ r2, both ≠ the row's own index i."""
  def pick(key, i):
    weights = jnp.ones(population_size).at[i].set(0.0)
    return jax.random.choice(key, population_size, (2,), replace=False, p=weights)

  keys = jax.random.split(key, population_size)
  return jax.vmap(pick)(keys, jnp.arange(population_size))


def _base_vector(key: jax.Array, state: DEState, base: str) -> jax.Array:
  """[D] the best/1 base: the best ever (``"best_ever"``) or the population's best by its
  latest score (``"population_best"``); a random member while that one is unscored (+inf)."""
  if base == "best_ever":
    params, fitness = state.best.params, state.best.fitness
  else:
    index = jnp.argmin(state.fitness)
    params, fitness = state.population[index], state.fitness[index]
  random_member = state.population[jax.random.randint(key, (), 0, state.population.shape[0])]
  return jnp.where(jnp.isfinite(fitness), params, random_member)


def make_de(dimension: int, config: DEConfig) -> SearchMethod:
  """DE/best/1/bin with clipping to [−ε, ε] and greedy selection (≤ accepts the trial)."""
  validate_dimension(dimension)
  size = config.population_size

  def init(key: jax.Array) -> DEState:
    population = sample_uniform(key, (size, dimension), config.epsilon)
    return DEState(
        population, jnp.full((size,), jnp.inf, jnp.float32), BestSoFar.empty(dimension),
        jnp.int32(0), jnp.int32(0),
    )

  def ask(key: jax.Array, state: DEState):
    partners_key, f_key, cross_key, forced_key, base_key = jax.random.split(key, 5)
    partners = _distinct_partners(partners_key, size)
    f_shape = (size, 1) if config.dither_per_individual else (1, 1)
    # U(f_low, f_high]: 1 - U[0, 1) lies in (0, 1]
    scale = config.f_low + (config.f_high - config.f_low) * (1.0 - jax.random.uniform(f_key, f_shape))
    base = _base_vector(base_key, state, config.base)
    mutant = base + scale * (state.population[partners[:, 0]] - state.population[partners[:, 1]])
    forced = jax.random.randint(forced_key, (size,), 0, dimension)
    cross = (jax.random.uniform(cross_key, (size, dimension)) <= config.crossover_rate) | (
        jnp.arange(dimension)[None, :] == forced[:, None]
    )
    trials = project(jnp.where(cross, mutant, state.population), config.epsilon)
    if config.rescore_targets:
      return jnp.concatenate([trials, state.population]), state
    # Without re-scoring, generation 0 scores the initial population as its "trials".
    return jnp.where(state.generation == 0, state.population, trials), state

  def tell(state: DEState, candidates: jax.Array, fitness: jax.Array) -> DEState:
    fitness = sanitize_fitness(fitness)
    trials, trial_fitness = candidates[:size], fitness[:size]
    if config.rescore_targets:
      targets, target_fitness = candidates[size:], fitness[size:]
    else:
      targets, target_fitness = state.population, state.fitness
    accept = trial_fitness <= target_fitness
    return DEState(
        population=jnp.where(accept[:, None], trials, targets),
        fitness=jnp.where(accept, trial_fitness, target_fitness),
        best=state.best.update(candidates, fitness),
        generation=state.generation + 1,
        num_evaluations=state.num_evaluations + candidates.shape[0],
    )

  batch_size = 2 * size if config.rescore_targets else size
  return SearchMethod("de", init, ask, tell, batch_size, dimension)
