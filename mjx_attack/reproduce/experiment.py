"""The paper's experiments for one robot, sized to a GPU session, as one JSON.

Three stages, all on the batched engine:

1. **ε sweep** (Figs. 5–7, Table 1): DE at ε = 0.1, …, 0.5 as one
   :func:`~mjx_attack.search.make_sweep` (every ε's generation in one batch).
2. **Method comparison** (Figs. 3–4): random search, DE and FD at ε = 0.5, each
   given the same search wall-clock (the paper gives each the same minutes).
3. **Re-scoring**: δ = 0 and every best δ on N fresh rollouts the searches
   never saw (common random numbers across candidates): mean return, fall rate,
   time to fall, beside each δ's in-search score.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_attack import provenance
from mjx_attack.envs import actuator_names, make_env
from mjx_attack.evaluate import make_fitness, summarize
from mjx_attack.policies import load_policy
from mjx_attack.search import (PAPER_POPULATION_SIZE, Budget, DEConfig, make_de, make_method, make_sweep,
                               run_search)

EPSILONS = (0.1, 0.2, 0.3, 0.4, 0.5)  # the paper's Figs. 5-6 (ε = 0 is the unattacked policy)
COMPARE_EPSILON = 0.5
COMPARE_METHODS = ("random", "de", "fd")


@dataclasses.dataclass(frozen=True)
class RobotScale:
  """Sizes of one robot's reproduction.

  Attributes:
    population: DE's NP (and random search's batch is 2·NP, the same cost).
    rollouts: M, rollouts per candidate inside the searches (paper: 100).
    horizon: T (paper: 1000).
    sweep_generations: DE generations of the ε sweep.
    compare_seconds: search wall-clock given to each method in the comparison.
    rescore_rollouts: fresh rollouts per final δ (paper's box plots: 1000).
  """

  population: int
  rollouts: int
  horizon: int
  sweep_generations: int
  compare_seconds: float
  rescore_rollouts: int


# "gpu": one H100/H200 session for both robots (~4 min Ant, ~5 min Humanoid).
# "cpu": a smoke test of the whole pipeline at toy sizes.
SCALES: dict[str, dict[str, RobotScale]] = {
    "gpu": {
        "ant": RobotScale(PAPER_POPULATION_SIZE["ant"], 16, 1000, 12, 15.0, 1000),
        "humanoid": RobotScale(PAPER_POPULATION_SIZE["humanoid"], 8, 1000, 8, 25.0, 1000),
    },
    "cpu": {
        "ant": RobotScale(6, 2, 30, 2, 2.0, 8),
        "humanoid": RobotScale(6, 2, 20, 2, 2.0, 8),
    },
}
PAPER = {"ant": {"population": 120, "rollouts": 100, "horizon": 1000, "search_minutes": 1250},
         "humanoid": {"population": 255, "rollouts": 100, "horizon": 1000, "search_minutes": 2250}}


def _history(result) -> dict:
  return {name: result.history[name] for name in ("generation", "best_fitness", "generation_best",
                                                  "num_diverged", "rollouts", "env_steps", "elapsed_s")}


def run_robot(env_name: str, scale: RobotScale, seed: int = 0, log: Callable[[str], None] = print) -> dict:
  """Runs the three stages for ``env_name`` with its shipped policy; returns the result dict."""
  started = time.perf_counter()
  env = make_env(env_name)
  victim = load_policy(env_name, env)
  names = actuator_names(env)
  dimension = env.action_size
  fitness = make_fitness(env, victim.policy, num_rollouts=scale.rollouts, horizon=scale.horizon)
  sweep_key, compare_key, rescore_key = jax.random.split(jax.random.PRNGKey(seed), 3)
  counts = {"rollouts_per_candidate": scale.rollouts, "steps_per_rollout": scale.horizon}

  def progress(stage):
    last = [-1e9]

    def on_chunk(snapshot):  # at most one line per 5 s of search
      if snapshot["elapsed_s"] - last[0] < 5.0:
        return
      last[0] = snapshot["elapsed_s"]
      best = np.asarray(snapshot["logs"]["best_fitness"][-1])
      log(f"[{env_name}] {stage}: generation {snapshot['generation']}, {snapshot['elapsed_s']:.1f} s, "
          f"best {np.array2string(best, precision=1)}")
    return on_chunk

  # 1. The ε sweep: DE at every ε in one batch.
  sweep = make_sweep(lambda eps: make_de(dimension, DEConfig(eps, scale.population)), EPSILONS)
  sweep_result = run_search(sweep, fitness, sweep_key, Budget(max_generations=scale.sweep_generations),
                            generations_per_chunk=2, on_chunk=progress("sweep"), **counts)
  last = jax.device_get(sweep_result.state)
  final_population = np.asarray(last.lanes.population[-1]) * EPSILONS[-1]  # the ε = 0.5 lane, in δ units
  log(f"[{env_name}] sweep: {sweep_result.compile_seconds:.0f} s compile, {sweep_result.search_seconds:.0f} s search")

  # 2. The comparison at equal search wall-clock.
  comparison = {}
  for index, name in enumerate(COMPARE_METHODS):
    method = make_method(name, dimension, COMPARE_EPSILON, population_size=scale.population)
    result = run_search(method, fitness, jax.random.fold_in(compare_key, index),
                        Budget(max_seconds=scale.compare_seconds),
                        generations_per_chunk=1, on_chunk=progress(name), **counts)
    comparison[name] = {
        "best_delta": result.best_params, "in_search_fitness": result.best_fitness,
        "generations": int(result.history["generation"][-1]), "compile_s": result.compile_seconds,
        "search_s": result.search_seconds, "candidates_per_generation": method.batch_size,
        "history": _history(result),
    }
    log(f"[{env_name}] {name}: {result.history['generation'][-1]} generations in {result.search_seconds:.0f} s, "
        f"best {result.best_fitness:.1f}")

  # 3. Re-scoring on fresh rollouts: δ = 0, each ε's DE best, each method's best.
  labels = ["none"] + [f"de_eps_{eps}" for eps in EPSILONS] + [f"compare_{name}" for name in COMPARE_METHODS]
  deltas = np.concatenate([np.zeros((1, dimension)), sweep_result.best_params,
                           np.stack([comparison[name]["best_delta"] for name in COMPARE_METHODS])])
  in_search = [None, *np.asarray(sweep_result.best_fitness).tolist(),
               *[comparison[name]["in_search_fitness"] for name in COMPARE_METHODS]]
  rescore = make_fitness(env, victim.policy, num_rollouts=scale.rescore_rollouts, horizon=scale.horizon)
  deltas = jnp.asarray(deltas, jnp.float32)
  compile_start = time.perf_counter()
  compiled = jax.jit(rescore).lower(rescore_key, deltas).compile()
  rescore_start = time.perf_counter()
  evaluation = jax.block_until_ready(compiled(rescore_key, deltas))
  rescore_s, rescore_compile_s = time.perf_counter() - rescore_start, rescore_start - compile_start
  rescored = {label: {"delta": np.asarray(deltas[i]), "in_search_fitness": in_search[i], **summarize(evaluation, i)}
              for i, label in enumerate(labels)}
  log(f"[{env_name}] re-scored {len(labels)} δ on {scale.rescore_rollouts} fresh rollouts in {rescore_s:.0f} s")

  return {
      "env": env_name,
      "policy": str(victim.path),
      "actuators": list(names),
      "scale": dataclasses.asdict(scale),
      "paper": PAPER[env_name],
      "seed": seed,
      "epsilons": list(EPSILONS),
      "compare_epsilon": COMPARE_EPSILON,
      "sweep": {
          "best_delta": sweep_result.best_params, "in_search_fitness": sweep_result.best_fitness,
          "compile_s": sweep_result.compile_seconds, "search_s": sweep_result.search_seconds,
          "final_population_eps_0.5": final_population, "history": _history(sweep_result),
      },
      "comparison": comparison,
      "rescored": rescored,
      "rescore_s": rescore_s,
      "rescore_compile_s": rescore_compile_s,
      "wall_clock_s": time.perf_counter() - started,
      **provenance.provenance(),
  }
