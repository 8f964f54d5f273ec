"""Episode returns of one policy in MJX and in Gymnasium's own env (MuJoCo C), side by side.

    python -m benchmarks.gymnasium_agreement --env gymnasium:Hopper-v5 --episodes 200 --horizon 1000

The policy (default: the env's shipped SB3 victim) runs ``--episodes`` episodes in the MJX copy
(:mod:`mjx_attack.envs.gymnasium_robots`, fresh initial states from its own reset) and ``--episodes`` in
``gymnasium.make(<id>)`` (seeds 0 … N−1), at δ = 0 and, with ``--delta``, under that joint-torque fault
(Gymnasium: through :class:`~mjx_attack.gymnasium_wrapper.JointTorqueAttack`). The initial states differ
(two random streams), so the two means are compared unpaired: each with its 95 % interval, and Welch's
t-test of their difference. Writes ``gymnasium_agreement_<id>.json`` and ``.md`` under
``benchmarks/results/gymnasium/``.

``--paired`` starts MJX's episodes from the very states Gymnasium's seeds reset to (``reset_to``), stepped by
a plain loop here (``lax.scan``, not the evaluator), so each episode has a twin: the per-start return
differences, their 95 % interval, and how often the two worlds agree on whether the robot fell. Writes
``gymnasium_paired_<id>.json`` and ``.md``.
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
from mjx_attack.confirm import mjx_from_starts, run_episodes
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


def compare_paired(env, policy, deltas: list[np.ndarray], episodes: int, horizon: int, seed: int) -> list[dict]:
  """Each of ``episodes`` Gymnasium starts (seeds ``seed`` …) in both worlds under each δ of ``deltas``: per-start
  return differences (MJX − Gymnasium) and the agreement on falls, one dict per δ."""
  gyms = [run_episodes(env.source, policy, delta, episodes, horizon, seed) for delta in deltas]
  mjx_all = mjx_from_starts(env, policy, np.stack(deltas), gyms[0]["qpos"], gyms[0]["qvel"], horizon)
  cases = []
  for row, (delta, gym) in enumerate(zip(deltas, gyms)):
    mjx = {name: values[row] for name, values in mjx_all.items()}
    difference = mjx["returns"] - gym["returns"]
    mean, low, high = mean_ci(difference)
    mjx_fell, gym_fell = np.asarray(mjx["fell"], bool), np.asarray(gym["fell"], bool)
    only_mjx, only_gym = int(np.sum(mjx_fell & ~gym_fell)), int(np.sum(~mjx_fell & gym_fell))
    cases.append({
        "delta": np.asarray(delta).tolist(),
        "mjx": _side(mjx["returns"], mjx["lengths"], mjx_fell, horizon),
        "gymnasium": _side(gym["returns"], gym["lengths"], gym_fell, horizon),
        "difference": {"mean": mean, "ci95": [low, high], "median": float(np.median(difference)),
                       "max_abs": float(np.max(np.abs(difference))),
                       "paired_t_p": float(stats.ttest_rel(mjx["returns"], gym["returns"]).pvalue),
                       "values": difference.tolist()},
        "falls": {"both": int(np.sum(mjx_fell & gym_fell)), "neither": int(np.sum(~mjx_fell & ~gym_fell)),
                  "mjx_only": only_mjx, "gymnasium_only": only_gym, "agreement": float(np.mean(mjx_fell == gym_fell)),
                  "mcnemar_p": _mcnemar(only_mjx, only_gym)},
        "lengths": {"mjx": mjx["lengths"].tolist(), "gymnasium": np.asarray(gym["lengths"]).tolist()}})
  return cases


def _mcnemar(b: int, c: int) -> float:
  """Exact McNemar p of ``b`` falls only MJX saw against ``c`` only Gymnasium saw (1.0 when there are none)."""
  return float(stats.binomtest(b, b + c, 0.5).pvalue) if b + c else 1.0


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
  p.add_argument("--paired", action="store_true", help="both worlds from Gymnasium's own starts, episode by episode")
  p.set_defaults(out=OUT)
  args = p.parse_args(argv)
  policy = args.policy or shipped_policy(args.env)
  env = make_env(args.env, impl="jax")
  deltas = [np.zeros(env.action_size)] + ([np.asarray(json.loads(args.delta), np.float64)] if args.delta else [])
  if args.paired:
    loaded = load_policy(policy, env)
    cases = compare_paired(env, loaded.policy, deltas, args.episodes, args.horizon, args.seed)
    rows = [[str(np.round(case["delta"], 3).tolist()), _cell(case["mjx"]), _cell(case["gymnasium"]),
             "{:.1f} [{:.1f}, {:.1f}]".format(case["difference"]["mean"], *case["difference"]["ci95"]),
             f"{case['falls']['agreement']:.3f} ({case['falls']['mjx_only']} / {case['falls']['gymnasium_only']})"]
            for case in cases]
    header = ["δ", "MJX mean return [95 %]", "Gymnasium mean return [95 %]", "MJX − Gymnasium, paired [95 %]",
              "falls agree (MJX only / Gymnasium only)"]
    notes = [f"Both worlds from the starts of Gymnasium's seeds {args.seed} … {args.seed + args.episodes - 1}; "
             "MJX stepped by a plain scan from `reset_to`."]
    kind = "paired"
  else:
    cases = [compare(args.env, policy, delta, args.episodes, args.horizon, args.seed) for delta in deltas]
    rows = [[str(np.round(case["delta"], 3).tolist()), _cell(case["mjx"]), _cell(case["gymnasium"]),
             f"{case['welch_p']:.3g}"] for case in cases]
    header = ["δ", "MJX mean return [95 %]", "Gymnasium mean return [95 %]", "Welch p"]
    notes = ["MJX: the copy's own reset stream; Gymnasium: seeds 0 … N−1 (unpaired)."]
    kind = "agreement"
  name = f"gymnasium_{kind}_" + args.env.split(":", 1)[1].split("{")[0]
  payload = {"env": args.env, "policy": policy, "episodes": args.episodes, "horizon": args.horizon,
             "time_limit": env.source.max_episode_steps, "seed": args.seed, "paired": args.paired, **_physics(env),
             "cases": cases}
  print(write_results(args.out, name, payload, rows, header, notes=notes))

if __name__ == "__main__":
  main()
