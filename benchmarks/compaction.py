"""Compaction: evaluator time with and without skipping fallen robots, early and late in a DE search.

    python -m benchmarks.compaction [--quick] [--repeats N]

Two populations of 2·NP Ant candidates are scored (M rollouts, T steps each),
by the plain evaluator, by the compacted one (``Compaction(segment=50,
levels=3)``) and by the same loop with the batch never halved (``levels=0``:
the loop structure alone), compiled once each (timed apart), timed interleaved:

* first generation: δ uniform in [−0.3, 0.3]⁸, what a DE search at ε = 0.3
  starts from; most robots keep walking, so compaction should save ~nothing;
* late generation: the final DE population at ε = 0.5 of the committed Ant
  reproduction (``benchmarks/results/reproduction_v1/ant.json``), each member
  twice (trials ≈ targets once DE has converged); most robots fall early.

The JSON records, per population, the living-step fraction (the physics a
perfect compaction would keep), both times, the speedup, and how far the
compacted candidate means move from the plain ones, beside how far they move
when the plain evaluator merely sees the candidates in reverse order.
"""

from __future__ import annotations

import json
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from benchmarks.victims import victim
from mjx_attack.compaction import Compaction
from mjx_attack.evaluate import make_fitness

REPRODUCTION = common.RESULTS_DIR / "reproduction_v1" / "ant.json"  # the first Ant policy's final population
COMPACTION = Compaction(segment=50, levels=3)
SEGMENTS_ONLY = Compaction(segment=50, levels=0)  # the same loop structure, never a smaller batch


def populations(population: int, action_size: int) -> dict[str, np.ndarray]:
  """The two candidate sets, 2·NP each."""
  first = np.asarray(jax.random.uniform(jax.random.PRNGKey(0), (2 * population, action_size),
                                        minval=-0.3, maxval=0.3))
  final = np.asarray(json.loads(REPRODUCTION.read_text())["sweep"]["final_population_eps_0.5"], np.float32)
  late = np.concatenate([final, final])[np.arange(2 * population) * (2 * len(final)) // (2 * population)]
  return {"first_generation": first, "late_generation": late}


def main(argv=None) -> None:
  args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
  population, rollouts, horizon = (4, 8, 300) if args.quick else (120, 100, 1000)
  repeats = args.repeats or 2
  env, policy, description = victim("ant")
  key = jax.random.PRNGKey(1)
  plain = make_fitness(env, policy, num_rollouts=rollouts, horizon=horizon)
  compacted = make_fitness(env, policy, num_rollouts=rollouts, horizon=horizon, compaction=COMPACTION)
  segmented = make_fitness(env, policy, num_rollouts=rollouts, horizon=horizon, compaction=SEGMENTS_ONLY)
  sets = populations(population, env.action_size)

  evaluators = {}
  labels = ("plain", "segments_only", "compacted")
  for label, fitness in zip(labels, (plain, segmented, compacted)):
    start = time.perf_counter()
    evaluators[label] = jax.jit(fitness).lower(key, jnp.asarray(sets["first_generation"])).compile()
    evaluators[label + "_compile_s"] = time.perf_counter() - start

  results = {}
  for name, deltas in sets.items():
    deltas = jnp.asarray(deltas)
    outputs = {}
    seconds = {label: [] for label in labels}
    for _ in range(repeats):  # interleaved, so drifting machine load hits every evaluator alike
      for label in labels:
        start = time.perf_counter()
        outputs[label] = jax.block_until_ready(evaluators[label](key, deltas))
        seconds[label].append(time.perf_counter() - start)
    timings = {label: {"seconds": seconds[label], "median_s": statistics.median(seconds[label])}
               for label in labels}
    # The layout baseline: the plain evaluator on the candidates in reverse order. XLA's code for a
    # rollout depends on its position in the batch, and a falling robot amplifies last-bit
    # differences, so any change of layout (compaction included) moves single episodes.
    reversed_out = evaluators["plain"](key, deltas[::-1])
    plain_mean = np.asarray(outputs["plain"].mean_return)
    lengths = np.asarray(outputs["plain"].lengths)

    def rms(other):
      return float(np.sqrt(np.mean((np.asarray(other) - plain_mean) ** 2)))

    results[name] = {
        "living_step_fraction": float(lengths.mean() / horizon),
        **timings,
        "speedup": timings["plain"]["median_s"] / timings["compacted"]["median_s"],
        "speedup_segments_only": timings["plain"]["median_s"] / timings["segments_only"]["median_s"],
        "mean_return": {"plain": float(plain_mean.mean()),
                        "compacted": float(np.mean(np.asarray(outputs["compacted"].mean_return))),
                        "plain_reversed_layout": float(np.mean(np.asarray(reversed_out.mean_return)))},
        "rms_candidate_difference_vs_plain": {"compacted": rms(outputs["compacted"].mean_return),
                                              "plain_reversed_layout": rms(np.asarray(reversed_out.mean_return)[::-1])},
        "candidate_return_std_over_rollouts": float(np.mean(np.std(np.asarray(outputs["plain"].returns), axis=1))),
    }
    r = results[name]
    print(f"{name}: living {100 * r['living_step_fraction']:.0f} %, plain {timings['plain']['median_s']:.2f} s, "
          f"compacted {timings['compacted']['median_s']:.2f} s ({r['speedup']:.2f}×)", flush=True)

  payload = {"benchmark": "compaction", "quick": args.quick, "env": "ant", "policy": description,
             "candidates": 2 * population, "M": rollouts, "T": horizon, "repeats": repeats,
             "compaction": {"segment": COMPACTION.segment, "levels": COMPACTION.levels},
             "compile_s": {label: evaluators[label + "_compile_s"] for label in labels},
             "late_generation_source": str(REPRODUCTION.relative_to(common.RESULTS_DIR.parent.parent)),
             "results": results}
  table = [[name, f"{100 * r['living_step_fraction']:.0f} %", f"{r['plain']['median_s']:.3g}",
            f"{r['segments_only']['median_s']:.3g} ({r['speedup_segments_only']:.2f}×)",
            f"{r['compacted']['median_s']:.3g} ({r['speedup']:.2f}×)",
            f"{r['rms_candidate_difference_vs_plain']['compacted']:.3g}",
            f"{r['rms_candidate_difference_vs_plain']['plain_reversed_layout']:.3g}"] for name, r in results.items()]
  header = ["population", "living steps", "plain s", "segments only s (speedup)", "compacted s (speedup)",
            "candidate mean return: RMS change, compacted", "same, plain in reverse order"]
  notes = [f"{2 * population} candidates × M = {rollouts} × T = {horizon}, {description}; compaction re-sorts every "
           f"{COMPACTION.segment} steps and halves the stepped batch up to {COMPACTION.levels} times.",
           "A change of batch layout alone moves single episodes (XLA's code for a rollout depends on its position "
           "in the batch; a falling robot amplifies the last bits), so the plain evaluator on the candidates in "
           "reverse order is the yardstick for the compacted one's differences.",
           "Segments only: the compacted loop's structure (re-sort every 50 steps, skip empty segments) with "
           "the batch never halved; it separates the loop structure's own cost or gain from skipping fallen robots.",
           f"Compile (once per search): plain {evaluators['plain_compile_s']:.1f} s, segments only "
           f"{evaluators['segments_only_compile_s']:.1f} s, compacted {evaluators['compacted_compile_s']:.1f} s."]
  name = "compaction_quick" if args.quick else "compaction"
  path = common.write_results(args.out, name, payload, table, header, notes)
  print(path.with_suffix(".md").read_text())


if __name__ == "__main__":
  main()
