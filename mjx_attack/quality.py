"""How good a victim policy is unattacked (δ = 0): reach-T fraction with its interval, speed, return.

Used to choose a training checkpoint honestly (score every candidate on the same
selection rollouts, pick, then re-score only the pick on fresh rollouts) and to
write each shipped policy's ``quality.json``. Params are a traced argument of one
compiled scorer, so scoring ten checkpoints compiles once.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env

from mjx_attack.evaluate import Evaluation, evaluate_perturbations
from mjx_attack.stats import wilson_interval

# Keys of the two scorings, fixed and apart from any training seed's own stream.
SELECTION_STREAM = 0x5E1EC7
FRESH_STREAM = 0xF2E54


def summarize_unattacked(lengths: np.ndarray, returns: np.ndarray, speeds: np.ndarray, diverged: np.ndarray,
                         fell: np.ndarray, horizon: int) -> dict:
  """Quality numbers of a set of unattacked episodes (arrays [n]); reaching T = neither fell nor diverged."""
  lengths, returns, speeds, diverged, fell = map(np.asarray, (lengths, returns, speeds, diverged, fell))
  reached = int(np.sum(~fell & ~diverged))
  low, high = wilson_interval(reached, lengths.size)
  return {
      "num_rollouts": int(lengths.size),
      "horizon": horizon,
      "mean_return": float(np.mean(returns)),
      "std_return": float(np.std(returns)),
      "fraction_reaching_horizon": reached / lengths.size,
      "fraction_reaching_horizon_wilson95": [low, high],
      "fall_rate": float(np.mean(fell)),
      "mean_time_to_fall_steps": float(np.mean(lengths[fell])) if fell.any() else None,
      "mean_episode_length": float(np.mean(lengths)),
      "mean_forward_speed_m_per_s": float(np.mean(speeds)),
      "num_diverged": int(np.sum(diverged)),
  }


def make_scorer(env: Env, make_policy: Callable[[Any], Callable], *, num_rollouts: int,
                horizon: int) -> Callable[[Any, jax.Array], Evaluation]:
  """A jitted ``score(params, key) -> Evaluation`` of one unattacked candidate over M rollouts.

  ``make_policy(params)`` builds the ``obs -> action`` function inside the trace.
  """

  def score(params, key):
    zero = jnp.zeros((1, env.action_size))
    return evaluate_perturbations(key, env, make_policy(params), zero, num_rollouts=num_rollouts, horizon=horizon)

  return jax.jit(score)


def score_policy(scorer: Callable, params: Any, key: jax.Array, repeats: int = 1) -> dict:
  """``repeats`` batches of the scorer's M rollouts (keys split from ``key``), summarized together."""
  parts = [scorer(params, k) for k in jax.random.split(key, repeats)]
  take = lambda field: np.concatenate([np.asarray(getattr(e, field))[0] for e in parts])
  return summarize_unattacked(take("lengths"), take("returns"), take("mean_speed"), take("diverged"), take("fell"),
                              parts[0].horizon)


@dataclasses.dataclass(frozen=True)
class Selection:
  """The checkpoint chosen among candidates, and every candidate's selection score."""

  index: int
  scores: list[dict]


def select_checkpoint(scorer: Callable, candidates: Sequence[Any], key: jax.Array, *, speed_floor: float,
                      repeats: int = 1) -> Selection:
  """Scores every candidate on the same rollouts (``key``) and picks the highest reach-T fraction
  among those at least ``speed_floor`` m/s fast (mean return breaks ties); if none is that fast,
  the fastest."""
  scores = [score_policy(scorer, params, key, repeats) for params in candidates]
  fast = [i for i, s in enumerate(scores) if s["mean_forward_speed_m_per_s"] >= speed_floor]
  if fast:
    index = max(fast, key=lambda i: (scores[i]["fraction_reaching_horizon"], scores[i]["mean_return"]))
  else:
    index = max(range(len(scores)), key=lambda i: scores[i]["mean_forward_speed_m_per_s"])
  return Selection(index, scores)


def stream_key(seed: int, stream: int) -> jax.Array:
  """The key of one scoring stream for a training seed (selection or fresh)."""
  return jax.random.fold_in(jax.random.PRNGKey(stream), seed)


def _reference_chunk(args) -> tuple[np.ndarray, ...]:
  env_name, policy_name, physics, seeds, horizon = args
  import jax

  jax.config.update("jax_platforms", "cpu")  # workers only load weights; keep them off any GPU
  from mjx_attack import reference
  from mjx_attack.policies import load_policy

  robot = reference.make_reference(env_name, physics)
  policy = reference.numpy_policy(load_policy(policy_name).params)
  episodes = reference.run_episodes(robot, policy, np.zeros((len(seeds), robot.model.nu)), seeds, horizon)
  return episodes.lengths, episodes.returns, episodes.mean_speed, episodes.diverged, episodes.fell


def score_in_mujoco(env_name: str, policy_name: str, physics: str, *, episodes: int, horizon: int = 1000,
                    first_seed: int = 0, workers: int = 1, chunk: int = 50) -> dict:
  """Unattacked quality in MuJoCo C (:mod:`mjx_attack.reference`): ``episodes`` episodes from numpy
  seeds ``first_seed, first_seed + 1, …``, spread over ``workers`` processes."""
  seeds = list(range(first_seed, first_seed + episodes))
  tasks = [(env_name, str(policy_name), physics, seeds[i:i + chunk], horizon) for i in range(0, episodes, chunk)]
  if workers > 1:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
      parts = list(pool.map(_reference_chunk, tasks))
  else:
    parts = [_reference_chunk(task) for task in tasks]
  lengths, returns, speeds, diverged, fell = (np.concatenate([p[i] for p in parts]) for i in range(5))
  return {**summarize_unattacked(lengths, returns, speeds, diverged, fell, horizon), "engine": "MuJoCo C",
          "physics": physics, "seeds": [first_seed, first_seed + episodes - 1]}


def score_training_physics(env_name: str, policy: str, metadata: dict, *, horizon: int = 1000,
                           rollouts_per_batch: int = 250, batches: int = 4, stream: int = FRESH_STREAM,
                           physics: str | None = None, impl: str | None = "jax") -> dict:
  """A shipped policy in MJX in its training physics (or ``physics``) and implementation ``impl`` (default
  JAX, which PPO trains in; None: the device's default), on a stream of its seed (by default the fresh
  one, as ``train`` scores)."""
  from mjx_attack.envs import make_env
  from mjx_attack.policies import load_policy, make_policy_fn, training_physics

  physics = physics or training_physics(metadata)
  env = make_env(env_name, physics=physics, impl=impl)
  victim = load_policy(policy, env)
  config = json.loads((victim.path / "ppo_network_config.json").read_text())
  scorer = make_scorer(env, lambda params: make_policy_fn(config, params), num_rollouts=rollouts_per_batch,
                       horizon=horizon)
  seed = int(metadata.get("seed", 0))
  fresh = score_policy(scorer, victim.params, stream_key(seed, stream), repeats=batches)
  return {**fresh, "physics": physics, "impl": env.physics.impl, "key_stream": stream, "engine": "MJX"}


def main(argv: list[str] | None = None) -> int:
  """``python -m mjx_attack.quality``: a policy's unattacked quality in MuJoCo C, optionally
  recorded in its ``quality.json`` under ``mujoco_c``."""
  import time

  from mjx_attack import provenance
  from mjx_attack.envs.base import ENV_PHYSICS_NAMES
  from mjx_attack.policies import resolve_policy_path
  from mjx_attack.reference import check_robot

  from mjx_attack.cli import parser

  p = parser("python -m mjx_attack.quality", main.__doc__.splitlines()[0])
  p.add_argument("--policy", required=True, help="shipped name (ant, ant/seed1, …) or checkpoint folder")
  p.add_argument("--env", help="robot (default: the policy's metadata)")
  p.add_argument("--physics", nargs="+", default=["converged"], choices=ENV_PHYSICS_NAMES,
                 help="solver settings to score the policy in (MuJoCo C; 'native': a Brax robot's MJCF's own)")
  p.add_argument("--episodes", type=int, default=1000, help="fresh unattacked episodes (seeds 0 … n − 1)")
  p.add_argument("--first-seed", type=int, default=0, help="numpy seed of the first episode's initial state")
  p.add_argument("--horizon", type=int, default=1000, help="T, steps per episode")
  p.add_argument("--workers", type=int, default=1, help="processes stepping MuJoCo C episodes side by side")
  p.add_argument("--mjx", action="store_true",
                 help="also score it in MJX in its training physics on the fresh stream (4 × 250 rollouts)")
  p.add_argument("--write", action="store_true", help="record the result in the policy folder's quality.json")
  args = p.parse_args(argv)
  for name in ("episodes", "horizon", "workers"):
    if getattr(args, name) < 1:
      p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
  folder = resolve_policy_path(args.policy)
  metadata_file = folder / "metadata.json"
  env_name = args.env or (json.loads(metadata_file.read_text())["env"] if metadata_file.is_file() else None)
  if env_name is None:
    p.error(f"{folder} has no metadata.json: give --env")
  try:
    check_robot(env_name)
  except ValueError as error:
    p.error(str(error))
  if args.mjx:
    metadata = json.loads(metadata_file.read_text()) if metadata_file.is_file() else {}
    training = score_training_physics(env_name, str(folder), metadata, horizon=args.horizon)
    print(f"{args.policy} MJX {training['physics']}: reached T {training['fraction_reaching_horizon']:.1%} of "
          f"{training['num_rollouts']}, return {training['mean_return']:.0f}", flush=True)
  results = {}
  for physics in args.physics:
    start = time.perf_counter()
    results[physics] = score_in_mujoco(env_name, str(folder), physics, episodes=args.episodes, horizon=args.horizon,
                                       first_seed=args.first_seed, workers=args.workers)
    r = results[physics]
    low, high = r["fraction_reaching_horizon_wilson95"]
    print(f"{args.policy} MuJoCo C {physics}: reached T {r['fraction_reaching_horizon']:.1%} [{low:.1%}, {high:.1%}] "
          f"of {r['num_rollouts']}, return {r['mean_return']:.0f}, {r['mean_forward_speed_m_per_s']:.2f} m/s, "
          f"{time.perf_counter() - start:.0f} s", flush=True)
  if args.write:
    quality_file = folder / "quality.json"
    existing = json.loads(quality_file.read_text()) if quality_file.is_file() else {}
    existing.setdefault("mujoco_c", {}).update({k: {**v, **provenance.provenance()} for k, v in results.items()})
    if args.mjx:
      existing["training_physics"] = {**training, **provenance.provenance()}
    provenance.write_json(quality_file, existing)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
