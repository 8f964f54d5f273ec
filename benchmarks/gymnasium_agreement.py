"""Episode returns of one policy in MJX and in Gymnasium's own env (MuJoCo C), side by side.

    python -m benchmarks.gymnasium_agreement --env gymnasium:Hopper-v5 --episodes 200 --horizon 1000

The policy (default: the env's shipped SB3 victim) runs ``--episodes`` episodes in the MJX copy
(:mod:`mjx_attack.envs.gymnasium_robots`, fresh initial states from its own reset) and ``--episodes`` in
``gymnasium.make(<id>)`` (seeds 0 … N−1), at δ = 0 and, with ``--delta``, under that joint-torque fault
(Gymnasium: through :class:`~mjx_attack.gymnasium_wrapper.JointTorqueAttack`). The initial states differ
(two random streams), so the two means are compared unpaired: each with its 95 % interval, and Welch's
t-test of their difference. Writes ``gymnasium_agreement_<id>.json`` and ``.md`` under
``benchmarks/results/gymnasium/``.
"""

from __future__ import annotations

import json
from importlib import metadata
from pathlib import Path

import jax
import numpy as np
from scipy import stats

from benchmarks.common import parser, write_results
from mjx_attack import job
from mjx_attack.confirm import run_episodes
from mjx_attack.robots import shipped_policy
from mjx_attack.envs import make_env
from mjx_attack.policies import load_policy
from mjx_attack.stats import mean_ci

OUT = Path(__file__).resolve().parent / "results" / "gymnasium"


def _side(returns, lengths, fell, horizon: int) -> dict:
  mean, low, high = mean_ci(returns)
  return {"mean_return": mean, "return_ci95": [low, high], "std_return": float(np.std(returns)),
          "fall_rate": float(np.mean(fell)), "mean_episode_length": float(np.mean(lengths)),
          "reach_T_fraction": float(np.mean(~np.asarray(fell, bool) & (np.asarray(lengths) == horizon))),
          "returns": np.asarray(returns).tolist()}


def _cell(side: dict) -> str:
  low, high = side["return_ci95"]
  return f"{side['mean_return']:.1f} [{low:.1f}, {high:.1f}], reach-T {side['reach_T_fraction']:.2f}"


def compare(env_name: str, policy: str, delta: np.ndarray, episodes: int, horizon: int, seed: int) -> dict:
  """MJX's and Gymnasium's episodes of ``policy`` under ``delta``; their summaries and Welch's test."""
  env = make_env(env_name, impl="jax")
  loaded = load_policy(policy, env)
  mjx = job.rescore(env, loaded.policy, delta[None], num_rollouts=episodes, horizon=horizon,
                    key=jax.random.PRNGKey(seed))[0]
  gym = run_episodes(env.source, loaded.policy, delta, episodes, horizon, seed)
  welch = stats.ttest_ind(mjx["returns"], gym["returns"], equal_var=False)
  return {"delta": delta.tolist(),
          "mjx": _side(mjx["returns"], mjx["lengths"], np.asarray(mjx["lengths"]) < horizon, horizon),
          "gymnasium": _side(gym["returns"], gym["lengths"], gym["fell"], horizon),
          "welch_t": float(welch.statistic), "welch_p": float(welch.pvalue)}


def _physics(env) -> dict:
  """What each side stepped: the MJX copy's physics and the versions of Gymnasium, SB3 and MuJoCo C."""
  import gymnasium
  import mujoco

  kwargs = {name: value for name, value in env.source.kwargs.items() if name != "default_camera_config"}
  return {"mjx": {"impl": env.impl, "physics": env.physics.to_json()},
          "gymnasium_side": {"gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__,
                             "stable_baselines3": metadata.version("stable-baselines3"), "kwargs": kwargs}}


def main(argv: list[str] | None = None) -> None:
  p = parser(__doc__.splitlines()[0])
  p.add_argument("--env", default="gymnasium:Hopper-v5")
  p.add_argument("--policy", help="default: the env's shipped victim")
  p.add_argument("--episodes", type=int, default=200)
  p.add_argument("--horizon", type=int, default=1000)
  p.add_argument("--delta", help="a JSON list: a joint-torque fault to compare under, besides δ = 0")
  p.add_argument("--seed", type=int, default=0)
  p.set_defaults(out=OUT)
  args = p.parse_args(argv)
  policy = args.policy or shipped_policy(args.env)
  env = make_env(args.env, impl="jax")
  deltas = [np.zeros(env.action_size)] + ([np.asarray(json.loads(args.delta), np.float64)] if args.delta else [])
  rows, cases = [], []
  for delta in deltas:
    case = compare(args.env, policy, delta, args.episodes, args.horizon, args.seed)
    cases.append(case)
    rows.append([str(np.round(delta, 3).tolist()), _cell(case["mjx"]), _cell(case["gymnasium"]),
                 f"{case['welch_p']:.3g}"])
  name = "gymnasium_agreement_" + args.env.split(":", 1)[1].split("{")[0]
  payload = {"env": args.env, "policy": policy, "episodes": args.episodes, "horizon": args.horizon,
             "time_limit": env.source.max_episode_steps, "seed": args.seed, **_physics(env), "cases": cases}
  print(write_results(args.out, name, payload, rows, ["δ", "MJX mean return [95 %]", "Gymnasium mean return [95 %]",
                                                     "Welch p"],
                      notes=["MJX: the copy's own reset stream; Gymnasium: seeds 0 … N−1 (unpaired)."]))


if __name__ == "__main__":
  main()
