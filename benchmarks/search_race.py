"""Search race: wall-clock to 50, 40, 35 and 30 % of the unattacked return, this engine's searches against
the peers a user would pick.

    python -m benchmarks.search_race [--quick] [--contestants engine,de_race,scipy] [--cap-s 150] [--no-merge]
    python -m benchmarks.search_race --merge-only        # score the saved parts, write the report

The same attack for every contestant: the shipped policy of ``--robot`` (Ant),
ε = 0.5, NP = 120 (Humanoid 255) candidates, fitness = mean return over M = 100
rollouts of T = 1000 steps. Contestants (variants: ``VARIANTS``):

* ``engine`` / ``engine_compacted``: :func:`run_search` with this project's DE
  (Alg. 2: trials and targets re-scored each generation), plain or with
  :class:`Compaction`, one generation per chunk.
* ``de_race``: racing DE (:mod:`mjx_attack.search.de_race`) on the same driver.
* ``evosax``: evosax's DifferentialEvolution at the paper's constants, and
  ``evosax_<strategy>`` (``evosax_CMA_ES``, ...): an evosax strategy at its
  defaults, both as this engine's ``evosax:<strategy>`` methods on its driver
  and evaluator.
* ``scipy``: ``scipy.optimize.differential_evolution`` on MuJoCo C rollouts with
  the numpy policy, over a process pool on every core (scipy's own variant).
* ``one_core``: the paper's loop on one core (MuJoCo C, Alg. 2): a subset of
  one generation's candidates is timed and the engine's generations are
  extrapolated at that cost.
* ``<name>_warm``: an engine contestant run in a process whose compilation cache
  an earlier run filled (the GPU queue primes it first): the warm launch.

Each contestant records (seconds since it started, compile or set-up included;
search seconds; best δ so far) after every generation into
``<out>/search_race_parts/<name>.json``, so contestants can run in separate
processes (or GPU calls) and be merged (:mod:`benchmarks.search_race_report`).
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
from pathlib import Path

import jax
import numpy as np

from benchmarks import common
from benchmarks import search_race_report as race_report
from benchmarks.victims import victim_physics
from mjx_attack import provenance, reference
from mjx_attack.compaction import Compaction
from mjx_attack.envs import make_env
from mjx_attack.fitness import make_fitness
from mjx_attack.physics import DEFAULT_PHYSICS
from mjx_attack.policies import load_policy
from mjx_attack.robots import paper_population, robot_names
from mjx_attack.search import Budget, DEConfig, make_de, make_method, run_search

WARM = "_warm"  # a contestant run again in a process whose compilation cache an earlier run filled
# contestant -> (method, options, compacted): the engine's methods on its evaluator
PAPER_DE_OPTIONS = {"elitism": True, "crossover_rate": 0.7, "differential_weight_min": 0.5,
                    "differential_weight_max": 1.0}
ENGINE_CONTESTANTS = {
    "engine": ("de", {}, False), "engine_compacted": ("de", {}, True), "de_race": ("de-race", {}, False),
    "evosax": ("evosax:DifferentialEvolution", PAPER_DE_OPTIONS, False),
}
BEST_EVOSAX = ("evosax_CMA_ES", "evosax_SNES", "evosax_PSO")  # at evosax's defaults
CONTESTANTS = ("engine", "engine_compacted", "de_race", "evosax", *BEST_EVOSAX, "scipy", "one_core")  # one_core
# reads engine's part, so it runs after it
LABELS = {
    "engine": "this engine (DE, Alg. 2)", "engine_compacted": "this engine + compaction",
    "de_race": "this engine, racing DE (de-race)", "evosax": "evosax DE (paper's constants) + this evaluator",
    "scipy": "scipy DE, MuJoCo C on all cores", "one_core": "paper's loop, MuJoCo C on one core (extrapolated)",
}
VARIANTS = {
    "engine": "Alg. 2: best-ever base, F ~ U(0.5, 1] per trial, CR 0.7, trials and targets re-scored on fresh "
              "common rollouts every generation (2·NP candidates per generation)",
    "de_race": "Alg. 2's mutation, crossover and selection; each trial and its target on common rollouts in stages "
               "of 10 %, 30 % and 100 % of M, pairs decided by a paired t-test (Bonferroni, α = 0.05) stop, "
               "undecided ones go on to M; a later stage rolls out 25 % or 100 % of the pairs, the smaller that "
               "holds the running ones (mjx_attack.search.de_race)",
    "evosax": "evosax DifferentialEvolution through this engine's driver (mjx_attack.search.evosax_method): "
              "elitism=True (base = the population's best by its stored score), crossover_rate=0.7, "
              "differential_weight_min/max = 0.5/1.0 (one F per generation, U[0.5, 1)); no target re-scoring (NP "
              "candidates per generation, fresh common rollouts each); initial population uniform in the box, "
              "scored first; δ = ε·clip(u, −1, 1)",
    "evosax_defaults": "evosax's defaults through this engine's driver (mjx_attack.search.evosax_method): NP "
                       "candidates per generation on fresh common rollouts, δ = ε·clip(u, −1, 1), distribution "
                       "strategies start at δ = 0",
    "scipy": "scipy's own DE: best1bin, mutation=(0.5, 1) (one F per generation), recombination=0.7, "
             "popsize × D members, Latin-hypercube initialization, no target re-scoring, deferred updating, "
             "tol=0 (stops only at the time cap), polish=False; the objective is deterministic: every call "
             "uses the same M episode seeds (common random numbers), episodes end at their fall",
    "one_core": "Alg. 2 as the engine runs it, MuJoCo C + numpy policy on one pinned core: seconds per "
                "generation measured on a subset of the first generation's 2·NP candidates (and of the "
                "engine's final population when its part is present), the engine's generations extrapolated",
}


def label_and_variant(name: str, config) -> tuple[str, str]:
  """A contestant's label and the variant it runs."""
  base, warm = name.removesuffix(WARM), " (warm)" if name.endswith(WARM) else ""
  if base.startswith("evosax_"):
    return f"evosax {base.removeprefix('evosax_')} (defaults) + this evaluator{warm}", VARIANTS["evosax_defaults"]
  variant = VARIANTS.get(base, VARIANTS["engine"])
  if base == "engine_compacted":
    variant += f"; compaction every {config.compaction.segment} steps, {config.compaction.levels} halvings"
  return LABELS[base] + warm, variant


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
  references = robot_names("mujoco_c_reference")
  if args.robot not in references:
    raise ValueError(f"--robot must be one of {', '.join(references)}, got {args.robot!r}")
  physics = victim_physics(args.robot, args.physics)
  if args.quick:
    # M = 4: de_race's stages are 2 then 4 rollouts (one look)
    return RaceConfig(args.robot, 0.5, 4, 4, 20, 4, args.cap_s or 60.0, 3, 2, 2, Compaction(segment=5, levels=0),
                      quick=True, physics=physics)
  return RaceConfig(args.robot, 0.5, paper_population(args.robot), 100, 1000, 200, args.cap_s or 150.0,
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


def engine_contestant(name: str) -> tuple[str, dict, bool]:
  """(the method name, its options, compacted) of a contestant on this engine's driver and evaluator."""
  base = name.removesuffix(WARM)
  if base in ENGINE_CONTESTANTS:
    return ENGINE_CONTESTANTS[base]
  if base.startswith("evosax_"):
    return f"evosax:{base.removeprefix('evosax_')}", {}, False
  raise ValueError(f"unknown contestant {name!r}; choose from {', '.join(CONTESTANTS)}, evosax_<strategy> "
                   f"(evosax 0.3's names), each also as <name>{WARM}")


def run_engine(config: RaceConfig, victim: Victim, name: str) -> dict:
  """A method through run_search on this project's evaluator, one generation per chunk, a point after each."""
  method_name, options, compacted = engine_contestant(name)
  launch = time.perf_counter()
  fitness = make_fitness(victim.env, victim.policy, num_rollouts=config.rollouts, horizon=config.horizon,
                         compaction=config.compaction if compacted else None)
  method = make_method(method_name, victim.env.action_size, config.epsilon, population_size=config.population,
                       options=options)
  curve = []

  def record(snapshot):
    best = jax.device_get(snapshot["state"].best)
    curve.append(_point(snapshot["generation"], snapshot["generation"] * method.batch_size,
                        time.perf_counter() - launch, snapshot["elapsed_s"], best.fitness, best.params))

  result = run_search(method, fitness, jax.random.PRNGKey(config.seed),
                      Budget(max_generations=config.max_generations, max_seconds=config.seconds),
                      generations_per_chunk=1, on_chunk=record)
  part = {"setup_s": result.compile_seconds, "setup_kind": "compile", "curve": curve, "stopped_by": result.stopped_by,
          "method": method_name, "method_options": options,
          "rollouts": result.history["rollouts"].tolist(),
          "compilation_cache": jax.config.jax_compilation_cache_dir,
          "searcher_s_per_generation": None if method.evaluate else _searcher_cost(method)}
  if hasattr(result.state, "counters"):  # de-race: pairs stopped by the test, rollouts of use
    counters = jax.device_get(result.state.counters)
    part["race_counters"] = {f: np.asarray(getattr(counters, f)).tolist() for f in ("stopped", "needed_rollouts")}
  if method_name == "de":
    part["final_population"] = np.asarray(result.state.population).tolist()
  return part


def _searcher_cost(method) -> float:
  """Median seconds of one jitted ask + tell with a random objective: the searcher's own cost per generation."""
  def step(state, key):
    candidates, state = method.ask(key, state)
    return method.tell(state, candidates, jax.random.normal(key, candidates.shape[:1]))

  state, key = method.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(1)
  compiled = jax.jit(step).lower(state, key).compile()
  state = jax.block_until_ready(compiled(state, key))
  seconds = []
  for i in range(20):
    start = time.perf_counter()
    state = jax.block_until_ready(compiled(state, jax.random.fold_in(key, i)))
    seconds.append(time.perf_counter() - start)
  return statistics.median(seconds)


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
  if name == "scipy":
    part = run_scipy(config, victim)
  elif name == "one_core":
    engine_file = folder / "engine.json"
    engine_part = json.loads(engine_file.read_text()) if engine_file.is_file() else None
    part = run_one_core(config, victim, engine_part)
  else:
    part = run_engine(config, victim, name)
  label, variant = label_and_variant(name, config)
  part = {"contestant": name, "label": label, "variant": variant, "config": config_json(config),
          "cpu_count": len(os.sched_getaffinity(0)), **part, **provenance.provenance()}
  folder.mkdir(parents=True, exist_ok=True)
  provenance.write_json(folder / f"{name}.json", part)
  return part


def contestant_names(text: str) -> list[str]:
  """The comma-separated contestants, in race order (one_core after engine); ValueError naming an unknown one."""
  names = [n.strip() for n in text.split(",") if n.strip()]
  for name in names:
    if name not in ("scipy", "one_core"):
      engine_contestant(name)
  order = lambda n: (CONTESTANTS.index(n) if n in CONTESTANTS else len(CONTESTANTS), n)
  return sorted(names, key=order)


def main(argv=None) -> None:
  p = common.add_physics_flag(common.parser(__doc__.splitlines()[0]))
  p.add_argument("--contestants", default=",".join(CONTESTANTS),
                 help=f"comma-separated: {', '.join(CONTESTANTS)}, evosax_<strategy>, any engine one as <name>{WARM}")
  p.add_argument("--cap-s", "--seconds", dest="cap_s", type=float, default=None,
                 help="search-time cap per contestant, compile excluded (default 150; quick 60)")
  p.add_argument("--robot", default="ant", help="ant (NP 120) or humanoid (NP 255)")
  p.add_argument("--target", type=float, default=0.5, help="the table's target: held-out return ≤ this × unattacked "
                 "(the report also gives 50, 40, 35 and 30 %)")
  p.add_argument("--no-merge", action="store_true", help="only run and save the contestants' parts")
  p.add_argument("--merge-only", action="store_true", help="only score the saved parts and write the report")
  args = p.parse_args(argv)
  config = race_config(args)
  names = contestant_names(args.contestants)
  victim = load_victim(config.robot, config.physics)
  if not args.merge_only:
    for name in names:
      part = run_contestant(name, config, victim, args.out)
      last = part["curve"][-1] if part["curve"] else {}
      print(f"{name}: set-up {part['setup_s']:.1f} s, {len(part['curve'])} generations, "
            f"in-search best {last.get('in_search_fitness', float('nan')):.4g}", flush=True)
  if not args.no_merge:
    name = "search_race_quick" if config.quick else "search_race"
    path = race_report.merge(args.out, parts_dir(args.out, config), name, config, config_json(config), victim,
                             args.target, CONTESTANTS)
    print(path.with_suffix(".md").read_text())


if __name__ == "__main__":
  main()
