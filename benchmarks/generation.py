"""One paper-sized Ant DE generation: the GPU engine against the baselines a user would run.

    python -m benchmarks.generation [--quick]

A generation scores 2·NP candidates (NP trials + NP re-scored targets) × M
rollouts × T steps: 240 × 100 × 1000 = 24M env steps for Ant. Baselines:

* cpu_one_core: MuJoCo C + numpy policy, rollouts one after another (the paper's setup);
* cpu_all_cores: the same over a process pool on every core;
* gpu_naive: the MJX evaluator jitted for one candidate (M rollouts) and looped
  over candidates in Python.

Baselines time a subset of the generation's rollouts (or candidates) and scale
linearly to the whole generation; the JSON records the subset and the factor.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp

from benchmarks import common, cpu_baseline
from benchmarks.victims import victim
from mjx_attack.evaluate import make_fitness
from mjx_attack.search import DEConfig, make_de, make_chunk


def main(argv=None) -> None:
  args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
  population, rollouts, horizon = (4, 4, 20) if args.quick else (120, 100, 1000)
  cpu_subset = 2 if args.quick else 8
  parallel_subset = (2 if args.quick else 8) * os.cpu_count()
  naive_subset = 2 if args.quick else 6
  repeats = args.repeats or (1 if args.quick else 2)
  env, policy, description = victim("ant")
  candidates = 2 * population
  total_rollouts = candidates * rollouts

  fitness = make_fitness(env, policy, num_rollouts=rollouts, horizon=horizon)
  method = make_de(env.action_size, DEConfig(epsilon=0.3, population_size=population))
  state = method.init(jax.random.PRNGKey(0))
  chunk = make_chunk(method, fitness, 1)
  generation = common.time_compiled(
      lambda s, k: chunk(s, k, jnp.int32(0), jnp.int32(1))[1].best_fitness, state, jax.random.PRNGKey(1),
      repeats=repeats)

  single = make_fitness(env, policy, num_rollouts=rollouts, horizon=horizon)
  one = common.time_compiled(lambda k, d: single(k, d).mean_return, jax.random.PRNGKey(2),
                             jnp.zeros((1, env.action_size)), repeats=naive_subset)
  naive_s = sum(one["seconds"]) / naive_subset * candidates

  cpu_baseline.load("ant")
  serial = common.time_host(lambda: cpu_baseline.run_serial(cpu_subset, horizon), 1)
  serial_s = serial["median_s"] / cpu_subset * total_rollouts
  with cpu_baseline.make_pool() as pool:
    parallel = common.time_host(lambda: cpu_baseline.run_parallel(pool, parallel_subset, horizon), 1)
  parallel_s = parallel["median_s"] / parallel_subset * total_rollouts

  gpu_s = generation["median_s"]
  print(f"engine {gpu_s:.2f} s, naive {naive_s:.1f} s, one core {serial_s:.0f} s, all cores {parallel_s:.0f} s", flush=True)
  result = {
      "benchmark": "generation", "quick": args.quick, "env": "ant", "policy": description,
      "NP": population, "candidates_per_generation": candidates, "M": rollouts, "T": horizon,
      "env_steps_per_generation": total_rollouts * horizon, "cpu_count": os.cpu_count(),
      "gpu_engine": {**generation, "generation_s": gpu_s},
      "gpu_naive": {**one, "subset_candidates": naive_subset, "scaled_generation_s": naive_s},
      "cpu_one_core": {**serial, "subset_rollouts": cpu_subset, "scaled_generation_s": serial_s},
      "cpu_all_cores": {**parallel, "subset_rollouts": parallel_subset, "workers": os.cpu_count(),
                        "scaled_generation_s": parallel_s},
      "speedup_vs_cpu_one_core": serial_s / gpu_s,
      "speedup_vs_cpu_all_cores": parallel_s / gpu_s,
      "speedup_vs_gpu_naive": naive_s / gpu_s,
      "note": "baselines time a subset and scale linearly to the generation's rollouts/candidates",
  }
  table = [["GPU engine (one jitted generation)", f"{gpu_s:.2f}", "1×"],
           ["GPU naive (per-candidate loop)", f"{naive_s:.1f}", f"{naive_s / gpu_s:.0f}×"],
           [f"CPU all {os.cpu_count()} cores (MuJoCo C)", f"{parallel_s:.0f}", f"{parallel_s / gpu_s:.0f}×"],
           ["CPU one core (MuJoCo C, paper-style)", f"{serial_s:.0f}", f"{serial_s / gpu_s:.0f}×"]]
  name = "generation_quick" if args.quick else "generation"
  path = common.write_results(args.out, name, result, table, ["implementation", "seconds per generation", "vs engine"])
  print(path.with_suffix(".md").read_text())


if __name__ == "__main__":
  main()
