"""Sharding checks that need a fresh process: XLA_FLAGS must give the CPU its devices before JAX starts.

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python tests/sharding_check.py toy evaluator search --out DIR

Runs the named checks and prints one line, ``RESULT {json}``, with what each
measured; ``tests/test_sharding.py`` starts it and asserts on that. Sizes are
tiny (Ant, untrained policy, T = 5). Each MJX compile takes tens of seconds on a
CPU, so the evaluator check and the search check run side by side in
two threads (XLA compiles outside the GIL); compiles also go to the repo's
persistent cache (``.cache/jax``, as in ``tests/conftest.py``) for reruns.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

M, T = 5, 5  # rollouts per candidate, horizon
NUM_CANDIDATES = 3  # evaluator check: P·M = 15 rollouts, uneven on 2, 4 (and 3 divides it: see search)
POPULATION, GENERATIONS, PER_CHUNK = 5, 4, 2  # DE: 2·NP·M = 50 rollouts a generation, uneven on 3 and 4
CACHE = Path(__file__).resolve().parents[1] / ".cache" / "jax"


def setup(cache: bool = True):
  if cache:
    jax.config.update("jax_compilation_cache_dir", str(CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
  from mjx_attack.envs import make_env
  from mjx_attack.policies import init_random_policy
  from mjx_attack.sharding import local_models

  with local_models():
    env = make_env("ant")
  return env, init_random_policy(jax.random.PRNGKey(7), env)


def mesh_of(count: int):
  from mjx_attack.sharding import default_mesh

  return default_mesh(jax.devices()[:count])


def check_toy() -> dict:
  """shard_rollouts on a row-wise toy function, every batch size 1..2k+1, against the unsharded function."""
  from mjx_attack.sharding import shard_rollouts

  def rows(x, keys):  # [N, 3], [N] keys -> ([N], [N])
    return x.sum(-1) * 2.0 + 1.0, jax.vmap(lambda k: jax.random.uniform(k))(keys)

  worst, replicated, cases = 0.0, True, 0
  for count in sorted({jax.device_count(), max(jax.device_count() - 1, 1), 2}):
    mesh = mesh_of(count)
    for size in range(1, 2 * count + 2):
      x = jnp.arange(size * 3, dtype=jnp.float32).reshape(size, 3)
      for keys in (jax.random.split(jax.random.PRNGKey(size), size), jax.random.split(jax.random.key(size), size)):
        expected = jax.jit(rows)(x, keys)
        got = jax.jit(shard_rollouts(rows, mesh))(x, keys)
        worst = max(worst, *(float(jnp.max(jnp.abs(a - b))) for a, b in zip(got, expected)))
        replicated &= all(g.shape == (size,) and g.sharding.is_fully_replicated for g in got)
        cases += 1
  return {"max_abs_difference": worst, "outputs_replicated": replicated, "cases": cases}


def evaluations(env, policy, meshes: list[int], **options) -> dict[int, dict]:
  """The same candidates (δ = 0 and two random) scored on each mesh size: means and per-rollout results."""
  from mjx_attack.fitness import make_fitness

  deltas = jnp.concatenate([jnp.zeros((1, env.action_size)),
                            jax.random.uniform(jax.random.PRNGKey(3), (NUM_CANDIDATES - 1, env.action_size),
                                               minval=-0.5, maxval=0.5)])
  key = jax.random.PRNGKey(11)
  found = {}
  for k in meshes:
    e = jax.jit(make_fitness(env, policy, num_rollouts=M, horizon=T, mesh=mesh_of(k), **options))(key, deltas)
    found[k] = {"mean_return": np.asarray(e.mean_return).tolist(), "returns": np.asarray(e.returns).tolist(),
                "lengths": np.asarray(e.lengths).tolist(), "diverged": int(np.sum(np.asarray(e.diverged))),
                "replicated": bool(e.returns.sharding.is_fully_replicated)}
  return found


def agreement(found: dict[int, dict]) -> dict:
  """Largest differences of each sharded evaluation from the one-device one."""
  one = found[1]
  return {str(k): {"max_abs_mean_difference": float(np.max(np.abs(np.subtract(v["mean_return"], one["mean_return"])))),
                   "max_abs_return_difference": float(np.max(np.abs(np.subtract(v["returns"], one["returns"])))),
                   "rollouts_within_1e-3": int(np.sum(np.abs(np.subtract(v["returns"], one["returns"])) <= 1e-3)),
                   "rollouts": int(np.size(one["returns"])),
                   "same_lengths": v["lengths"] == one["lengths"], "replicated": v["replicated"],
                   "diverged": v["diverged"], "mean_return": v["mean_return"]}
          for k, v in found.items() if k != 1} | {"1": {"mean_return": one["mean_return"]}}


def search_parts(env, policy, devices: int):
  from mjx_attack.fitness import make_fitness
  from mjx_attack.search import DEConfig, make_de

  method = make_de(env.action_size, DEConfig(0.5, POPULATION))
  return method, make_fitness(env, policy, num_rollouts=M, horizon=T, mesh=mesh_of(devices))


def summary(result) -> dict:
  return {"best_fitness": float(result.best_fitness), "best_params": np.asarray(result.best_params).tolist(),
          "history_best": result.history["best_fitness"].tolist(), "generations": result.history["generation"].tolist(),
          "compile_s": result.compile_seconds, "stopped_by": result.stopped_by}


def run_and_save(env, policy, devices: int, out: Path) -> dict:
  """A DE search on ``devices`` devices; the checkpoint after its first chunk is kept in ``out``."""
  from mjx_attack import checkpoint
  from mjx_attack.search import Budget, run_search

  method, fitness = search_parts(env, policy, devices)
  saved = []

  def on_chunk(snapshot):
    if not saved:
      checkpoint.save(out, snapshot, {"check": "sharding"})
      saved.append(snapshot["generation"])

  result = run_search(method, fitness, jax.random.PRNGKey(0), Budget(max_generations=GENERATIONS),
                      generations_per_chunk=PER_CHUNK,
                      on_chunk=on_chunk)
  return {**summary(result), "checkpoint_generation": saved[0] if saved else None,
          "replicated_state": bool(result.state.population.sharding.is_fully_replicated)}


def resume(env, policy, devices: int, out: Path) -> dict:
  from mjx_attack import checkpoint
  from mjx_attack.search import Budget, run_search

  method, fitness = search_parts(env, policy, devices)
  key = jax.random.PRNGKey(0)
  initial = checkpoint.load(out, method.init(jax.random.split(key)[0]), {"check": "sharding"})
  result = run_search(method, fitness, key, Budget(max_generations=GENERATIONS), generations_per_chunk=PER_CHUNK, initial=initial)
  return {**summary(result), "resumed_from": initial["generation"]}


def main(argv=None) -> None:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("checks", nargs="+",
                 choices=("toy", "evaluator", "compaction", "search", "save", "resume", "multihost"))
  p.add_argument("--out", type=Path, required=True, help="folder for checkpoints")
  p.add_argument("--resume-on", type=int, nargs="*", default=[3], help="device counts to resume on (search)")
  p.add_argument("--process-id", type=int, default=0)
  p.add_argument("--num-processes", type=int, default=1)
  p.add_argument("--port", type=int, default=0)
  args = p.parse_args(argv)
  started = time.perf_counter()
  if "multihost" in args.checks:
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(f"localhost:{args.port}", args.num_processes, args.process_id)
  env, policy = setup(cache="multihost" not in args.checks)
  count = jax.device_count()
  found = {"device_count": count, "process_count": jax.process_count()}

  if "toy" in args.checks:
    found["toy"] = check_toy()
  # Two independent task lists, run side by side: each compiles MJX, and XLA compiles outside the GIL.
  tasks = {}
  if "evaluator" in args.checks:
    tasks["evaluator"] = lambda: agreement(evaluations(env, policy, [count, 1]))
  if "compaction" in args.checks:
    from mjx_attack.compaction import Compaction

    tasks["compaction"] = lambda: agreement(evaluations(env, policy, [count, 1],
                                                        compaction=Compaction(segment=2, levels=1)))
  if "search" in args.checks:
    tasks["search"] = lambda: {"search": run_and_save(env, policy, count, args.out),
                               "resumed": {str(k): resume(env, policy, k, args.out) for k in args.resume_on}}
  if "save" in args.checks:
    tasks["search"] = lambda: {"search": run_and_save(env, policy, count, args.out)}
  if "resume" in args.checks:
    tasks["resume"] = lambda: {"resumed": {str(count): resume(env, policy, count, args.out)}}
  if "multihost" in args.checks:
    def on_all_processes():  # process 0 alone writes; every process then resumes from its checkpoint
      found = {"search": run_and_save(env, policy, count, args.out / f"process{args.process_id}")}
      return {**found, "resumed": {str(count): resume(env, policy, count, args.out / "process0")}}

    tasks["search"] = on_all_processes
  with ThreadPoolExecutor(2) as pool:
    futures = {name: pool.submit(task) for name, task in tasks.items()}
    for name, future in futures.items():
      result = future.result()
      found.update(result if name in ("search", "resume") else {name: result})
  found["seconds"] = time.perf_counter() - started
  print("RESULT " + json.dumps(found), flush=True)


if __name__ == "__main__":
  main()
