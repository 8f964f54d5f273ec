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
The CPU baselines run the generation's own candidates (the DE trials and
targets the engine scores, spread evenly over the subset) and end each episode
at its fall, as a CPU search would; the engine steps every rollout for T steps
(fallen ones masked), so the JSON also records the fraction of its env steps
that belong to a living episode.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common, cpu_baseline
from benchmarks.victims import victim
from mjx_attack.fitness import make_fitness
from mjx_attack.search import DEConfig, make_de, make_chunk


def main(argv=None) -> None:
  args = common.add_physics_flag(common.parser(__doc__.splitlines()[0])).parse_args(argv)
  population, rollouts, horizon = (4, 4, 20) if args.quick else (120, 100, 1000)
  cpu_subset = 2 if args.quick else 48
  parallel_subset = (2 if args.quick else 32) * os.cpu_count()
  naive_subset = 2 if args.quick else 6
  repeats = args.repeats or (1 if args.quick else 2)
  env, policy, description = victim("ant", args.physics)
  candidates = 2 * population
  total_rollouts = candidates * rollouts

  fitness = make_fitness(env, policy, num_rollouts=rollouts, horizon=horizon)
  method = make_de(env.action_size, DEConfig(epsilon=0.3, population_size=population))
  state = method.init(jax.random.PRNGKey(0))
  chunk = make_chunk(method, fitness, 1)
  key = jax.random.PRNGKey(1)
  generation = common.time_compiled(
      lambda s, k: chunk(s, k, jnp.int32(0), jnp.int32(1))[1].best_fitness, state, key, repeats=repeats)

  # The candidates that generation scores (make_chunk's key schedule) and how long their episodes live.
  ask_key, eval_key = jax.random.split(jax.random.fold_in(key, 0))
  scored, _ = method.ask(ask_key, state)
  lengths = np.asarray(jax.jit(fitness)(eval_key, scored).lengths)
  useful_fraction = float(lengths.mean() / horizon)

  one = common.time_compiled(lambda k, d: fitness(k, d).mean_return, jax.random.PRNGKey(2),
                             jnp.zeros((1, env.action_size)), repeats=naive_subset)
  naive_s = sum(one["seconds"]) / naive_subset * candidates

  def subset(count: int) -> np.ndarray:
    """``count`` of the generation's candidates, spread evenly over trials and targets."""
    return np.asarray(scored)[np.arange(count) * scored.shape[0] // count]

  cpu_baseline.load("ant", env.physics.name)
  serial_lengths = []
  serial = common.time_host(
      lambda: serial_lengths.extend(n for _, n in cpu_baseline.run_serial(subset(cpu_subset), horizon)), 1)
  serial_s = serial["median_s"] / cpu_subset * total_rollouts
  with cpu_baseline.make_pool(physics=env.physics.name) as pool:
    parallel_lengths = []
    parallel = common.time_host(
        lambda: parallel_lengths.extend(n for _, n in cpu_baseline.run_parallel(pool, subset(parallel_subset), horizon)),
        1)
  parallel_s = parallel["median_s"] / parallel_subset * total_rollouts

  gpu_s = generation["median_s"]
  print(f"engine {gpu_s:.2f} s, naive {naive_s:.1f} s, one core {serial_s:.0f} s, all cores {parallel_s:.0f} s", flush=True)
  result = {
      "benchmark": "generation", "quick": args.quick, "env": "ant", "policy": description,
      "physics": env.physics.to_json(),
      "NP": population, "candidates_per_generation": candidates, "M": rollouts, "T": horizon,
      "env_steps_per_generation": total_rollouts * horizon, "cpu_count": os.cpu_count(),
      "gpu_engine": {**generation, "generation_s": gpu_s},
      "gpu_naive": {**one, "subset_candidates": naive_subset, "scaled_generation_s": naive_s},
      "gpu_engine_living_step_fraction": useful_fraction,
      "cpu_one_core": {**serial, "subset_rollouts": cpu_subset, "scaled_generation_s": serial_s,
                       "mean_episode_steps": float(np.mean(serial_lengths)),
                       "env_steps_per_s": float(np.sum(serial_lengths) / serial["median_s"])},
      "cpu_all_cores": {**parallel, "subset_rollouts": parallel_subset, "workers": os.cpu_count(),
                        "scaled_generation_s": parallel_s, "mean_episode_steps": float(np.mean(parallel_lengths)),
                        "env_steps_per_s": float(np.sum(parallel_lengths) / parallel["median_s"])},
      "speedup_vs_cpu_one_core": serial_s / gpu_s,
      "speedup_vs_cpu_all_cores": parallel_s / gpu_s,
      "speedup_vs_gpu_naive": naive_s / gpu_s,
      "note": ("baselines time a subset and scale linearly to the generation's rollouts/candidates; CPU "
               "baselines run the generation's own candidates and stop each episode at its fall"),
  }
  table = [["GPU engine (one jitted generation)", f"{gpu_s:.2f}", "1×"],
           ["GPU naive (per-candidate loop)", f"{naive_s:.4g}", f"{naive_s / gpu_s:.0f}×"],
           [f"CPU all {os.cpu_count()} cores (MuJoCo C)", f"{parallel_s:.4g}", f"{parallel_s / gpu_s:.0f}×"],
           ["CPU one core (MuJoCo C, paper-style)", f"{serial_s:.4g}", f"{serial_s / gpu_s:.0f}×"]]
  name = "generation_quick" if args.quick else "generation"
  notes = [
      f"One generation: {candidates} candidates (NP = {population} trials + {population} re-scored targets) × "
      f"M = {rollouts} × T = {horizon} = {total_rollouts * horizon / 1e6:.3g}M env steps, DE at ε = 0.3, "
      f"{description}, physics {env.physics.name} (the CPU baselines use the same solver options).",
      f"Engine: compile {generation['compile_s']:.1f} s (once per search, not in the figure above); "
      f"{total_rollouts * horizon / gpu_s / 1e6:.3g}M env-steps/s; {100 * useful_fraction:.0f} % of its env steps "
      "belong to a living episode (the rest step fallen robots, masked).",
      f"CPU baselines run the generation's own candidates and stop at a fall: mean episode "
      f"{np.mean(serial_lengths):.0f} steps (one core, {cpu_subset} rollouts timed, "
      f"{result['cpu_one_core']['env_steps_per_s']:.0f} env-steps/s) and {np.mean(parallel_lengths):.0f} steps "
      f"(all cores, {parallel_subset} rollouts, {result['cpu_all_cores']['env_steps_per_s']:.0f} env-steps/s); "
      "their times scale linearly to the generation's rollouts.",
  ]
  path = common.write_results(args.out, name, result, table, ["implementation", "seconds per generation", "vs engine"],
                              notes)
  print(path.with_suffix(".md").read_text())


if __name__ == "__main__":
  main()
