"""Scaling: seconds and device memory per Ant DE generation as the rollouts per generation grow.

    python -m benchmarks.scaling [--quick] [--horizon T] [--max-rollouts R] [--chunk-size C] [--devices 1 2 4 8]

One DE generation with target re-scoring scores 2·NP candidates × M rollouts, so
it steps R = 2·NP·M rollouts for T steps. The sweep keeps NP = 120 and takes
M in {5, 12, 25, 50, 100, 200, 400}: R = 1,200 ... 96,000 (M = 100 is the paper's
24,000), up to ``--max-rollouts``. The default, 50,000, stops at 48,000: about
190M timed env steps at T = 1000, near 80 s on an H100 plus one compile per run;
100,000 adds the 96,000 point and moves the chunked run there (about 330M).
Each size is compiled (timed apart) and timed as one jitted ``make_chunk`` call
of one generation; sizes of 25M env steps or more are timed once unless
``--repeats`` is given.

A second series runs the largest size again with the evaluator's ``chunk_size``
set (in rollouts: at most that many of the R flat rollouts are stepped at once,
a ``lax.map`` over R / chunk_size chunks; default R / 4), to show device memory
bounded by the chunk and what it costs in time.

Devices: ``--devices 1 2 4 8`` repeats every run on the first k visible devices
(counts not present are skipped; default: all visible devices, on every host
with ``--distributed``), the R rollouts
split over them by :mod:`mjx_attack.sharding` (padded to a multiple of k). The
chunked run keeps at most ``--chunk-size`` rollouts stepped at once in all, so
``chunk_size / k`` per device. ``device_scaling`` gives each size's speed-up
over the fewest devices.

Memory: the compiled executable's ``memory_analysis()`` (temp, argument, output
bytes) is the per-size figure; ``memory_stats()['peak_bytes_in_use']`` is a
process-lifetime peak (null on CPU), so runs execute in order of the rollouts
stepped at once on one device, making each recorded peak that of the largest
batch so far. Both are the first device's figures.
"""

from __future__ import annotations

import math
import statistics
import time

import jax
import jax.numpy as jnp

from benchmarks import common
from benchmarks.victims import victim
from mjx_attack import sharding
from mjx_attack.fitness import make_fitness
from mjx_attack.search import DEConfig, make_chunk, make_de

POPULATION, SWEEP_M, HORIZON = 120, (5, 25, 100, 200, 400), 1000
QUICK_POPULATION, QUICK_M, QUICK_HORIZON = 4, (1, 2), 10
MAX_ROLLOUTS = 100_000
ONCE_FROM_STEPS = 25_000_000  # sizes of at least this many env steps are timed once by default
MEMORY_FIELDS = ("temp_size_in_bytes", "argument_size_in_bytes", "output_size_in_bytes", "alias_size_in_bytes",
                 "generated_code_size_in_bytes", "host_temp_size_in_bytes")
GIB = 2**30


def memory_analysis(compiled) -> dict | None:
  """The executable's static memory figures in bytes, or None where the backend gives none."""
  try:
    analysis = compiled.memory_analysis()
  except Exception:  # not implemented on every backend
    return None
  if analysis is None:
    return None
  found = {name: int(getattr(analysis, name)) for name in MEMORY_FIELDS if getattr(analysis, name, None) is not None}
  return found or None


def memory_stats() -> dict | None:
  """The first device's allocator counters (None on CPU)."""
  stats = jax.devices()[0].memory_stats()
  if not stats:
    return None
  return {name: int(stats[name]) for name in ("peak_bytes_in_use", "bytes_in_use", "bytes_limit") if name in stats}


def plan(population: int, sweep_m, horizon: int, max_rollouts: int, chunk_size: int | None) -> list[dict]:
  """The runs: the unchunked sweep, then the largest size chunked."""
  runs = [{"NP": population, "M": m, "chunk_size": None} for m in sweep_m if 2 * population * m <= max_rollouts]
  if not runs:
    raise SystemExit(f"--max-rollouts {max_rollouts} is below the smallest size, {2 * population * sweep_m[0]}")
  largest = runs[-1]
  rollouts = 2 * population * largest["M"]
  chunk = chunk_size or max(1, rollouts // 4)
  if chunk < rollouts:
    runs.append({**largest, "chunk_size": chunk})
  for run in runs:
    run["rollouts"] = 2 * population * run["M"]
    run["T"] = horizon
    run["env_steps"] = run["rollouts"] * horizon
    run["batch_at_once"] = min(run["rollouts"], run["chunk_size"] or run["rollouts"])
  return runs


def device_counts(requested: list[int] | None) -> tuple[list[int], list[int]]:
  """(the counts to run, the requested counts skipped as not present); default: all visible devices."""
  available = jax.device_count()
  if requested is None:
    return [available], []
  if any(k < 1 for k in requested):
    raise SystemExit(f"--devices takes counts >= 1, got {requested}")
  counts = sorted(set(requested))
  present = [k for k in counts if k <= available]
  if not present:
    raise SystemExit(f"--devices {requested}: only {available} device(s) visible")
  return present, [k for k in counts if k > available]


def on_devices(runs: list[dict], counts: list[int]) -> list[dict]:
  """Every run once per device count, with the chunk (rollouts at once in all) split over the devices."""
  placed = []
  for k in counts:
    for run in runs:
      per_device = None if run["chunk_size"] is None else math.ceil(run["chunk_size"] / k)
      placed.append({**run, "devices": k, "chunk_size_per_device": per_device,
                     "batch_per_device": math.ceil(run["batch_at_once"] / k)})
  return placed


def time_generation(env, policy, run: dict) -> dict:
  """Compiles one DE generation at ``run``'s sizes on its first ``run['devices']`` devices (timed apart),
  then times ``run['repeats']`` calls."""
  mesh = sharding.default_mesh(jax.devices()[:run["devices"]])
  fitness = make_fitness(env, policy, num_rollouts=run["M"], horizon=run["T"], chunk_size=run["chunk_size_per_device"],
                         mesh=mesh)
  method = make_de(env.action_size, DEConfig(epsilon=0.3, population_size=run["NP"]))
  state, key = sharding.replicate((method.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(1)), mesh)
  args = (state, key, *sharding.replicate((jnp.int32(0), jnp.int32(1)), mesh))
  chunk = make_chunk(method, fitness, 1)
  start = time.perf_counter()
  compiled = chunk.lower(*args).compile()
  compile_s = time.perf_counter() - start
  print(f"  compiled in {compile_s:.1f} s", flush=True)
  seconds, repeats = [], run["repeats"]
  for i in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    seconds.append(time.perf_counter() - start)
    print(f"  repeat {i + 1}/{repeats}: {seconds[-1]:.3f} s, {millions(run['env_steps'] / seconds[-1])} env-steps/s",
          flush=True)
  median = statistics.median(seconds)
  return {**run, "compile_s": compile_s, "seconds": seconds, "median_s": median,
          "env_steps_per_s": run["env_steps"] / median, "memory_analysis": memory_analysis(compiled),
          "memory_stats": memory_stats()}


def device_scaling(results: list[dict]) -> list[dict]:
  """Each run's speed-up over the same size on the fewest devices tried, and its parallel efficiency
  (speed-up divided by the ratio of device counts)."""
  found = []
  fewest = min(r["devices"] for r in results)
  for r in results:
    base = next(b for b in results if b["devices"] == fewest and b["rollouts"] == r["rollouts"]
                and b["chunk_size"] == r["chunk_size"])
    speedup = base["median_s"] / r["median_s"]
    found.append({"rollouts": r["rollouts"], "chunk_size": r["chunk_size"], "devices": r["devices"],
                  "speedup": speedup, "efficiency": speedup * fewest / r["devices"]})
  return found


def saturation(sweep: list[dict]) -> dict:
  """The smallest unchunked size within 10 % of the sweep's best throughput."""
  best = max(r["env_steps_per_s"] for r in sweep)
  first = next(r for r in sweep if r["env_steps_per_s"] >= 0.9 * best)
  return {"best_env_steps_per_s": best, "rollouts_at_90_percent": first["rollouts"]}


def chunking(results: list[dict]) -> dict | None:
  """Time and temp memory of the chunked run against the unchunked run of the same size."""
  chunked = [r for r in results if r["chunk_size"] is not None]
  if not chunked:
    return None
  run = chunked[0]
  plain = next(r for r in results if r["chunk_size"] is None and r["rollouts"] == run["rollouts"])
  temp = [(r["memory_analysis"] or {}).get("temp_size_in_bytes") for r in (run, plain)]
  found = {"rollouts": run["rollouts"], "chunk_size": run["chunk_size"],
           "time_ratio": run["median_s"] / plain["median_s"], "temp_bytes_ratio": temp[0] / temp[1] if all(temp) else None}
  limit = (plain["memory_stats"] or {}).get("bytes_limit")
  if limit and temp[1]:  # where the unchunked temp memory alone would fill the device, at this size's bytes/rollout
    found["unchunked_rollouts_filling_device_estimate"] = int(limit / (temp[1] / plain["rollouts"]))
  return found


def gib(value) -> str:
  return "n/a" if value is None else f"{value / GIB:.3g}"


def millions(value: float) -> str:
  return f"{value / 1e6:.2f}M" if value >= 1e5 else f"{value / 1e3:.2f}k"


def row(r: dict, speedup: float) -> list[str]:
  temp = (r["memory_analysis"] or {}).get("temp_size_in_bytes")
  peak = (r["memory_stats"] or {}).get("peak_bytes_in_use")
  return [str(r["devices"]), f"{r['rollouts']:,}", str(r["NP"]), str(r["M"]),
          "—" if r["chunk_size"] is None else f"{r['chunk_size']:,}", f"{r['compile_s']:.1f}", f"{r['median_s']:.3f}",
          millions(r["env_steps_per_s"]), f"{speedup:.2f}", gib(temp), gib(peak)]


def main(argv=None) -> None:
  p = common.add_physics_flag(common.parser(__doc__.splitlines()[0]))
  p.add_argument("--horizon", type=int, default=None,
                 help=f"T, steps per rollout (default {HORIZON}; quick {QUICK_HORIZON})")
  p.add_argument("--max-rollouts", type=int, default=None,
                 help=f"largest 2·NP·M in the sweep (default {MAX_ROLLOUTS:,}; quick: all)")
  p.add_argument("--chunk-size", type=int, default=None,
                 help="rollouts stepped at once in the chunked run, all devices together (default: the largest size / 4)")
  p.add_argument("--devices", type=int, nargs="+", default=None,
                 help="device counts to run on, the first k visible devices each (default: all; absent counts skipped)")
  p.add_argument("--distributed", action="store_true",
                 help="call jax.distributed.initialize() first: one process per host, devices of all hosts")
  args = p.parse_args(argv)
  if args.distributed:
    jax.distributed.initialize()
  counts, skipped = device_counts(args.devices)
  if skipped:
    print(f"--devices: skipping {skipped}, only {jax.device_count()} visible", flush=True)
  population, sweep_m = (QUICK_POPULATION, QUICK_M) if args.quick else (POPULATION, SWEEP_M)
  horizon = args.horizon or (QUICK_HORIZON if args.quick else HORIZON)
  runs = on_devices(plan(population, sweep_m, horizon, args.max_rollouts or MAX_ROLLOUTS, args.chunk_size), counts)
  with sharding.local_models():
    env, policy, description = victim("ant", args.physics)
  total = 0
  for run in runs:
    run["repeats"] = args.repeats or (1 if args.quick or run["env_steps"] >= ONCE_FROM_STEPS else 2)
    total += run["repeats"] * run["env_steps"]
  print(f"scaling: {len(runs)} runs on {counts} devices, {millions(total)} timed env steps, T={horizon}, "
        "in order of rollouts stepped at once per device", flush=True)

  results = []
  for run in sorted(runs, key=lambda r: (r["batch_per_device"], r["chunk_size"] is not None, r["devices"])):
    print(f"R={run['rollouts']:,} (NP={run['NP']}, M={run['M']}, chunk={run['chunk_size']}) on {run['devices']} "
          f"device(s), {millions(run['env_steps'])} env steps × {run['repeats']}", flush=True)
    results.append(time_generation(env, policy, run))
  results.sort(key=lambda r: (r["devices"], r["chunk_size"] is not None, r["rollouts"]))
  scaling = device_scaling(results)
  by_devices = {}
  for k in counts:
    on_k = [r for r in results if r["devices"] == k]
    by_devices[str(k)] = {"saturation": saturation([r for r in on_k if r["chunk_size"] is None]),
                          "chunking": chunking(on_k)}
  most = by_devices[str(counts[-1])]

  payload = {
      "benchmark": "scaling", "quick": args.quick, "env": "ant", "policy": description,
      "physics": env.physics.to_json(), "T": horizon,
      "method": "DE best/1/bin, epsilon 0.3, target re-scoring (2·NP candidates a generation)",
      "chunk_size_unit": "rollouts stepped at once (lax.map over the flat 2·NP·M batch)",
      "devices": counts, "devices_skipped": skipped,
      "results": results, "saturation": most["saturation"], "chunking": most["chunking"],
      "by_devices": by_devices, "device_scaling": scaling,
      "note": ("seconds and throughput exclude compilation; memory_analysis is the compiled executable's own "
               "figure per size; memory_stats.peak_bytes_in_use is a process-lifetime peak, so runs execute "
               "in order of rollouts stepped at once and each peak is that of the largest batch so far; "
               "memory_stats is null on CPU; saturation and chunking are those of the most devices, "
               "by_devices has each count's; memory figures are the first device's"),
  }
  header = ["devices", "rollouts/generation", "NP", "M", "chunk", "compile s", "s/generation", "env-steps/s",
            f"speed-up vs {counts[0]}", "temp memory (GiB)", "peak memory (GiB)"]
  name = "scaling_quick" if args.quick else "scaling"
  table = [row(r, s["speedup"]) for r, s in zip(results, scaling)]
  if sharding.is_main_process():  # a multi-host run: one writer
    path = common.write_results(args.out, name, payload, table, header)
    print(path.with_suffix(".md").read_text())


if __name__ == "__main__":
  main()
