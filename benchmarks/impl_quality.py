"""The shipped victims under both MJX implementations: reach-T, return and speed on the same fresh rollouts.

    python -m benchmarks.impl_quality [--episodes 200] [--policies ant/seed0 humanoid/seed0 ...]
                                      [--physics converged] [--impls jax warp]

Default: every shipped policy. ``make victims-warp`` runs the 1000-episode score under Warp, one
process a policy; it needs no GPU: Warp's CPU kernels are the same implementation.

Each policy is scored unattacked in its training physics (or ``--physics``), once per implementation, on
the same initial states (the fresh key stream of ``quality.json``, so with ``--episodes 1000`` the JAX row
is that file's score). Whether a victim still meets its targets under MuJoCo Warp decides whether it must
be retrained for it: reach T (1000 steps) in >= 95 % of the episodes (Wilson 95 % interval given).
"""

from __future__ import annotations

import time

from benchmarks import common
from mjx_attack import quality
from mjx_attack.physics import IMPLS, resolve_impl
from mjx_attack.policies import read_metadata, resolve_policy_path, shipped_policy_names

ROLLOUTS_PER_BATCH = 100


def score(policy_name: str, physics: str | None, impl: str, episodes: int, horizon: int) -> dict:
  metadata = read_metadata(resolve_policy_path(policy_name))  # a shipped name or a policy folder
  batch = min(ROLLOUTS_PER_BATCH, episodes)
  start = time.perf_counter()
  summary = quality.score_training_physics(metadata.get("env", policy_name.split("/")[0]), policy_name, metadata,
                                           horizon=horizon, rollouts_per_batch=batch, batches=-(-episodes // batch),
                                           physics=physics, impl=impl)
  return {"policy": policy_name, **summary, "episodes": summary["num_rollouts"], "horizon": horizon,
          "wall_s": time.perf_counter() - start}


def main(argv=None) -> None:
  parser = common.parser(__doc__.splitlines()[0])
  parser.add_argument("--policies", nargs="+", default=list(shipped_policy_names()))
  parser.add_argument("--physics", default=None, help="solver setting (default: each policy's training physics)")
  parser.add_argument("--impls", nargs="+", default=list(IMPLS), choices=IMPLS)
  parser.add_argument("--episodes", type=int, default=200)
  parser.add_argument("--horizon", type=int, default=1000)
  args = parser.parse_args(argv)
  for impl in args.impls:
    resolve_impl(impl)
  if args.quick:
    args.episodes, args.horizon = 4, 20
  rows = [score(name, args.physics, impl, args.episodes, args.horizon) for name in args.policies for impl in args.impls]
  table = []
  for r in rows:
    low, high = r["fraction_reaching_horizon_wilson95"]
    table.append([r["policy"], r["physics"], r["impl"], str(r["episodes"]),
                  f"{r['fraction_reaching_horizon']:.1%} [{low:.1%}, {high:.1%}]", f"{r['mean_return']:.0f}",
                  f"{r['mean_forward_speed_m_per_s']:.2f}", f"{r['wall_s']:.0f}"])
  header = ["policy", "physics", "impl", "episodes", "reach T [Wilson 95 %]", "mean return", "speed m/s", "wall s"]
  notes = ["Same initial states for every implementation (quality.FRESH_STREAM of the policy's seed).",
           "Target: reach T in >= 95 % of episodes; a policy is retrained only if it misses under MJX's default "
           "implementation on a GPU (Warp)."]
  name = "impl_quality_quick" if args.quick else "impl_quality"
  path = common.write_results(args.out, name, {"benchmark": "impl_quality", "quick": args.quick, "rows": rows},
                              table, header, notes)
  print(path.with_suffix(".md").read_text())


if __name__ == "__main__":
  main()
