"""The one interface every search method implements: pure ``init / ask / tell``.

Everything minimizes. A method is built by a small factory that closes over its
static structure (dimension, population size) and its config, and returns a
:class:`SearchMethod` whose three functions any JAX code can jit, vmap or scan:

    state = method.init(key)
    candidates, state = method.ask(key, state)      # [B, D], all inside the box
    state = method.tell(state, candidates, fitness)  # fitness [B], lower is better

Divergence rule: a fitness that is not finite (the engine reports NaN for a
candidate any of whose rollouts diverged; a user's objective may return ±inf) is
treated as +inf, the worst value, so a candidate that breaks the simulator is
never selected or kept as the best.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from mjx_attack.perturb import validate_epsilon


class SearchMethod(NamedTuple):
  """A black-box minimizer over the box [−ε, ε]^D.

  Attributes:
    name: 'random', 'de', 'fd', 'de-race', 'evosax:<strategy>', ...
    init: key -> state.
    ask: (key, state) -> (candidates [batch_size, D], state).
    tell: (state, candidates, fitness [batch_size]) -> state.
    batch_size: candidates per ask (static); of all lanes together for lanes.
    dimension: D (static).
    lanes: 0 for one search; L for :func:`~mjx_attack.search.make_lanes`' L independent searches, whose
      init and ask take one key per lane ([L]) and whose objective scores each lane's rows with its own key.
    evaluate: None (the driver scores the candidates: ``objective(key, candidates)``), or a method that scores
      them itself, ``(key, state, candidates, objective) -> (scored, state)`` (``de-race``: in stages); its
      ``scored.rollouts`` [] says how many rollouts it stepped (the history and the budget count them).
  """

  name: str
  init: Callable[[jax.Array], Any]
  ask: Callable[[jax.Array, Any], tuple[jax.Array, Any]]
  tell: Callable[[Any, jax.Array, jax.Array], Any]
  batch_size: int
  dimension: int
  lanes: int = 0
  evaluate: Callable[[jax.Array, Any, jax.Array, Any], tuple[Any, Any]] | None = None


@struct.dataclass
class BestSoFar:
  """The best candidate ever told and its fitness (+inf before any)."""

  params: jax.Array  # [D]
  fitness: jax.Array  # []

  @classmethod
  def empty(cls, dimension: int) -> "BestSoFar":
    return cls(jnp.zeros((dimension,), jnp.float32), jnp.array(jnp.inf, jnp.float32))

  def update(self, candidates: jax.Array, fitness: jax.Array) -> "BestSoFar":
    """Keeps the lowest of the current best and ``fitness`` [B] (ties keep the old)."""
    index = jnp.argmin(fitness)
    better = fitness[index] < self.fitness
    return BestSoFar(
        jnp.where(better, candidates[index], self.params),
        jnp.where(better, fitness[index], self.fitness),
    )


def sanitize_fitness(fitness: jax.Array) -> jax.Array:
  """NaN and ±inf -> +inf (the divergence rule above); shape [B] is kept."""
  fitness = jnp.asarray(fitness, jnp.float32)
  return jnp.where(jnp.isfinite(fitness), fitness, jnp.inf)


def validate_dimension(dimension: int) -> int:
  if not isinstance(dimension, int) or dimension < 1:
    raise ValueError(f"dimension (number of actuators) must be an integer >= 1, got {dimension!r}")
  return dimension


__all__ = ["BestSoFar", "SearchMethod", "sanitize_fitness", "validate_dimension", "validate_epsilon"]
