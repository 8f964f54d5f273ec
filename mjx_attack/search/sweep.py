"""One search method run at several attack strengths ε at once, as vmapped lanes.

The paper runs DE separately for ε = 0.1, …, 0.5. A sweep runs K such searches
as one method: each lane searches the unit box u ∈ [−1, 1]^D with its own PRNG
stream and proposes δ = ε_k · u, and the K lanes' candidates go to the objective
as one batch of K·B perturbations, so all K·B·M rollouts of a generation share
one jitted step loop (and one compilation for every ε).

This is exact for scale-free methods: DE (mutation, crossover and clipping all
commute with scaling the box) and random search give, lane by lane, the same
δ sequence as a search run directly on [−ε_k, ε_k]^D with that lane's key. FD's
step h and rate α are absolute, so in a sweep they are fractions of ε.

    sweep = make_sweep(lambda eps: make_de(8, DEConfig(eps, 120)), [0.1, 0.3, 0.5])
    result = run_search(sweep, objective, key, Budget(max_generations=20))
    result.best_params   # [3, 8], lane k's best δ (inside [−ε_k, ε_k])
    result.best_fitness  # [3]
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from mjx_attack.perturb import validate_epsilon
from mjx_attack.search.base import BestSoFar, SearchMethod


@struct.dataclass
class SweepState:
  lanes: Any  # the unit-box method's state, every leaf with a leading axis K
  epsilon: jax.Array  # [K]
  pending: jax.Array  # [K, B, D] the unit-box candidates of the last ask

  @property
  def best(self) -> BestSoFar:
    """Each lane's best, in δ units: params [K, D], fitness [K]."""
    return BestSoFar(self.lanes.best.params * self.epsilon[:, None], self.lanes.best.fitness)


def make_sweep(make_method: Callable[[float], SearchMethod], epsilons: Sequence[float]) -> SearchMethod:
  """Stacks ``make_method(1.0)`` into one lane per ε of ``epsilons`` (K ≥ 1)."""
  epsilons = [validate_epsilon(e) for e in epsilons]
  if not epsilons:
    raise ValueError("a sweep needs at least one epsilon")
  unit = make_method(1.0)
  if unit.evaluate is not None:
    raise ValueError(f"{unit.name} scores its candidates itself and cannot run as a sweep's lane")
  count, batch, dimension = len(epsilons), unit.batch_size, unit.dimension
  epsilon = jnp.asarray(epsilons, jnp.float32)

  def init(key: jax.Array) -> SweepState:
    lanes = jax.vmap(unit.init)(jax.random.split(key, count))
    return SweepState(lanes, epsilon, jnp.zeros((count, batch, dimension), jnp.float32))

  def ask(key: jax.Array, state: SweepState):
    unit_candidates, lanes = jax.vmap(unit.ask)(jax.random.split(key, count), state.lanes)
    candidates = (unit_candidates * state.epsilon[:, None, None]).reshape(count * batch, dimension)
    return candidates, state.replace(lanes=lanes, pending=unit_candidates)

  def tell(state: SweepState, candidates: jax.Array, fitness: jax.Array) -> SweepState:
    del candidates  # the unit-box ones are kept exactly in ``pending``
    lanes = jax.vmap(unit.tell)(state.lanes, state.pending, fitness.reshape(count, batch))
    return state.replace(lanes=lanes)

  return SearchMethod(f"{unit.name}-sweep", init, ask, tell, count * batch, dimension)
