"""When and how do the Ant policies fall? MuJoCo C episodes, the step of each fall and which bound it crossed.

    python benchmarks/results/victims/early_falls.py      # writes early_falls.json beside this file

Unattacked, deterministic episodes from Gym's reset distribution (seeds 50,000 + i: none of the seeds
that chose or scored a policy), T = 1000, Gym's termination (torso z in [0.2, 1.0]), stepped in MuJoCo C
by `mjx_attack.reference.run_episodes` (the engine-checked stepping and termination) in each physics
setting given. For every fall: its step, and whether the torso went above 1.0 (a hop) or below 0.2 (a
collapse or flip).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mjx_attack import provenance
from mjx_attack.envs import make_env
from mjx_attack.policies import load_policy
from mjx_attack.reference import make_reference, numpy_policy, run_episodes

POLICIES = ("ant", "policies/candidates/ant-seed1-newton4", "policies/candidates/ant-seed2-newton4")
SEED_OFFSET = 50_000


def falls(policy_name: str, physics: str, episodes: int, horizon: int) -> dict:
  robot = make_reference("ant", physics)
  policy = numpy_policy(load_policy(policy_name, make_env("ant", physics=physics)).params)
  result = run_episodes(robot, policy, np.zeros((episodes, robot.model.nu)), SEED_OFFSET + np.arange(episodes),
                        horizon)
  high = robot.reward.healthy_z_range[1]
  rows = [{"episode": int(i), "step": int(result.lengths[i]), "z": float(result.final_height[i]),
           "bound": "high" if result.final_height[i] > high else "low"} for i in np.flatnonzero(result.fell)]
  steps = np.array([r["step"] for r in rows])
  return {"policy": policy_name, "physics": physics, "episodes": episodes, "horizon": horizon,
          "falls": len(rows), "falls_above_high": sum(r["bound"] == "high" for r in rows),
          "falls_below_low": sum(r["bound"] == "low" for r in rows),
          "falls_by_step_50": int(np.sum(steps <= 50)), "falls_by_step_100": int(np.sum(steps <= 100)),
          "median_fall_step": float(np.median(steps)) if rows else None, "fall_list": rows}


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--policies", nargs="+", default=list(POLICIES))
  p.add_argument("--physics", nargs="+", default=["newton4", "converged"])
  p.add_argument("--episodes", type=int, default=400)
  p.add_argument("--horizon", type=int, default=1000)
  p.add_argument("--out", type=Path, default=Path(__file__).with_name("early_falls.json"))
  args = p.parse_args()
  runs = [falls(name, physics, args.episodes, args.horizon) for name in args.policies for physics in args.physics]
  for r in runs:
    print(f"{r['policy']:45s} {r['physics']:9s} falls {r['falls']:3d}/{r['episodes']} (above {r['falls_above_high']}, "
          f"below {r['falls_below_low']}); by step 50: {r['falls_by_step_50']}, by 100: {r['falls_by_step_100']}; "
          f"median step {r['median_fall_step']}")
  provenance.write_json(args.out, {"benchmark": "early_falls", "seed_offset": SEED_OFFSET, "runs": runs,
                                   **provenance.provenance()})


if __name__ == "__main__":
  main()
