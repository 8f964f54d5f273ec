"""The price of a converged constraint solve: env-steps/s per robot × physics setting × MJX implementation.

    python -m benchmarks.physics_cost [--quick] [--impls jax warp] [--robots ant humanoid]

MJX: the evaluator (policy in the loop, P×M rollouts in one vmapped scan) at
the paper's Ant and Humanoid batch, once per named physics setting and
implementation. Under JAX every lane of a vmapped batch waits for the slowest
solve, so iterations cost in full; MuJoCo Warp stops each world's solve at its
tolerance. MuJoCo C: Ant episodes one after another on one core with the same
settings (each ended at its fall), where Newton stops as soon as it has
converged. XLA's compile and the first call (Warp: kernel compile or load and
CUDA graph capture) are reported apart from the steady rate.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from benchmarks import common, cpu_baseline
from mjx_attack.envs import make_env
from mjx_attack.fitness import make_fitness
from mjx_attack.physics import IMPLS, PHYSICS_NAMES, get_physics, resolve_impl
from mjx_attack.policies import load_policy
from mjx_attack.reference import numpy_policy

# (P, M, T) per robot; the converged solve runs 100 iterations, so its T is shorter.
PAPER_SIZES = {"ant": (120, 100, 100), "humanoid": (255, 100, 50)}
QUICK_SIZES = {"ant": (4, 4, 10), "humanoid": (2, 2, 5)}
CONVERGED_T_DIVISOR = 5


def mjx_rate(env_name: str, physics: str, impl: str, sizes: tuple[int, int, int], repeats: int) -> dict:
  env = make_env(env_name, physics=physics, impl=impl)
  victim = load_policy(env_name, env)
  candidates, rollouts, horizon = sizes
  if physics == "converged":
    horizon = max(1, horizon // CONVERGED_T_DIVISOR)
  deltas = jax.random.uniform(jax.random.PRNGKey(1), (candidates, env.action_size), minval=-0.1, maxval=0.1)
  fitness = make_fitness(env, victim.policy, num_rollouts=rollouts, horizon=horizon)
  timing = common.time_compiled(lambda k, d: fitness(k, d).mean_return, jax.random.PRNGKey(0), deltas,
                                repeats=repeats)
  steps = candidates * rollouts * horizon
  return {"env": env_name, "physics": physics, "impl": impl, "P": candidates, "M": rollouts, "T": horizon,
          "env_steps": steps, **timing, "env_steps_per_s": steps / timing["median_s"]}


def mujoco_rate(physics: str, episodes: int, horizon: int) -> dict:
  """One core, Ant, shipped policy: env-steps/s and episode lengths in MuJoCo C."""
  env = make_env("ant", physics=physics)
  victim = load_policy("ant", env)
  model = env.physics.apply_mujoco(env.sys.mj_model)  # the setting as the env resolved it (damping included)
  policy = numpy_policy(victim.params)
  rng = np.random.default_rng(0)
  init_q = np.asarray(env.sys.init_q)
  lengths, start = [], time.perf_counter()
  for _ in range(episodes):
    qpos0 = init_q + rng.uniform(-0.1, 0.1, init_q.shape)
    qvel0 = 0.1 * rng.standard_normal(model.nv)
    lengths.append(cpu_baseline.rollout(model, policy, np.zeros(8), qpos0, qvel0, horizon, env._n_frames)[1])
  seconds = time.perf_counter() - start
  return {"env": "ant", "physics": physics, "episodes": episodes, "env_steps": int(sum(lengths)),
          "seconds": seconds, "env_steps_per_s": sum(lengths) / seconds}


def main(argv=None) -> None:
  parser = common.parser(__doc__.splitlines()[0])
  parser.add_argument("--robots", nargs="+", default=list(PAPER_SIZES), choices=list(PAPER_SIZES))
  parser.add_argument("--impls", nargs="+", default=["jax"], choices=IMPLS, help="MJX implementations to time")
  args = parser.parse_args(argv)
  for impl in args.impls:
    resolve_impl(impl)  # warp without warp-lang: one clear error before anything runs
  sizes = {name: size for name, size in (QUICK_SIZES if args.quick else PAPER_SIZES).items() if name in args.robots}
  repeats = args.repeats or (1 if args.quick else 2)
  episodes, c_horizon = (2, 50) if args.quick else (20, 1000)
  mjx = [mjx_rate(name, physics, impl, size, repeats) for name, size in sizes.items() for impl in args.impls
         for physics in PHYSICS_NAMES]
  c = [mujoco_rate(physics, episodes, c_horizon) for physics in PHYSICS_NAMES]
  base = {(r["env"], r["impl"], r["physics"]): r["env_steps_per_s"] for r in mjx}
  c_base = {r["physics"]: r["env_steps_per_s"] for r in c}
  table = [[r["env"], r["physics"], f"MJX {r['impl']}", f"{r['P'] * r['M']:,} × T {r['T']}",
            f"{r['env_steps_per_s'] / 1e3:,.1f}k", f"{base[(r['env'], r['impl'], 'brax')] / r['env_steps_per_s']:.2f}×",
            f"{r['compile_s']:.1f}", f"{r['first_call_s']:.1f}"] for r in mjx]
  table += [[r["env"], r["physics"], "MuJoCo C, 1 core", f"{r['episodes']} episodes",
             f"{r['env_steps_per_s'] / 1e3:,.1f}k", f"{c_base['brax'] / r['env_steps_per_s']:.2f}×", "-", "-"]
            for r in c]
  header = ["robot", "physics", "engine", "batch", "env-steps/s", "slower than brax (same engine)", "XLA compile s",
            "first call s"]
  notes = [f"{name}: {get_physics(name).description}" for name in PHYSICS_NAMES]
  name = "physics_cost_quick" if args.quick else "physics_cost"
  path = common.write_results(args.out, name, {"benchmark": "physics_cost", "quick": args.quick,
                                               "repeats": repeats, "impls": args.impls, "mjx": mjx, "mujoco_c": c,
                                               "settings": {n: get_physics(n).to_json() for n in PHYSICS_NAMES}},
                              table, header, notes)
  print(path.with_suffix(".md").read_text())


if __name__ == "__main__":
  main()
