"""Search race: wall-clock to a 50 % attack, this engine against the peers a user would pick.

    python -m benchmarks.search_race [--quick] [--contestants engine,scipy] [--seconds 150] [--no-merge]
    python -m benchmarks.search_race --merge-only        # score the saved parts, write the report

The same attack for every contestant: the shipped policy of ``--robot`` (Ant),
ε = 0.5, DE best/1/bin with F ~ U(0.5, 1], CR = 0.7, NP = 120 (Humanoid 255),
fitness = mean return over M = 100 rollouts of T = 1000 steps. Contestants:

* ``engine`` / ``engine_compacted``: :func:`run_search` with this project's DE
  (Alg. 2: trials and targets re-scored each generation), plain or with
  :class:`Compaction`, one generation per chunk.
* ``evosax``: evosax's DifferentialEvolution, its own ask/tell and the
  evaluator in one jitted generation step (its variant: see ``VARIANTS``).
* ``scipy``: ``scipy.optimize.differential_evolution`` on MuJoCo C rollouts with
  the numpy policy, over a process pool on every core (scipy's own variant).
* ``one_core``: the paper's loop on one core (MuJoCo C, Alg. 2): a subset of
  one generation's candidates is timed and the engine's generations are
  extrapolated at that cost.

Each contestant records (seconds since it started, compile or set-up included;
search seconds; best δ so far) after every generation into
``<out>/search_race_parts/<name>.json``, so contestants can run in separate
processes (or GPU calls) and be merged. The merge (untimed) scores every
recorded best δ and δ = 0 in one batch on the same fresh held-out rollouts with
the engine, and finds each contestant's first time at which its best δ's
held-out return is ≤ ``--target`` × the unattacked return.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import multiprocessing
import os
import statistics
import time
import types
from importlib import metadata
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from benchmarks import common
from benchmarks.victims import victim_physics
from mjx_attack import provenance, reference
from mjx_attack.compaction import Compaction
from mjx_attack.envs import make_env
from mjx_attack.evaluate import make_fitness
from mjx_attack.perturb import project, sample_uniform
from mjx_attack.physics import DEFAULT_PHYSICS
from mjx_attack.policies import load_policy
from mjx_attack.search import PAPER_POPULATION_SIZE, Budget, DEConfig, make_de, run_search, sanitize_fitness

CONTESTANTS = ("engine", "engine_compacted", "evosax", "scipy", "one_core")  # run order: one_core reads engine's
LABELS = {
    "engine": "this engine", "engine_compacted": "this engine + compaction",
    "evosax": "evosax DE + this evaluator", "scipy": "scipy DE, MuJoCo C on all cores",
    "one_core": "paper's loop, MuJoCo C on one core (extrapolated)",
}
VARIANTS = {
    "engine": "Alg. 2: best-ever base, F ~ U(0.5, 1] per trial, CR 0.7, trials and targets re-scored on fresh "
              "common rollouts every generation (2·NP candidates per generation)",
    "evosax": "evosax DifferentialEvolution: elitism=True (base = the population's best by its stored score), "
              "crossover_rate=0.7, differential_weight_min/max = 0.5/1.0 (one F per generation, U[0.5, 1)); no "
              "target re-scoring (NP candidates per generation, fresh common rollouts each); initial population "
              "U([−ε, ε]) scored first; trials clipped to [−ε, ε] (evosax's DE has no bounds)",
    "scipy": "scipy's own DE: best1bin, mutation=(0.5, 1) (one F per generation), recombination=0.7, "
             "popsize × D members, Latin-hypercube initialization, no target re-scoring, deferred updating, "
             "tol=0 (stops only at the time cap), polish=False; the objective is deterministic: every call "
             "uses the same M episode seeds (common random numbers), episodes end at their fall",
    "one_core": "Alg. 2 as the engine runs it, MuJoCo C + numpy policy on one pinned core: seconds per "
                "generation measured on a subset of the first generation's 2·NP candidates (and of the "
                "engine's final population when its part is present), the engine's generations extrapolated",
}
HELD_OUT_SEED = 1_000_003  # never a search seed
HELD_OUT_CHUNK = 24_000  # rollouts stepped at once when scoring (bounds GPU memory)


@dataclasses.dataclass(frozen=True)
class RaceConfig:
  """The attack and the race's sizes (all contestants share them)."""

  robot: str
  epsilon: float
  population: int  # NP
  rollouts: int  # M
  horizon: int  # T
  held_out: int  # fresh rollouts per candidate when scoring
  seconds: float  # search-time cap per contestant (checked between generations)
  max_generations: int | None
  workers: int  # processes for scipy
  one_core_subset: int  # candidates timed for one one-core generation
  compaction: Compaction
  seed: int = 0
  quick: bool = False
  physics: str = DEFAULT_PHYSICS  # the victim's solver setting, for the engine and MuJoCo C alike


def race_config(args: argparse.Namespace) -> RaceConfig:
  if args.robot not in reference.REFERENCE_ROBOTS:
    raise ValueError(f"--robot must be one of {', '.join(reference.REFERENCE_ROBOTS)}, got {args.robot!r}")
  physics = victim_physics(args.robot, args.physics)
  if args.quick:
    return RaceConfig(args.robot, 0.5, 4, 2, 20, 4, args.seconds or 60.0, 3, 2, 2, Compaction(segment=5, levels=0),
                      quick=True, physics=physics)
  return RaceConfig(args.robot, 0.5, PAPER_POPULATION_SIZE[args.robot], 100, 1000, 200, args.seconds or 150.0,
                    None, len(os.sched_getaffinity(0)), 8, Compaction(), physics=physics)


def config_json(config: RaceConfig) -> dict:
  return {**dataclasses.asdict(config), "compaction": dataclasses.asdict(config.compaction)}


def parts_dir(out: Path, config: RaceConfig) -> Path:
  return out / ("search_race_quick_parts" if config.quick else "search_race_parts")


@dataclasses.dataclass(frozen=True)
class Victim:
  env: object
  policy: object  # JAX obs -> action
  numpy_params: tuple  # what reference.numpy_policy reads, as plain numpy (picklable for workers)


def load_victim(robot: str, physics: str) -> Victim:
  env = make_env(robot, physics=physics)
  loaded = load_policy(robot, env)
  normalizer = types.SimpleNamespace(mean=np.asarray(loaded.params[0].mean), std=np.asarray(loaded.params[0].std))
  return Victim(env, loaded.policy, (normalizer, {"params": jax.device_get(loaded.params[1]["params"])}))


def _point(generation: int, evaluations: int, seconds: float, search_seconds: float, fitness, delta) -> dict:
  return {"generation": int(generation), "evaluations": int(evaluations), "seconds": float(seconds),
          "search_seconds": float(search_seconds), "in_search_fitness": float(fitness),
          "best_delta": np.asarray(delta, np.float64).tolist()}


# --- the GPU contestants ---------------------------------------------------------------------------------


def run_engine(config: RaceConfig, victim: Victim, compacted: bool) -> dict:
  """This project's DE through run_search, one generation per chunk, a point after each."""
  launch = time.perf_counter()
  fitness = make_fitness(victim.env, victim.policy, num_rollouts=config.rollouts, horizon=config.horizon,
                         compaction=config.compaction if compacted else None)
  method = make_de(victim.env.action_size, DEConfig(config.epsilon, config.population))
  curve = []

  def record(snapshot):
    best = jax.device_get(snapshot["state"].best)
    curve.append(_point(snapshot["generation"], snapshot["generation"] * method.batch_size,
                        time.perf_counter() - launch, snapshot["elapsed_s"], best.fitness, best.params))

  result = run_search(method, fitness, jax.random.PRNGKey(config.seed),
                      Budget(max_generations=config.max_generations, max_seconds=config.seconds),
                      generations_per_chunk=1, on_chunk=record)
  return {"setup_s": result.compile_seconds, "setup_kind": "compile", "curve": curve, "stopped_by": result.stopped_by,
          "final_population": np.asarray(result.state.population).tolist(),
          "searcher_s_per_generation": _searcher_cost_de(config, victim.env.action_size)}


@struct.dataclass
class EvosaxCarry:
  state: object  # evosax's DE state
  started: jax.Array  # False until the initial population has been scored


def _evosax_strategy(config: RaceConfig, dimension: int):
  try:
    from evosax.algorithms import DifferentialEvolution
  except ImportError as error:  # an optional dependency: say which install brings it
    raise SystemExit(f"the evosax contestant needs evosax ({error}): pip install -e '.[bench]', "
                     "or leave it out with --contestants engine,engine_compacted,scipy,one_core") from None

  strategy = DifferentialEvolution(population_size=config.population, solution=jnp.zeros(dimension))
  params = strategy.default_params.replace(elitism=True, crossover_rate=0.7, differential_weight_min=0.5,
                                           differential_weight_max=1.0)
  return strategy, params


def _evosax_generation(config: RaceConfig, dimension: int, score):
  """``(carry, key) -> carry``: one evosax generation with ``score(key, δ [NP, D]) -> [NP]`` inside.

  The first call scores the initial population and seeds evosax's state with it
  (its ``init``); later calls ask, clip, score and tell. Both paths are in one
  function so the evaluator is compiled once.
  """
  strategy, params = _evosax_strategy(config, dimension)
  initial = sample_uniform(jax.random.PRNGKey(config.seed), (config.population, dimension), config.epsilon)

  def generation(carry: EvosaxCarry, key: jax.Array) -> EvosaxCarry:
    ask_key, eval_key, tell_key = jax.random.split(key, 3)
    asked, _ = strategy.ask(ask_key, carry.state, params)
    candidates = jnp.where(carry.started, project(asked, config.epsilon), initial)
    fitness = sanitize_fitness(score(eval_key, candidates))
    told, _ = strategy.tell(tell_key, candidates, fitness, carry.state, params)
    seeded = strategy.init(tell_key, candidates, fitness, params)
    state = jax.tree.map(lambda a, b: jnp.where(carry.started, a, b), told, seeded)
    return EvosaxCarry(state, jnp.bool_(True))

  empty = strategy.init(jax.random.PRNGKey(0), initial, jnp.full(config.population, jnp.inf), params)
  return generation, EvosaxCarry(empty, jnp.bool_(False))


def run_evosax(config: RaceConfig, victim: Victim) -> dict:
  """evosax's DE on this project's evaluator: a jitted generation step driven from the host."""
  launch = time.perf_counter()
  fitness = make_fitness(victim.env, victim.policy, num_rollouts=config.rollouts, horizon=config.horizon)
  generation, carry = _evosax_generation(config, victim.env.action_size, lambda k, d: fitness(k, d).mean_return)
  key = jax.random.PRNGKey(config.seed + 1)
  compiled = jax.jit(generation).lower(carry, key).compile()
  setup_s = time.perf_counter() - launch
  curve, search_s, g = [], 0.0, 0
  while search_s < config.seconds and (config.max_generations is None or g <= config.max_generations):
    start = time.perf_counter()
    carry = jax.block_until_ready(compiled(carry, jax.random.fold_in(key, g)))
    search_s += time.perf_counter() - start
    best_fitness, best_delta = jax.device_get((carry.state.best_fitness, carry.state.best_solution))
    curve.append(_point(g, (g + 1) * config.population, time.perf_counter() - launch, search_s, best_fitness,
                        best_delta))
    g += 1
  return {"setup_s": setup_s, "setup_kind": "compile", "curve": curve,
          "stopped_by": "seconds" if search_s >= config.seconds else "generations",
          "searcher_s_per_generation": _searcher_cost_evosax(config, victim.env.action_size)}


def _time_jitted(step, carry, key, repeats: int = 20) -> float:
  """Median seconds of a jitted ``step(carry, key) -> carry`` (compiled first, untimed)."""
  compiled = jax.jit(step).lower(carry, key).compile()
  carry = jax.block_until_ready(compiled(carry, key))
  seconds = []
  for i in range(repeats):
    start = time.perf_counter()
    carry = jax.block_until_ready(compiled(carry, jax.random.fold_in(key, i)))
    seconds.append(time.perf_counter() - start)
  return statistics.median(seconds)


def _searcher_cost_evosax(config: RaceConfig, dimension: int) -> float:
  """One evosax generation with a random objective: the searcher's own seconds per generation."""
  generation, carry = _evosax_generation(config, dimension, lambda k, d: jax.random.normal(k, d.shape[:1]))
  return _time_jitted(generation, carry, jax.random.PRNGKey(0))


def _searcher_cost_de(config: RaceConfig, dimension: int) -> float:
  """One ask + tell of this project's DE with a random objective, seconds."""
  method = make_de(dimension, DEConfig(config.epsilon, config.population))

  def step(state, key):
    candidates, state = method.ask(key, state)
    return method.tell(state, candidates, jax.random.normal(key, candidates.shape[:1]))

  return _time_jitted(step, method.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))


# --- the CPU contestants (MuJoCo C + numpy policy in worker processes) ----------------------------------

_WORKER: dict = {}


def _init_cpu_worker(robot: str, physics, numpy_params: tuple, core: int | None) -> None:
  if core is not None:
    os.sched_setaffinity(0, {core})
  _WORKER.update(robot=reference.make_reference(robot, physics), policy=reference.numpy_policy(numpy_params))


def _episodes(delta: np.ndarray, seeds: tuple, horizon: int) -> reference.Episodes:
  deltas = np.tile(np.asarray(delta, np.float64), (len(seeds), 1))
  return reference.run_episodes(_WORKER["robot"], _WORKER["policy"], deltas, seeds, horizon)


def cpu_objective(delta: np.ndarray, seeds: tuple, horizon: int) -> float:
  """Mean return of δ over the episodes ``seeds`` (+inf if any diverged: never selected)."""
  episodes = _episodes(delta, seeds, horizon)
  return float("inf") if episodes.diverged.any() else float(episodes.returns.mean())


def _timed_candidate(args) -> tuple[float, float]:
  """(seconds, mean episode length) of one candidate's M episodes."""
  delta, seeds, horizon = args
  start = time.perf_counter()
  episodes = _episodes(delta, seeds, horizon)
  return time.perf_counter() - start, float(episodes.lengths.mean())


@contextlib.contextmanager
def cpu_pool(config: RaceConfig, victim: Victim, workers: int, pin_core: bool = False):
  """A spawned process pool whose workers hold the MuJoCo C robot and the numpy policy.

  Spawn, not fork: this process has started JAX's threads. Workers get one BLAS
  thread each (the policy's matrix products would otherwise spread over every
  core) and JAX on the CPU (it only builds the model there; 16 processes would
  exhaust a GPU); with ``pin_core`` the single worker is pinned to one core.
  """
  child_env = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "JAX_PLATFORMS": "cpu"}
  saved = {name: os.environ.get(name) for name in child_env}
  os.environ.update(child_env)  # spawned children copy the environment at start
  core = min(os.sched_getaffinity(0)) if pin_core else None
  try:
    pool = multiprocessing.get_context("spawn").Pool(
        workers, initializer=_init_cpu_worker, initargs=(config.robot, victim.env.physics, victim.numpy_params, core))
  finally:
    for name, value in saved.items():
      if value is None:
        os.environ.pop(name)
      else:
        os.environ[name] = value
  try:
    pool.map(_timed_candidate, [(np.zeros(victim.env.action_size), (0,), 1)] * workers)  # wait until loaded
    yield pool
  finally:
    pool.terminate()
    pool.join()


def run_scipy(config: RaceConfig, victim: Victim) -> dict:
  """scipy's differential_evolution over a pool of ``config.workers``, a point per population scored."""
  from scipy.optimize import differential_evolution

  launch = time.perf_counter()
  dimension = victim.env.action_size
  popsize = max(1, round(config.population / dimension))  # scipy's population is popsize × D
  curve, best = [], {"fitness": np.inf, "delta": np.zeros(dimension)}
  with cpu_pool(config, victim, config.workers) as pool:
    setup_s = time.perf_counter() - launch

    def mapper(func, candidates):  # scipy's `workers`: a map-like callable; this one also records the curve
      candidates = list(candidates)
      values = pool.map(func, candidates)
      index = int(np.argmin(values))
      if values[index] < best["fitness"]:
        best.update(fitness=values[index], delta=candidates[index])
      now = time.perf_counter() - launch
      curve.append(_point(len(curve), (len(curve) + 1) * len(candidates), now, now - setup_s, best["fitness"],
                          best["delta"]))
      return values

    def stop_at_cap(intermediate_result):
      return curve[-1]["search_seconds"] >= config.seconds

    result = differential_evolution(
        cpu_objective, [(-config.epsilon, config.epsilon)] * dimension,
        args=(tuple(range(config.rollouts)), config.horizon), strategy="best1bin",
        maxiter=config.max_generations or 1_000_000, popsize=popsize, tol=0.0, mutation=(0.5, 1),
        recombination=0.7, rng=config.seed, callback=stop_at_cap, polish=False, updating="deferred", workers=mapper)
  return {"setup_s": setup_s, "setup_kind": f"process pool of {config.workers} started, robot and policy loaded",
          "curve": curve, "stopped_by": result.message, "population": popsize * dimension, "popsize": popsize,
          "scipy_best_fitness": float(result.fun), "workers": config.workers}


def _time_one_core(pool, deltas: np.ndarray, config: RaceConfig, candidates_per_generation: int) -> dict:
  """Seconds per generation at the cost of ``deltas`` (a subset of the generation), on one core."""
  seeds = tuple(range(config.rollouts))
  timed = pool.map(_timed_candidate, [(delta, seeds, config.horizon) for delta in deltas], chunksize=1)
  seconds = [s for s, _ in timed]
  return {"subset_candidates": len(deltas), "seconds": seconds, "mean_episode_steps": float(np.mean([n for _, n in timed])),
          "generation_s": float(np.mean(seconds)) * candidates_per_generation}


def run_one_core(config: RaceConfig, victim: Victim, engine_part: dict | None) -> dict:
  """The paper's loop on one core, timed on subsets of the engine's first (and last) generation."""
  method = make_de(victim.env.action_size, DEConfig(config.epsilon, config.population))
  init_key, run_key = jax.random.split(jax.random.PRNGKey(config.seed))  # run_search's key schedule
  ask_key, _ = jax.random.split(jax.random.fold_in(run_key, 0))
  first, _ = method.ask(ask_key, method.init(init_key))  # generation 1: NP trials, then NP targets
  first = np.asarray(first)
  subset = first[np.arange(config.one_core_subset) * len(first) // config.one_core_subset]
  with cpu_pool(config, victim, 1, pin_core=True) as pool:
    timings = {"first_generation": _time_one_core(pool, subset, config, method.batch_size)}
    if engine_part is not None:  # its final population: the last generation's targets (trials lie close)
      final = np.asarray(engine_part["final_population"])
      final = final[np.arange(config.one_core_subset) * len(final) // config.one_core_subset]
      timings["last_generation"] = _time_one_core(pool, final, config, method.batch_size)
      timings["last_generation"]["engine_generation"] = engine_part["curve"][-1]["generation"]
  return {"setup_s": 0.0, "setup_kind": "none", "curve": [], "stopped_by": "extrapolated", "timings": timings}


def run_contestant(name: str, config: RaceConfig, victim: Victim, out: Path) -> dict:
  """Runs one contestant and writes its part (with provenance) to ``parts_dir(out)``."""
  folder = parts_dir(out, config)
  if name == "engine":
    part = run_engine(config, victim, compacted=False)
  elif name == "engine_compacted":
    part = run_engine(config, victim, compacted=True)
  elif name == "evosax":
    part = run_evosax(config, victim)
  elif name == "scipy":
    part = run_scipy(config, victim)
  elif name == "one_core":
    engine_file = folder / "engine.json"
    engine_part = json.loads(engine_file.read_text()) if engine_file.is_file() else None
    part = run_one_core(config, victim, engine_part)
  else:
    raise ValueError(f"unknown contestant {name!r}; choose from {', '.join(CONTESTANTS)}")
  variant = VARIANTS["engine"] + (f"; compaction every {config.compaction.segment} steps, {config.compaction.levels} "
                                   "halvings" if name == "engine_compacted" else "")
  part = {"contestant": name, "label": LABELS[name], "variant": VARIANTS.get(name, variant),
          "config": config_json(config), "cpu_count": len(os.sched_getaffinity(0)), **part, **provenance.provenance()}
  folder.mkdir(parents=True, exist_ok=True)
  provenance.write_json(folder / f"{name}.json", part)
  return part


# --- merge: held-out scores, time to target, report ------------------------------------------------------


def extrapolate_one_core(one_core: dict, engine: dict) -> list[dict]:
  """The engine's best δ per generation at one-core seconds per generation (interpolated linearly in the
  generation between the first and the last generation timed, when both were)."""
  timings = one_core["timings"]
  first = timings["first_generation"]["generation_s"]
  last = timings.get("last_generation")
  curve, elapsed = [], 0.0
  for point in engine["curve"]:
    g = point["generation"]
    span = (last["engine_generation"] - 1) if last else 0
    per_generation = first + (last["generation_s"] - first) * min(g - 1, span) / span if span > 0 else first
    elapsed += per_generation
    curve.append({**point, "seconds": elapsed, "search_seconds": elapsed, "extrapolated": True})
  return curve


def load_parts(folder: Path) -> dict[str, dict]:
  """The contestants' parts in race order; raises ValueError if none, or if their sizes differ."""
  parts = {name: json.loads((folder / f"{name}.json").read_text()) for name in CONTESTANTS
           if (folder / f"{name}.json").is_file()}
  if not parts:
    raise ValueError(f"no contestant parts in {folder}: run some contestants first (--contestants)")
  configs = {json.dumps({k: v for k, v in p["config"].items() if k not in ("seconds", "workers")}, sort_keys=True)
             for p in parts.values()}
  if len(configs) > 1:
    raise ValueError(f"the parts in {folder} were run at different sizes; rerun them with one configuration")
  if "one_core" in parts:
    if "engine" not in parts:
      raise ValueError("the one_core contestant extrapolates the engine's generations: run the engine contestant too")
    parts["one_core"]["curve"] = extrapolate_one_core(parts["one_core"], parts["engine"])
  return parts


def score_held_out(config: RaceConfig, victim: Victim, parts: dict[str, dict]) -> dict:
  """δ = 0 and every distinct recorded best δ, scored in one batch on the same fresh held-out rollouts.

  Adds ``held_out_index`` and ``held_out_return`` to every curve point; returns the batch.
  """
  index = {(0.0,) * victim.env.action_size: 0}
  for part in parts.values():
    for point in part["curve"]:
      point["held_out_index"] = index.setdefault(tuple(point["best_delta"]), len(index))
  deltas = jnp.asarray(list(index), jnp.float32)  # [K, D], δ = 0 first
  batch = len(index) * config.held_out
  fitness = make_fitness(victim.env, victim.policy, num_rollouts=config.held_out, horizon=config.horizon,
                         chunk_size=HELD_OUT_CHUNK if batch > HELD_OUT_CHUNK else None)
  start = time.perf_counter()
  evaluation = jax.block_until_ready(jax.jit(fitness)(jax.random.PRNGKey(HELD_OUT_SEED), deltas))
  returns = np.asarray(evaluation.mean_return, np.float64)
  for part in parts.values():
    for point in part["curve"]:
      point["held_out_return"] = float(returns[point["held_out_index"]])
  return {"seed": HELD_OUT_SEED, "rollouts": config.held_out, "horizon": config.horizon,
          "common_random_numbers": True, "candidates": len(index), "seconds": time.perf_counter() - start,
          "unattacked_return": float(returns[0]), "deltas": np.asarray(deltas).tolist(), "returns": returns.tolist(),
          "fall_rate": np.asarray(evaluation.fell, np.float64).mean(axis=1).tolist()}


def time_to_target(curve: list[dict], target_return: float) -> dict | None:
  """The first point whose best δ's held-out return is ≤ ``target_return`` (None if none)."""
  for point in curve:
    if point["held_out_return"] <= target_return:
      return {key: point[key] for key in ("seconds", "search_seconds", "generation", "evaluations", "held_out_return")}
  return None


DEEPER_FRACTIONS = (0.45, 0.4, 0.35, 0.3)


def deeper_targets(contestants: dict[str, dict], unattacked: float,
                   fractions: tuple[float, ...] = DEEPER_FRACTIONS) -> list[str]:
  """One line per fraction: each contestant's time to a held-out return ≤ fraction × ``unattacked``.

  A contestant that never gets there is given as "> its last point's seconds", and its ratio to the engine as a
  lower bound; where the engine itself never gets there, no ratio is given.
  """
  lines = []
  for fraction in fractions:
    engine = time_to_target((contestants.get("engine") or {}).get("curve", []), fraction * unattacked)
    cells = []
    for c in contestants.values():
      if not c["curve"]:
        continue
      hit = time_to_target(c["curve"], fraction * unattacked)
      seconds = hit["seconds"] if hit else c["curve"][-1]["seconds"]
      cell = f"{c['label']} {seconds:.4g} s" if hit else f"{c['label']} > {seconds:.4g} s"
      if engine and c is not contestants.get("engine"):
        cell += f" ({'' if hit else '≥ '}{seconds / engine['seconds']:.3g}×)"
      cells.append(cell)
    lines.append(f"To ≤ {100 * fraction:.0f} % of unattacked ({fraction * unattacked:.4g}), incl. compile / "
                 f"set-up: {'; '.join(cells)}.")
  return lines


def _ratio(value: float | None, reference_value: float | None) -> str:
  return f"{value / reference_value:.3g}×" if value is not None and reference_value else "—"


def report_rows(contestants: dict[str, dict]) -> list[list[str]]:
  engine = (contestants.get("engine") or {}).get("time_to_target")
  rows = []
  for c in contestants.values():
    hit = c["time_to_target"]
    if hit is None:
      last = c["curve"][-1] if c["curve"] else None
      missed = (f"not reached within {last['seconds']:.4g} s (last held-out {last['held_out_return']:.4g})"
                if last else "no generation finished")
      rows.append([c["label"], missed, "—", "—", "—"])
      continue
    ratio = (f"{_ratio(hit['seconds'], engine and engine['seconds'])} / "
             f"{_ratio(hit['search_seconds'], engine and engine['search_seconds'])}")
    rows.append([c["label"], f"{hit['seconds']:.4g}", f"{hit['search_seconds']:.4g}",
                 f"{hit['generation']} ({hit['evaluations']})", ratio])
  return rows


def plot(path: Path, contestants: dict[str, dict], held_out: dict, target_return: float, target: float) -> None:
  """Best-so-far held-out return vs seconds since each contestant started (log x), the target line."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, ax = plt.subplots(figsize=(8, 4.5))
  for name, c in contestants.items():
    if c["curve"]:
      seconds = [p["seconds"] for p in c["curve"]]
      ax.step(seconds, [p["held_out_return"] for p in c["curve"]], where="post", marker=".", label=c["label"],
              linestyle="--" if name == "one_core" else "-")
  ax.axhline(held_out["unattacked_return"], color="grey", linestyle=":", label="unattacked")
  ax.axhline(target_return, color="black", linestyle="--", linewidth=0.8, label=f"{100 * target:.0f} % of unattacked")
  ax.set(xscale="log", xlabel="seconds since the contestant started (compile / set-up included)",
         ylabel=f"held-out return of best δ ({held_out['rollouts']} rollouts)")
  ax.legend(fontsize=7)
  fig.tight_layout()
  temp = path.with_name(f".{path.name}.tmp.png")
  fig.savefig(temp, dpi=120)
  plt.close(fig)
  os.replace(temp, path)


def merge(out: Path, config: RaceConfig, victim: Victim, target: float) -> Path:
  """Scores the parts in ``parts_dir(out)`` and writes ``search_race[_quick].json/.md/.png`` to ``out``."""
  parts = load_parts(parts_dir(out, config))
  held_out = score_held_out(config, victim, parts)
  target_return = target * held_out["unattacked_return"]
  for part in parts.values():
    part["time_to_target"] = time_to_target(part["curve"], target_return)
  name = "search_race_quick" if config.quick else "search_race"
  payload = {"benchmark": "search_race", "quick": config.quick, "config": config_json(config),
             "target_fraction": target, "target_return": target_return, "held_out": held_out,
             "package_versions": {p: _version(p) for p in ("evosax", "scipy")}, "contestants": parts}
  notes = [
      f"{config.robot}, ε = {config.epsilon}, NP = {config.population}, M = {config.rollouts}, T = {config.horizon}; "
      f"time to target: first time the best δ's return on {config.held_out} fresh held-out rollouts (the same for "
      f"every contestant, scored after the race by the engine in one batch) is ≤ {100 * target:.0f} % of the "
      f"unattacked {held_out['unattacked_return']:.4g} on them. Search-only excludes compile / set-up.",
      "Ratios: contestant time / engine time, compile included / search only, within this run.",
      *[f"{parts[n]['label']}: {parts[n]['variant']}; set-up {parts[n]['setup_s']:.3g} s "
        f"({parts[n]['setup_kind']}); device {parts[n]['device']['kind']}, host {parts[n]['host']}, "
        f"{parts[n]['cpu_count']} cores." for n in parts],
  ]
  if "scipy" in parts:
    notes.append(f"scipy ran its own DE variant (no target re-scoring, its own initialization) with a population of "
                 f"{parts['scipy']['population']} (popsize {parts['scipy']['popsize']} × D), over "
                 f"{parts['scipy']['workers']} workers; its δ are scored by the same held-out evaluator.")
  if "one_core" in parts:
    t = parts["one_core"]["timings"]
    notes.append("One core is extrapolated, not run: (the engine's generations) × (one-core seconds per generation: "
                 f"{t['first_generation']['generation_s']:.4g} s at the first generation"
                 + (f", {t['last_generation']['generation_s']:.4g} s at the engine's last" if "last_generation" in t
                    else "") + f", each timed on {config.one_core_subset} of its {2 * config.population} candidates).")
  notes += deeper_targets(parts, held_out["unattacked_return"])
  for n in ("engine", "evosax"):
    if n in parts:
      notes.append(f"{parts[n]['label']}: the searcher's own ask + tell costs {1e3 * parts[n]['searcher_s_per_generation']:.3g} "
                   "ms per generation.")
  header = ["contestant", "time to target incl. compile / set-up (s)", "search only (s)",
            "generations (candidates scored)", "vs engine (incl. / search only)"]
  path = common.write_results(out, name, payload, report_rows(parts), header, notes)
  plot(out / f"{name}.png", parts, held_out, target_return, target)
  return path


def _version(package: str) -> str:
  try:
    return metadata.version(package)
  except metadata.PackageNotFoundError:
    return "not installed"


def main(argv=None) -> None:
  p = common.add_physics_flag(common.parser(__doc__.splitlines()[0]))
  p.add_argument("--contestants", default=",".join(CONTESTANTS), help=f"comma-separated subset of {CONTESTANTS}")
  p.add_argument("--seconds", type=float, default=None, help="search-time cap per contestant (default 150; quick 60)")
  p.add_argument("--robot", default="ant", help="ant (NP 120) or humanoid (NP 255)")
  p.add_argument("--target", type=float, default=0.5, help="target: held-out return ≤ this × unattacked")
  p.add_argument("--no-merge", action="store_true", help="only run and save the contestants' parts")
  p.add_argument("--merge-only", action="store_true", help="only score the saved parts and write the report")
  args = p.parse_args(argv)
  config = race_config(args)
  names = [n.strip() for n in args.contestants.split(",") if n.strip()]
  unknown = sorted(set(names) - set(CONTESTANTS))
  if unknown:
    raise ValueError(f"unknown contestants {unknown}; choose from {', '.join(CONTESTANTS)}")
  victim = load_victim(config.robot, config.physics)
  if not args.merge_only:
    for name in sorted(names, key=CONTESTANTS.index):
      part = run_contestant(name, config, victim, args.out)
      last = part["curve"][-1] if part["curve"] else {}
      print(f"{name}: set-up {part['setup_s']:.1f} s, {len(part['curve'])} generations, "
            f"in-search best {last.get('in_search_fitness', float('nan')):.4g}", flush=True)
  if not args.no_merge:
    path = merge(args.out, config, victim, args.target)
    print(path.with_suffix(".md").read_text())


if __name__ == "__main__":
  main()
