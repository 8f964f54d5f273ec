"""Runs a search method against an objective under a budget, in jitted chunks.

A generation is ask → evaluate → tell. ``generations_per_chunk`` generations run
inside one jitted ``lax.scan``; between chunks the host checks the budget,
reports progress and may checkpoint. Generation g draws its randomness from
``fold_in(key, g)``, so a run's result does not depend on how it was chunked,
interrupted or resumed.

The driver knows nothing of robots (it imports no env, evaluator or brax). What
it scores is an objective (:mod:`mjx_attack.search.objective`); when it stops, a
:class:`~mjx_attack.search.budget.Budget`; what it returns and logs, the
:mod:`mjx_attack.search.history` types.

A method with its own ``evaluate`` (``de-race``: staged rollouts) scores its
candidates itself, given the objective, and reports the rollouts it stepped
(``scored.rollouts``); the history counts those, and a rollout or env-step
budget is then checked between chunks (it may overshoot by up to one chunk).

An :class:`ObjectiveChoice` holds interchangeable objectives (the plain and the
compacted evaluator) and a rule that picks one before every chunk from the
history so far; each is compiled the first time it is picked. Generation g keeps
its key ``fold_in(key, g)`` whichever objective scores it. Chunks cover the
generations [k·C, (k+1)·C) (C = ``generations_per_chunk``; a resumed run's first
chunk ends at the next multiple), and the pick for chunk k sees the history of
the k·C generations before it, so with the same C an interrupted, resumed or
extended run picks as an uninterrupted one does.

On several devices (a :class:`jax.sharding.Mesh`, see :mod:`mjx_attack.sharding`)
the chunk is jitted with the search state, keys and logs replicated on every
device; the objective splits its rollouts over them. One compile either way.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from mjx_attack import sharding
from mjx_attack.search.base import SearchMethod, sanitize_fitness
from mjx_attack.search.budget import Budget, generation_limit, lane_budgets
from mjx_attack.search.history import LOG_NAMES, GenerationLog, SearchResult, history_arrays, missing_log
from mjx_attack.search.objective import (Objective, ObjectiveChoice, common_sizes, fitness_and_divergence,
                                         living_fraction, objective_mesh, objective_sizes)


def _split_keys(key: jax.Array, lanes: int) -> tuple[jax.Array, jax.Array]:
  """Two keys from ``key`` as a search splits it (per lane for lanes: ``key`` [L] gives two [L])."""
  if not lanes:
    first, second = jax.random.split(key)
    return first, second
  pairs = jax.vmap(jax.random.split)(key)
  return pairs[:, 0], pairs[:, 1]


def _fold_in(key: jax.Array, generation: jax.Array, lanes: int) -> jax.Array:
  return jax.vmap(jax.random.fold_in, in_axes=(0, None))(key, generation) if lanes else jax.random.fold_in(key, generation)


def initial_state(method: SearchMethod, key: jax.Array):
  """The state :func:`run_search` starts ``method`` from with ``key`` (a template for a checkpoint's restore)."""
  return method.init(_split_keys(key, method.lanes)[0])


def _score(objective: Objective, keys: jax.Array, candidates: jax.Array, lanes: int):
  """The objective's output for a generation's candidates; for lanes, each lane's rows with its own key."""
  if not lanes:
    return objective(keys, candidates)
  score_lanes = getattr(objective, "score_lanes", None)
  if score_lanes is not None:
    return score_lanes(keys, candidates)
  per_lane = jax.vmap(objective)(keys, candidates.reshape((lanes, -1) + candidates.shape[1:]))
  return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), per_lane)


def _keep_where(active: jax.Array, new, old):
  """``new`` in the lanes where ``active`` [L], ``old`` elsewhere (a lane past its budget stands still)."""
  return jax.tree.map(lambda n, o: jnp.where(active.reshape(active.shape + (1,) * (n.ndim - active.ndim)), n, o),
                      new, old)


def make_chunk(method: SearchMethod, objective: Objective, generations_per_chunk: int, *, mesh: Mesh | None = None):
  """A jitted ``(state, key, first_generation, generation_limit) -> (state, logs)``.

  Runs ``generations_per_chunk`` generations in one ``lax.scan``; generations at
  or past ``generation_limit`` (a traced value; for lanes one per lane, [L]) are
  skipped by ``lax.cond``, so a budget that ends mid-chunk costs no
  recompilation. On a mesh of several devices (default: :func:`objective_mesh`)
  every input and output is replicated over it; on one device it is a plain
  ``jax.jit``.
  """
  lanes = method.lanes

  rollouts_per_candidate = objective_sizes(objective)[0]

  def skipped(best_fitness, lanes_shape):
    shape = best_fitness.shape
    return GenerationLog(best_fitness, jnp.full(shape, jnp.inf, jnp.float32), jnp.zeros(shape, jnp.int32),
                         jnp.full(shape, jnp.nan, jnp.float32), jnp.zeros(lanes_shape, jnp.int32))

  def generation(state, key, active):
    ask_key, eval_key = _split_keys(key, lanes)
    candidates, asked = method.ask(ask_key, state)
    if method.evaluate is None:
      scored = _score(objective, eval_key, candidates, lanes)
    else:  # a method that scores its candidates itself (in stages, say)
      scored, asked = method.evaluate(eval_key, asked, candidates, objective)
    fitness, diverged = fitness_and_divergence(scored)
    living = living_fraction(scored, fitness.shape[0])
    # Rollouts stepped: a method that scores itself says how many; else the batch's (for lanes, each lane's).
    rollouts = getattr(scored, "rollouts", None)
    if rollouts is None:
      per_lane = candidates.shape[0] // max(lanes, 1) * rollouts_per_candidate
      rollouts = jnp.full((lanes,), per_lane, jnp.int32) if lanes else jnp.int32(per_lane)
    told = method.tell(asked, candidates, fitness)
    # Per lane: a plain method has one (shape ()), a sweep K ([K]), lanes L ([L] or, of sweeps, [L, K]).
    shape = told.best.fitness.shape
    fitness = sanitize_fitness(fitness).reshape(shape + (-1,))
    log = GenerationLog(told.best.fitness, jnp.min(fitness, axis=-1), jnp.sum(diverged.reshape(shape + (-1,)), axis=-1),
                        jnp.mean(living.reshape(shape + (-1,)), axis=-1), jnp.asarray(rollouts, jnp.int32))
    if not lanes:
      return told, log
    told = _keep_where(active, told, state)
    return told, _keep_where(active, log, skipped(told.best.fitness, (lanes,)))

  def skip(state, key, active):
    del key, active
    return state, skipped(state.best.fitness, (lanes,) if lanes else ())

  def chunk(state, key, first_generation, generation_limit):
    def body(state, g):
      key_g = _fold_in(key, g, lanes)
      active = g < generation_limit
      return jax.lax.cond(jnp.any(active), generation, skip, state, key_g, active)

    generations = first_generation + jnp.arange(generations_per_chunk)
    return jax.lax.scan(body, state, generations)

  mesh = objective_mesh(objective, mesh)
  if not sharding.is_sharded(mesh):
    return jax.jit(chunk)
  return jax.jit(chunk, in_shardings=sharding.replicated(mesh), out_shardings=sharding.replicated(mesh))


def run_search(
    method: SearchMethod,
    objective: Objective | ObjectiveChoice,
    key: jax.Array,
    budget: Budget | list[Budget],
    *,
    generations_per_chunk: int = 10,
    initial: dict | None = None,
    on_chunk: Callable[[dict], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    mesh: Mesh | None = None,
) -> SearchResult:
  """Minimizes ``objective`` with ``method`` until ``budget`` is spent.

  Args:
    method: a :class:`SearchMethod` (random search, DE or FD).
    objective: ``(key, candidates [B, D]) -> fitness [B]``, or an object with
      ``mean_return`` [B] and optionally ``diverged`` and ``living_fraction``
      (see the module docstring); non-finite fitness counts as +inf. Or an
      :class:`ObjectiveChoice`: its rule picks the objective of every chunk,
      and each objective is compiled when first picked.
    key: the run's PRNG key; generation g uses ``fold_in(key, g)``. For lanes
      (:func:`~mjx_attack.search.make_lanes`) one key per lane, stacked ([L]).
    budget: when to stop; for lanes one Budget for every lane or a list of one
      per lane (the group's seconds: the smallest lane's). A lane past its
      budget stands still while the others go on.
    generations_per_chunk: generations per jitted call (progress granularity).
    initial: a snapshot ``on_chunk`` was given (a resumed run) or None.
    on_chunk: called after every chunk with the current snapshot (progress,
      checkpoints). Library code never prints; the CLI passes a callback.
    should_stop: polled after every chunk; True ends the run early ('interrupted').
    mesh: the devices the search state is replicated on; default the
      objective's (``make_fitness(..., mesh=...)``), else every visible device.
      A resumed snapshot may come from a run on another device count.

  Returns:
    A :class:`SearchResult`.
  """
  if not isinstance(generations_per_chunk, int) or generations_per_chunk < 1:
    raise ValueError(f"generations_per_chunk must be an integer >= 1, got {generations_per_chunk!r}")
  choice = objective if isinstance(objective, ObjectiveChoice) else None
  objectives = dict(choice.objectives) if choice is not None else {"objective": objective}
  rollouts_per_candidate, steps_per_rollout = common_sizes(objectives)
  limits = _Limits.of(method, lane_budgets(budget, method.lanes), rollouts_per_candidate, steps_per_rollout)
  init_key, run_key = _split_keys(key, method.lanes)
  log_names = LOG_NAMES + (("objective",) if choice is not None else ())
  state, generation, elapsed, logs = _start(method, init_key, initial, log_names, limits)

  def history(count: int | None = None) -> dict:  # of the first ``count`` generations (default: all)
    return history_arrays({name: values[:count] for name, values in logs.items()}, limits.per_generation,
                          rollouts_per_candidate, steps_per_rollout)

  def pick(generation: int) -> str:  # the objective of the chunk holding ``generation``
    block_start = generation - generation % generations_per_chunk
    name = choice.choose(history(block_start)) if choice is not None else "objective"
    if name not in objectives:
      raise ValueError(f"the objective choice picked {name!r}; pick one of {', '.join(map(repr, objectives))}")
    return name

  mesh = objective_mesh(next(iter(objectives.values())), mesh)
  state, run_key = sharding.replicate((state, run_key), mesh)
  chunks = _LazyChunks(method, objectives, generations_per_chunk, mesh)
  bounds_like = _chunk_limits(0, limits.lane_limits, method.lanes)
  chunks.get(pick(generation), state, run_key, bounds_like)  # compiled before the loop (timed apart)

  while True:
    stopped_by = limits.stop_reason(generation, elapsed, logs["rollouts"], should_stop)
    if stopped_by is not None:
      break
    name = pick(generation)
    compiled = chunks.get(name, state, run_key, bounds_like)
    chunk_limit = generation - generation % generations_per_chunk + generations_per_chunk
    chunk_limit = chunk_limit if limits.limit is None else min(limits.limit, chunk_limit)
    start = time.perf_counter()
    bounds = sharding.replicate((jnp.int32(generation), _chunk_limits(chunk_limit, limits.lane_limits, method.lanes)),
                                mesh)
    state, chunk_logs = compiled(state, run_key, *bounds)
    chunk_logs = jax.device_get(chunk_logs)
    seconds = time.perf_counter() - start
    _append(logs, chunk_logs, chunk_limit - generation, elapsed, seconds,
            choice.names.index(name) if choice is not None else None)
    generation, elapsed = chunk_limit, elapsed + seconds
    if on_chunk is not None:
      on_chunk({"state": state, "generation": generation, "elapsed_s": elapsed, "logs": logs})

  best = jax.device_get(state.best)
  best_fitness = np.asarray(best.fitness, np.float64)
  return SearchResult(
      np.asarray(best.params), float(best_fitness) if best_fitness.ndim == 0 else best_fitness, state, history(),
      stopped_by, sum(chunks.compile_seconds.values()), elapsed,
      objective_names=choice.names if choice is not None else (),
      compile_seconds_by_objective=dict(chunks.compile_seconds) if choice is not None else {},
      lane_generations=(np.asarray([generation if lane is None else min(generation, lane)
                                    for lane in limits.lane_limits]) if method.lanes else None),
  )


@dataclasses.dataclass(frozen=True)
class _Limits:
  """A run's budgets turned into what the loop checks between chunks.

  A fixed count of rollouts a generation makes the count limits exact generation limits; a method that
  scores itself (de-race) steps a varying count, checked between chunks (it may overshoot by one chunk).
  """

  budgets: list[Budget]  # one per lane (one for a plain method)
  per_generation: int  # one lane's candidates a generation
  rollouts_per_generation: int  # one lane's, at the fixed count
  lane_limits: list[int | None]  # the generations each lane's count limits allow
  max_seconds: float | None  # the smallest lane's
  rollout_limits: tuple[tuple[int | None, int], ...]  # (limit, env steps a rollout counts), a varying count only

  @classmethod
  def of(cls, method: SearchMethod, budgets: list[Budget], rollouts_per_candidate: int,
         steps_per_rollout: int) -> _Limits:
    per_generation = method.batch_size // max(method.lanes, 1)
    rollouts_per_generation = per_generation * rollouts_per_candidate
    exact = method.evaluate is None
    lane_limits = [generation_limit(b, per_generation, rollouts_per_generation if exact else None, steps_per_rollout)
                   for b in budgets]
    seconds = min((b.max_seconds for b in budgets if b.max_seconds is not None), default=None)
    rollout_limits = () if exact else ((budgets[0].max_rollouts, 1), (budgets[0].max_env_steps, steps_per_rollout))
    return cls(budgets, per_generation, rollouts_per_generation, lane_limits, seconds, rollout_limits)

  @property
  def limit(self) -> int | None:
    """The last generation any lane may run (None: only seconds or a varying count limit the run)."""
    return None if None in self.lane_limits else max(self.lane_limits)

  def stop_reason(self, generation: int, elapsed: float, rollouts: list,
                  should_stop: Callable[[], bool] | None) -> str | None:
    """Why the run stops before ``generation`` (after ``elapsed`` search seconds and the ``rollouts``
    logged a generation; ``should_stop`` polled once the budget allows more), or None to go on."""
    limit = self.limit
    if limit is not None and generation >= limit:
      return "generations" if limit == self.budgets[self.lane_limits.index(limit)].max_generations else "count budget"
    if self.max_seconds is not None and elapsed >= self.max_seconds:
      return "seconds"
    if should_stop is not None and should_stop():
      return "interrupted"
    stepped = sum(rollouts) if self.rollout_limits else 0  # only a method that scores itself: no lanes
    if any(count is not None and stepped * per >= count for count, per in self.rollout_limits):
      return "count budget"
    return None


def _start(method: SearchMethod, init_key: jax.Array, initial: dict | None, log_names: tuple[str, ...],
           limits: _Limits) -> tuple:
  """(state, generation, elapsed seconds, logs) of a fresh run, or of the snapshot ``initial`` resumes."""
  if initial is None:
    return method.init(init_key), 0, 0.0, {name: [] for name in log_names + ("elapsed_s",)}
  logs = {name: list(values) for name, values in initial["logs"].items()}
  for name in log_names:  # a snapshot from before a log existed: unknown for its generations
    if name not in logs:
      logs[name] = missing_log(name, logs["best_fitness"], limits.rollouts_per_generation, method.lanes)
  return initial["state"], int(initial["generation"]), float(initial["elapsed_s"]), logs


def _append(logs: dict, chunk_logs: GenerationLog, done: int, elapsed: float, seconds: float,
            objective_index: int | None) -> None:
  """Adds a chunk's ``done`` generations to ``logs``, its ``seconds`` spread evenly over them."""
  for i in range(done):  # .tolist(): a float for a plain method, a list of K for a sweep
    logs["best_fitness"].append(chunk_logs.best_fitness[i].astype(float).tolist())
    logs["generation_best"].append(chunk_logs.generation_best[i].astype(float).tolist())
    logs["num_diverged"].append(chunk_logs.num_diverged[i].astype(int).tolist())
    logs["living_fraction"].append(chunk_logs.living_fraction[i].astype(float).tolist())
    logs["rollouts"].append(chunk_logs.rollouts[i].astype(int).tolist())  # an int, or one per lane
    logs["elapsed_s"].append(elapsed + seconds * (i + 1) / done)
    if objective_index is not None:
      logs["objective"].append(objective_index)


def _chunk_limits(chunk_limit: int, lane_limits: list[int | None], lanes: int) -> jax.Array:
  """The generation limit a chunk is given: the chunk's end, and for lanes each lane's own limit within it."""
  if not lanes:
    return jnp.int32(chunk_limit)
  return jnp.asarray([chunk_limit if lane is None else min(chunk_limit, lane) for lane in lane_limits], jnp.int32)


class _LazyChunks:
  """Each objective's compiled chunk, compiled (and timed) the first time it is asked for."""

  def __init__(self, method: SearchMethod, objectives: dict, generations_per_chunk: int, mesh: Mesh):
    self._make = lambda objective: make_chunk(method, objective, generations_per_chunk, mesh=mesh)
    self._objectives = objectives
    self._compiled = {}
    self.compile_seconds: dict[str, float] = {}

  def get(self, name: str, state, run_key: jax.Array, limits: jax.Array):
    """The compiled chunk of objective ``name``; ``state``, ``run_key`` and ``limits`` give the argument types."""
    if name not in self._compiled:
      start = time.perf_counter()
      lowered = self._make(self._objectives[name]).lower(state, run_key, jnp.int32(0), limits)
      self._compiled[name] = lowered.compile()
      self.compile_seconds[name] = time.perf_counter() - start
    return self._compiled[name]


