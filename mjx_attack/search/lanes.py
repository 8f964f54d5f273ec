"""L independent searches of one method as lanes of one batch: one evaluation per generation for all.

A small search (FD scores D + 1 candidates a generation) leaves an accelerator idle; L of them side by side
(other search seeds, other victims, other ε) fill it. Unlike :func:`~mjx_attack.search.make_sweep`, whose
lanes share the run's keys, every lane here is the search it would be alone: lane l keeps its own key, and
:func:`~mjx_attack.search.run_search` gives it the keys, budget and stop that
``run_search(method, objective, keys[l], budgets[l])`` would, scoring its candidates on the same episodes
(the objective's ``score_lanes(keys [L], candidates [L·B, D])``, e.g.
:meth:`mjx_attack.fitness.Fitness.score_lanes`). So a lane's result equals its search run alone, up to the
batch layout's floating-point noise.

    lanes = make_lanes(make_fd(8, FDConfig(0.5)), 3)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in (0, 1, 2)])
    result = run_search(lanes, fitness, keys, [Budget(max_env_steps=steps)] * 3)
    result.best_params   # [3, 8]: lane l's best δ
"""

from __future__ import annotations

from typing import Any

import jax
from flax import struct

from mjx_attack.search.base import BestSoFar, SearchMethod


@struct.dataclass
class LanesState:
  lanes: Any  # the method's state, every leaf with a leading axis L

  @property
  def best(self) -> BestSoFar:
    """Each lane's best: params [L, …, D], fitness [L, …] (a lane of a sweep has K of each)."""
    return jax.vmap(lambda lane: lane.best)(self.lanes)


def make_lanes(method: SearchMethod, count: int) -> SearchMethod:
  """``count`` independent copies of ``method`` as lanes (see the module docstring)."""
  if not isinstance(count, int) or count < 1:
    raise ValueError(f"lanes need a count >= 1, got {count!r}")
  if method.lanes:
    raise ValueError("lanes of lanes: give make_lanes the method itself")
  if method.evaluate is not None:
    raise ValueError(f"{method.name} scores its candidates itself (in stages); it runs alone, not as lanes")
  batch = method.batch_size

  def init(keys: jax.Array) -> LanesState:  # keys [L]
    return LanesState(jax.vmap(method.init)(keys))

  def ask(keys: jax.Array, state: LanesState):
    candidates, lanes = jax.vmap(method.ask)(keys, state.lanes)  # [L, B, D]
    return candidates.reshape((count * batch,) + candidates.shape[2:]), state.replace(lanes=lanes)

  def tell(state: LanesState, candidates: jax.Array, fitness: jax.Array) -> LanesState:
    lanes = jax.vmap(method.tell)(state.lanes, candidates.reshape((count, batch) + candidates.shape[1:]),
                                  fitness.reshape(count, batch))
    return state.replace(lanes=lanes)

  return SearchMethod(f"{method.name}-lanes", init, ask, tell, count * batch, method.dimension, lanes=count)
