"""Runs a search method against an objective under a budget, in jitted chunks.

A generation is ask → evaluate → tell. ``generations_per_chunk`` generations run
inside one jitted ``lax.scan``; between chunks the host checks the budget,
reports progress and may checkpoint. Generation g draws its randomness from
``fold_in(key, g)``, so a run's result does not depend on how it was chunked,
interrupted or resumed.

The driver knows nothing of robots (it imports no env, evaluator or brax). An
objective is ``(key, candidates [B, D]) -> fitness [B]``, or an object with a
``mean_return`` [B] attribute (the fitness) and optionally ``diverged`` [B, ...]
(True where a rollout diverged; counted per generation) and ``living_fraction``
[B] (the share of each candidate's stepped env steps in which its robot still
stood; averaged per generation), e.g. :class:`mjx_attack.evaluate.Evaluation`.
An objective carries its own sizes as attributes, ``num_rollouts`` (M) and
``horizon`` (T), for the rollout and env-step counts of the budget and history
(:class:`mjx_attack.evaluate.Fitness` does); without them one candidate counts
as one rollout of one step.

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
import math
import time
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh

from mjx_attack import sharding
from mjx_attack.search.base import SearchMethod, sanitize_fitness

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
    choose: ``history -> name``; ``history`` is :func:`history_arrays` of the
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


def _fitness_and_divergence(result) -> tuple[jax.Array, jax.Array]:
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


def _living_fraction(result, count: int) -> jax.Array:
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
  """``mesh``, else the objective's own (a :class:`~mjx_attack.evaluate.Fitness` has one), else every device."""
  return sharding.resolve_mesh(mesh if mesh is not None else getattr(objective, "mesh", None))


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
    fitness, diverged = _fitness_and_divergence(scored)
    living = _living_fraction(scored, fitness.shape[0])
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
    initial: a snapshot from :func:`snapshot` (a resumed run) or None.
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
  rollouts_per_candidate, steps_per_rollout = _common_sizes(objectives)
  budgets = _lane_budgets(budget, method.lanes)
  init_key, run_key = _split_keys(key, method.lanes)
  per_generation = method.batch_size // max(method.lanes, 1)  # one lane's candidates a generation
  # A fixed count of rollouts a generation makes the count limits exact generation limits; a method that scores
  # itself (de-race) steps a varying count, checked between chunks (it may overshoot by up to one chunk).
  exact = method.evaluate is None
  rollouts_per_generation = per_generation * rollouts_per_candidate
  lane_limits = [_generation_limit(b, per_generation, rollouts_per_generation if exact else None, steps_per_rollout)
                 for b in budgets]
  limit = None if None in lane_limits else max(lane_limits)
  budget = dataclasses.replace(budgets[0], max_seconds=min(
      (b.max_seconds for b in budgets if b.max_seconds is not None), default=None))
  rollout_limits = [] if exact else [(budget.max_rollouts, 1), (budget.max_env_steps, steps_per_rollout)]

  log_names = LOG_NAMES + (("objective",) if choice is not None else ())
  if initial is None:
    state = method.init(init_key)
    generation, elapsed, logs = 0, 0.0, {name: [] for name in log_names + ("elapsed_s",)}
  else:
    state, generation, elapsed = initial["state"], int(initial["generation"]), float(initial["elapsed_s"])
    logs = {name: list(values) for name, values in initial["logs"].items()}
    for name in log_names:  # a snapshot from before a log existed: unknown for its generations
      if name not in logs:
        logs[name] = _missing_log(name, logs["best_fitness"], rollouts_per_generation, method.lanes)

  def history(count: int | None = None) -> dict:  # of the first ``count`` generations (default: all)
    return history_arrays({name: values[:count] for name, values in logs.items()}, per_generation,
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
  chunks.get(pick(generation), state, run_key, _chunk_limits(0, lane_limits, method.lanes))  # compiled before the
  # loop (timed apart)

  def snapshot() -> dict:
    return {"state": state, "generation": generation, "elapsed_s": elapsed, "logs": logs}

  bounds_like = _chunk_limits(0, lane_limits, method.lanes)
  stopped_by = "budget"
  while True:
    if limit is not None and generation >= limit:
      stopped_by = "generations" if limit == budgets[lane_limits.index(limit)].max_generations else "count budget"
      break
    if budget.max_seconds is not None and elapsed >= budget.max_seconds:
      stopped_by = "seconds"
      break
    if should_stop is not None and should_stop():
      stopped_by = "interrupted"
      break
    rollouts_so_far = sum(logs["rollouts"]) if rollout_limits else 0  # only a method that scores itself: no lanes
    if any(count_limit is not None and rollouts_so_far * per >= count_limit for count_limit, per in rollout_limits):
      stopped_by = "count budget"
      break
    name = pick(generation)
    compiled = chunks.get(name, state, run_key, bounds_like)
    chunk_limit = generation - generation % generations_per_chunk + generations_per_chunk
    chunk_limit = chunk_limit if limit is None else min(limit, chunk_limit)
    start = time.perf_counter()
    bounds = sharding.replicate((jnp.int32(generation), _chunk_limits(chunk_limit, lane_limits, method.lanes)), mesh)
    state, chunk_logs = compiled(state, run_key, *bounds)
    chunk_logs = jax.device_get(chunk_logs)
    seconds = time.perf_counter() - start
    done = chunk_limit - generation
    for i in range(done):  # .tolist(): a float for a plain method, a list of K for a sweep
      logs["best_fitness"].append(chunk_logs.best_fitness[i].astype(float).tolist())
      logs["generation_best"].append(chunk_logs.generation_best[i].astype(float).tolist())
      logs["num_diverged"].append(chunk_logs.num_diverged[i].astype(int).tolist())
      logs["living_fraction"].append(chunk_logs.living_fraction[i].astype(float).tolist())
      logs["rollouts"].append(chunk_logs.rollouts[i].astype(int).tolist())  # an int, or one per lane
      logs["elapsed_s"].append(elapsed + seconds * (i + 1) / done)
      if choice is not None:
        logs["objective"].append(choice.names.index(name))
    generation, elapsed = chunk_limit, elapsed + seconds
    if on_chunk is not None:
      on_chunk(snapshot())

  best = jax.device_get(state.best)
  best_fitness = np.asarray(best.fitness, np.float64)
  return SearchResult(
      np.asarray(best.params), float(best_fitness) if best_fitness.ndim == 0 else best_fitness, state, history(),
      stopped_by, sum(chunks.compile_seconds.values()), elapsed,
      objective_names=choice.names if choice is not None else (),
      compile_seconds_by_objective=dict(chunks.compile_seconds) if choice is not None else {},
      lane_generations=(np.asarray([generation if lane is None else min(generation, lane) for lane in lane_limits])
                        if method.lanes else None),
  )


def _lane_budgets(budget: Budget | list[Budget], lanes: int) -> list[Budget]:
  """One Budget per lane (one for a plain method); ValueError for a list of the wrong length."""
  if isinstance(budget, Budget):
    return [budget] * max(lanes, 1)
  budgets = list(budget)
  if len(budgets) != max(lanes, 1) or not all(isinstance(b, Budget) for b in budgets):
    raise ValueError(f"give one Budget, or a list of one Budget per lane ({max(lanes, 1)}), got {budget!r}")
  return budgets


def _generation_limit(budget: Budget, per_generation: int, rollouts_per_generation: int | None,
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


def _chunk_limits(chunk_limit: int, lane_limits: list[int | None], lanes: int) -> jax.Array:
  """The generation limit a chunk is given: the chunk's end, and for lanes each lane's own limit within it."""
  if not lanes:
    return jnp.int32(chunk_limit)
  return jnp.asarray([chunk_limit if lane is None else min(chunk_limit, lane) for lane in lane_limits], jnp.int32)


def lane_history(result: SearchResult, lane: int) -> dict[str, np.ndarray]:
  """Lane ``lane``'s history in a lanes search: its own column of every per-lane log, up to its own last
  generation (a lane stood still once its budget was spent)."""
  count = int(result.lane_generations[lane])
  return {name: (values[:count, lane] if values.ndim > 1 else values[:count]) for name, values in result.history.items()}


LOG_NAMES = ("best_fitness", "generation_best", "num_diverged", "living_fraction", "rollouts")  # besides elapsed_s


def _missing_log(name: str, best_fitness: list, rollouts_per_generation: int, lanes: int = 0) -> list:
  """A log a resumed snapshot predates, for its generations: living_fraction NaN (per lane), objective −1,
  rollouts the fixed count a generation (per lane for lanes)."""
  if name == "objective":
    return [-1] * len(best_fitness)
  if name == "rollouts":
    return [[rollouts_per_generation] * lanes if lanes else rollouts_per_generation] * len(best_fitness)
  return np.full(np.shape(best_fitness), np.nan).tolist()


def _common_sizes(objectives: dict) -> tuple[int, int]:
  """(M, T) shared by every objective; ValueError naming the first that differs."""
  sizes = {name: objective_sizes(o) for name, o in objectives.items()}
  first, reference = next(iter(sizes.items()))
  for name, own in sizes.items():
    if own != reference:
      raise ValueError(f"objective {name!r} has (M, T) = {own}, objective {first!r} {reference}; "
                       "the objectives of one search must have the same sizes")
  return reference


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
                                    else _missing_log("living_fraction", logs["best_fitness"], 0), np.float64),
      "evaluations": evaluations,
      "rollouts": rollouts,
      "env_steps": rollouts * steps_per_rollout,
      "elapsed_s": np.asarray(logs["elapsed_s"], np.float64),
  }
  if "objective" in logs:
    history["objective"] = np.asarray(logs["objective"], np.int64)
  return history
