"""Compaction: evaluator time with and without skipping fallen robots, swept over the living-step fraction.

    python -m benchmarks.compaction [--quick] [--repeats N]

Sets of 2·NP Ant candidates (M rollouts, T steps each), from every robot
standing to most of them down, are scored by the plain evaluator, by the
compacted one (``Compaction(segment=50, levels=3)``) and by the same loop with
the batch never halved (``levels=0``: the loop structure alone), compiled once
each (timed apart), timed interleaved; a set's time is the fastest repeat, the
one least disturbed by other load on a shared machine. The sets mix two
populations:

* first generation: δ uniform in [−0.3, 0.3]⁸, what a DE search at ε = 0.3
  starts from; most robots keep walking;
* late generation: the final DE population at ε = 0.5 of the committed Ant
  reproduction (``benchmarks/results/reproduction_v1/ant.json``), each member
  twice (trials ≈ targets once DE has converged); many robots fall early;

as ``fallen_share_<q>``: a share q of the candidates from the late population,
the rest from the first; and ``harshest``: the quarter of the final population
whose robots fell soonest (screened once by the plain evaluator, untimed),
repeated, for the strongest attacks. (Scaling δ past ε = 0.5 is no substitute:
torques clamp, and on the shipped Ant the late population doubled let robots
stand longer, not shorter.)

The JSON records, per set, the living-step fraction (the physics a perfect
compaction would keep, as the search history measures it), the times, the
speedup and the generations after which the compacted evaluator has paid back
its compile; and the crossover: the highest living fraction at or below which
the compacted evaluator is faster by at least ``REQUIRED_SPEEDUP``, which
:data:`mjx_attack.compaction.MEASURED_CROSSOVER` cites. On the first and last
sets it also records how far the compacted candidate means move from the plain
ones, beside how far they move when the plain evaluator merely sees the
candidates in reverse order.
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
from mjx_attack.fitness import make_fitness

REPRODUCTION = common.RESULTS_DIR / "reproduction_v1" / "ant.json"  # the first Ant policy's final population
COMPACTION = Compaction(segment=50, levels=3)
SEGMENTS_ONLY = Compaction(segment=50, levels=0)  # the same loop structure, never a smaller batch
FALLEN_SHARES = (0.0, 0.5, 0.75, 1.0)  # of the candidates taken from the late population
HARSHEST_SHARE = 0.25  # of the final population, by the soonest falls
# The speedup that counts as faster: smaller gains are within the repeat-to-repeat noise of a busy CPU, and
# would not repay the compacted evaluator's extra compile within a search anyway.
REQUIRED_SPEEDUP = 1.1
LABELS = ("plain", "segments_only", "compacted")


def final_population() -> np.ndarray:
  """[NP, 8] the committed Ant reproduction's final DE population at ε = 0.5."""
  return np.asarray(json.loads(REPRODUCTION.read_text())["sweep"]["final_population_eps_0.5"], np.float32)


def spread(deltas: np.ndarray, count: int) -> np.ndarray:
  """``count`` rows evenly over ``deltas`` (each twice before any thrice, …)."""
  doubled = np.concatenate([deltas, deltas])
  return doubled[np.arange(count) * len(doubled) // count]


def populations(population: int, action_size: int, harshest: np.ndarray) -> dict[str, np.ndarray]:
  """The candidate sets, 2·NP each, from all first-generation to the ``harshest`` late members."""
  count = 2 * population
  first = np.asarray(jax.random.uniform(jax.random.PRNGKey(0), (count, action_size), minval=-0.3, maxval=0.3))
  late = spread(final_population(), count)
  sets = {}
  for share in FALLEN_SHARES:
    fallen = round(share * count)
    sets[f"fallen_share_{share:.2f}"] = np.concatenate([late[:fallen], first[fallen:]])
  sets["harshest"] = spread(harshest, count)
  return sets


def soonest_falls(evaluator, key: jax.Array, deltas: np.ndarray, count: int, share: float) -> np.ndarray:
  """The ``share`` of ``deltas`` with the lowest living-step fraction, scored ``count`` at a time (untimed)."""
  living = []
  for start in range(0, len(deltas), count):
    batch = deltas[start:start + count]
    padded = np.concatenate([batch, np.repeat(batch[-1:], count - len(batch), axis=0)])
    living.append(np.asarray(evaluator(key, jnp.asarray(padded)).living_fraction)[:len(batch)])
  order = np.argsort(np.concatenate(living), kind="stable")
  return deltas[order[:max(1, round(share * len(deltas)))]]


def crossover(points: list[tuple[float, float]], required_speedup: float = REQUIRED_SPEEDUP) -> dict:
  """The highest living fraction at or below which the compacted evaluator is faster.

  Args:
    points: (living fraction, speedup = plain / compacted seconds) per set.
    required_speedup: the speedup that counts as faster.

  Returns:
    ``living_fraction``: walking down from the most alive set, the first
    crossing of ``required_speedup``, interpolated linearly between its two
    sets; the most alive set's fraction if compacted was faster at every set,
    None if at none. ``faster_at_every_set`` / ``faster_at_no_set`` say which
    case it was; ``required_speedup`` is recorded beside them.
  """
  ordered = sorted(points, reverse=True)  # most alive first
  faster = [speedup >= required_speedup for _, speedup in ordered]
  found = {"required_speedup": required_speedup, "faster_at_every_set": all(faster), "faster_at_no_set": not any(faster)}
  if all(faster):
    return {"living_fraction": ordered[0][0], **found}
  for (f_high, s_high), (f_low, s_low) in zip(ordered, ordered[1:]):
    if s_high < required_speedup <= s_low:
      share = (s_low - required_speedup) / (s_low - s_high)
      return {"living_fraction": f_low + share * (f_high - f_low), **found}
  return {"living_fraction": None, **found}


def break_even_generations(plain_s: float, compacted_s: float, compile_s: float) -> float | None:
  """Generations of this set after which switching to the compacted evaluator has paid for its compile."""
  saving = plain_s - compacted_s
  return compile_s / saving if saving > 0 else None


def time_interleaved(evaluators: dict, key: jax.Array, deltas: jax.Array, repeats: int) -> tuple[dict, dict]:
  """(outputs, seconds) per label; repeats interleaved, so drifting machine load hits every evaluator alike."""
  outputs, seconds = {}, {label: [] for label in LABELS}
  for _ in range(repeats):
    for label in LABELS:
      start = time.perf_counter()
      outputs[label] = jax.block_until_ready(evaluators[label](key, deltas))
      seconds[label].append(time.perf_counter() - start)
  return outputs, seconds


def layout_noise(evaluators: dict, key: jax.Array, deltas: jax.Array, outputs: dict) -> dict:
  """RMS change of the candidate means, compacted vs plain, beside plain vs plain on the reversed candidates.

  XLA's code for a rollout depends on its position in the batch, and a falling
  robot amplifies last-bit differences, so any change of layout (compaction
  included) moves single episodes; the reversed order is the yardstick.
  """
  plain_mean = np.asarray(outputs["plain"].mean_return)
  reversed_mean = np.asarray(evaluators["plain"](key, deltas[::-1]).mean_return)[::-1]

  def rms(other):
    return float(np.sqrt(np.mean((np.asarray(other) - plain_mean) ** 2)))

  return {"mean_return": {"plain": float(plain_mean.mean()),
                          "compacted": float(np.mean(np.asarray(outputs["compacted"].mean_return))),
                          "plain_reversed_layout": float(reversed_mean.mean())},
          "rms_candidate_difference_vs_plain": {"compacted": rms(outputs["compacted"].mean_return),
                                                "plain_reversed_layout": rms(reversed_mean)},
          "candidate_return_std_over_rollouts": float(np.mean(np.std(np.asarray(outputs["plain"].returns), axis=1)))}


def main(argv=None) -> None:
  args = common.add_physics_flag(common.parser(__doc__.splitlines()[0])).parse_args(argv)
  population, rollouts, horizon = (4, 8, 300) if args.quick else (120, 100, 1000)
  repeats = args.repeats or 2
  env, policy, description = victim("ant", args.physics)
  key = jax.random.PRNGKey(1)
  example = jnp.zeros((2 * population, env.action_size))
  evaluators, compile_s = {}, {}
  for label, compaction in zip(LABELS, (None, SEGMENTS_ONLY, COMPACTION)):
    fitness = make_fitness(env, policy, num_rollouts=rollouts, horizon=horizon, compaction=compaction)
    start = time.perf_counter()
    evaluators[label] = jax.jit(fitness).lower(key, example).compile()
    compile_s[label] = time.perf_counter() - start
  harshest = soonest_falls(evaluators["plain"], key, final_population(), 2 * population, HARSHEST_SHARE)
  sets = populations(population, env.action_size, harshest)

  results = {}
  for index, (name, deltas) in enumerate(sets.items()):
    deltas = jnp.asarray(deltas)
    outputs, seconds = time_interleaved(evaluators, key, deltas, repeats)
    fastest = {label: min(seconds[label]) for label in LABELS}
    results[name] = {
        "living_step_fraction": float(np.mean(np.asarray(outputs["plain"].living_fraction))),
        **{label: {"seconds": seconds[label], "median_s": statistics.median(seconds[label]), "min_s": fastest[label]}
           for label in LABELS},
        "speedup": fastest["plain"] / fastest["compacted"],
        "speedup_segments_only": fastest["plain"] / fastest["segments_only"],
        "break_even_generations": break_even_generations(fastest["plain"], fastest["compacted"],
                                                         compile_s["compacted"]),
    }
    if index in (0, len(sets) - 1):
      results[name].update(layout_noise(evaluators, key, deltas, outputs))
    r = results[name]
    print(f"{name}: living {100 * r['living_step_fraction']:.0f} %, plain {fastest['plain']:.2f} s, "
          f"compacted {fastest['compacted']:.2f} s ({r['speedup']:.2f}×)", flush=True)
  found = crossover([(r["living_step_fraction"], r["speedup"]) for r in results.values()])

  payload = {"benchmark": "compaction", "quick": args.quick, "env": "ant", "policy": description,
             "physics": env.physics.to_json(),
             "candidates": 2 * population, "M": rollouts, "T": horizon, "repeats": repeats,
             "compaction": {"segment": COMPACTION.segment, "levels": COMPACTION.levels},
             "compile_s": compile_s, "crossover": found,
             "late_generation_source": str(REPRODUCTION.relative_to(common.RESULTS_DIR.parent.parent)),
             "results": results}
  name = "compaction_quick" if args.quick else "compaction"
  path = common.write_results(args.out, name, payload, *_table(results), _notes(payload))
  print(path.with_suffix(".md").read_text())


def _table(results: dict) -> tuple[list[list[str]], list[str]]:
  def even(r):
    return "never" if r["break_even_generations"] is None else f"{r['break_even_generations']:.3g}"

  rows = [[name, f"{100 * r['living_step_fraction']:.0f} %", f"{r['plain']['min_s']:.3g}",
           f"{r['segments_only']['min_s']:.3g} ({r['speedup_segments_only']:.2f}×)",
           f"{r['compacted']['min_s']:.3g} ({r['speedup']:.2f}×)", even(r)] for name, r in results.items()]
  header = ["candidates", "living steps", "plain s", "segments only s (speedup)", "compacted s (speedup)",
            "generations to repay the compacted compile"]
  return rows, header


def _notes(payload: dict) -> list[str]:
  compile_s, found, results = payload["compile_s"], payload["crossover"], payload["results"]
  faster = f"at least {found['required_speedup']:g}× faster"
  if found["living_fraction"] is None:
    verdict = f"compacted was {faster} at no set: no crossover"
  elif found["faster_at_every_set"]:
    verdict = (f"compacted was {faster} at every set, up to {100 * found['living_fraction']:.0f} % living "
               "(the most alive set measured)")
  else:
    verdict = (f"compacted is {faster} at or below {100 * found['living_fraction']:.0f} % living steps "
               "(interpolated between the sets around it)")
  notes = [f"Seconds: the fastest of {payload['repeats']} interleaved repeats (the least disturbed by other load; "
           "every repeat and the median are in the JSON), compile apart.",
           f"{payload['candidates']} candidates × M = {payload['M']} × T = {payload['T']}, {payload['policy']}; "
           f"compaction re-sorts every {COMPACTION.segment} steps and halves the stepped batch up to "
           f"{COMPACTION.levels} times. fallen_share_q: a share q of the candidates from a late DE population "
           f"(ε = 0.5), the rest from a first one (ε = 0.3); harshest: the {100 * HARSHEST_SHARE:.0f} % of the late "
           "population whose robots fell soonest.",
           f"Crossover: {verdict}; `mjx_attack.compaction.MEASURED_CROSSOVER` cites it.",
           f"Compile (once per search, apart from the times above): plain {compile_s['plain']:.1f} s, segments only "
           f"{compile_s['segments_only']:.1f} s, compacted {compile_s['compacted']:.1f} s; the last column is that "
           "compacted compile over the time it saves per evaluation of the set.",
           "Segments only: the compacted loop's structure (re-sort every 50 steps, skip empty segments) with "
           "the batch never halved; it separates the loop structure's own cost or gain from skipping fallen robots."]
  noise = [(name, r["rms_candidate_difference_vs_plain"]) for name, r in results.items()
           if "rms_candidate_difference_vs_plain" in r]
  notes.append("Candidate mean return, RMS change against the plain evaluator (compacted; plain on the candidates "
               "in reverse order, the batch-layout yardstick): "
               + "; ".join(f"{name} {d['compacted']:.3g} vs {d['plain_reversed_layout']:.3g}" for name, d in noise)
               + ". A change of batch layout alone moves single episodes (XLA's code for a rollout depends on its "
               "position in the batch; a falling robot amplifies the last bits).")
  return notes


if __name__ == "__main__":
  main()
