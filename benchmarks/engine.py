"""Engine vs raw MJX: perturbed env-steps/s with the policy in the loop, against raw stepping.

    python -m benchmarks.engine [--quick]

Both sides step the same P×M episodes for T steps in one jitted ``lax.scan``:
the same initial states (the evaluator's common random numbers), the same policy
and the same perturbed actions, so the physics does the same work on both. The raw
side is ``vmap(env.step)`` and an unmasked reward sum; the evaluator adds what it
is: termination and divergence masks, the per-episode results, and the sharded
path. Zero actions are no floor: under MuJoCo Warp a world's solve ends at its own
tolerance, and a zero-torque robot lies on the ground with other contacts. Compile
time is reported apart.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from benchmarks import common
from benchmarks.victims import victim
from mjx_attack.envs.pipeline import for_batch
from mjx_attack.evaluate import episodes
from mjx_attack.fitness import make_fitness
from mjx_attack.perturb import perturb_action

PAPER_SIZES = {"ant": (120, 100, 1000), "humanoid": (255, 100, 1000)}  # P, M, T: P×M = 12,000 / 25,500
QUICK_SIZES = {"ant": (4, 4, 20), "humanoid": (2, 4, 10)}


def raw_stepping(env, policy, num_rollouts: int, horizon: int):
  """``run(key, deltas) -> [P×M] unmasked reward sums``: the evaluator's episodes, stepped with nothing else.

  The episodes of :func:`mjx_attack.evaluate.episodes` (the evaluator's starts and perturbations); a fallen
  robot keeps stepping on both sides.
  """

  def run(key, deltas):
    flat_deltas, reset_keys = episodes(key, deltas, num_rollouts)
    batch = flat_deltas.shape[0]
    sized = for_batch(env, batch)  # MuJoCo Warp: contact buffers for the whole batch

    def step_one(state, delta):
      return sized.step(state, perturb_action(policy(state.obs), delta))

    def step(carry, _):
      states, total = carry
      states = jax.vmap(step_one)(states, flat_deltas)
      return (states, total + states.reward), None

    states = jax.vmap(sized.reset)(reset_keys)
    (_, total), _ = jax.lax.scan(step, (states, jnp.zeros(batch)), None, length=horizon)
    return total

  return run


def bench_robot(env_name: str, sizes: tuple[int, int, int], repeats: int, physics: str | None = None) -> dict:
  env, policy, description = victim(env_name, physics)
  candidates, rollouts, horizon = sizes
  key = jax.random.PRNGKey(0)
  deltas = jax.random.uniform(jax.random.PRNGKey(1), (candidates, env.action_size), minval=-0.1, maxval=0.1)
  evaluator = make_fitness(env, policy, num_rollouts=rollouts, horizon=horizon)
  evaluated = common.time_compiled(lambda k, d: evaluator(k, d).mean_return, key, deltas, repeats=repeats)
  raw = common.time_compiled(raw_stepping(env, policy, rollouts, horizon), key, deltas, repeats=repeats)
  steps = candidates * rollouts * horizon
  return {
      "env": env_name, "policy": description, "physics": env.physics.to_json(),
      "P": candidates, "M": rollouts, "T": horizon, "batch": candidates * rollouts, "env_steps": steps,
      "evaluator": evaluated, "raw": raw,
      "evaluator_steps_per_s": steps / evaluated["median_s"],
      "raw_steps_per_s": steps / raw["median_s"],
      "evaluator_over_raw_time": evaluated["median_s"] / raw["median_s"],
  }


def main(argv=None) -> None:
  args = common.add_physics_flag(common.parser(__doc__.splitlines()[0])).parse_args(argv)
  sizes = QUICK_SIZES if args.quick else PAPER_SIZES
  repeats = args.repeats or (1 if args.quick else 3)
  results = [bench_robot(name, size, repeats, args.physics) for name, size in sizes.items()]
  table = [[r["env"], r["physics"]["name"], f"{r['batch']:,}", str(r["T"]), f"{r['raw_steps_per_s']/1e6:.3f}M",
            f"{r['evaluator_steps_per_s']/1e6:.3f}M", f"{100*(r['evaluator_over_raw_time']-1):+.1f} %",
            f"{r['raw']['compile_s']:.1f} / {r['evaluator']['compile_s']:.1f}"] for r in results]
  header = ["robot", "physics", "P×M", "T", "raw env-steps/s", "evaluator env-steps/s", "evaluator time vs raw",
            "compile s (raw / evaluator)"]
  name = "engine_quick" if args.quick else "engine"
  path = common.write_results(args.out, name, {"benchmark": "engine", "quick": args.quick, "repeats": repeats,
                                               "results": results}, table, header)
  print(path.read_text() if args.quick else path.with_suffix(".md").read_text())


if __name__ == "__main__":
  main()
