"""Trains the victim policies with Brax PPO on the project's own MJX robots.

    python -m mjx_attack.train --env ant [--steps N --seed S --out DIR]

Writes a Brax PPO checkpoint (orbax params + network config) into DIR, a
``metadata.json`` describing the run, and ``quality.json``: the policy scored by
the project's evaluator at δ = 0 (M = 100 rollouts, T = 1000).
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_attack import _compat, provenance
from mjx_attack.envs import ENV_NAMES, make_env
from mjx_attack.evaluate import make_fitness, summarize
from mjx_attack.policies import load_policy


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """Brax PPO hyperparameters (Brax's published MJX Ant / Humanoid settings)."""

  num_timesteps: int
  num_envs: int
  batch_size: int
  unroll_length: int
  num_minibatches: int
  num_updates_per_batch: int
  reward_scaling: float
  entropy_cost: float
  discounting: float = 0.97
  learning_rate: float = 3e-4
  episode_length: int = 1000
  num_evals: int = 10
  normalize_observations: bool = True


PPO_CONFIGS: dict[str, PPOConfig] = {
    "ant": PPOConfig(
        num_timesteps=50_000_000, num_envs=4096, batch_size=2048, unroll_length=5,
        num_minibatches=32, num_updates_per_batch=4, reward_scaling=10.0, entropy_cost=1e-2,
    ),
    "humanoid": PPOConfig(
        num_timesteps=30_000_000, num_envs=2048, batch_size=1024, unroll_length=10,
        num_minibatches=32, num_updates_per_batch=8, reward_scaling=0.1, entropy_cost=1e-3,
        num_evals=4,  # 30M steps (not Brax's 50M) to fit one GPU call of 10 minutes
    ),
}

# Training uses the paper's reward without the contact term: it costs one extra
# rne_postconstraint per physics step and is tiny for both robots (each force
# component is clipped: at most 0.04 per step for Ant, 0.004 for Humanoid).
TRAIN_REWARD_OVERRIDES = {"contact_cost_weight": 0.0}


def quality(env_name: str, policy, key: jax.Array, num_rollouts: int = 100, horizon: int = 1000) -> dict:
  """The δ = 0 check of a policy on the paper's reward (contact term included)."""
  env = make_env(env_name)
  fitness = jax.jit(make_fitness(env, policy, num_rollouts=num_rollouts, horizon=horizon))
  evaluation = fitness(key, jnp.zeros((1, env.action_size)))
  scores = summarize(evaluation)
  return {
      "num_rollouts": num_rollouts,
      "horizon": horizon,
      **{name: scores[name] for name in ("mean_return", "std_return")},
      "fraction_reaching_horizon": float(np.mean(scores["lengths"] == horizon)),
      **{name: scores[name] for name in ("mean_episode_length", "mean_forward_speed_m_per_s", "num_diverged")},
  }


def train(env_name: str, out: Path, *, steps: int | None = None, seed: int = 0,
          num_envs: int | None = None, episode_length: int | None = None, num_evals: int | None = None,
          discounting: float | None = None,
          quality_rollouts: int = 100, quality_horizon: int = 1000) -> dict:
  """Trains, saves and scores one policy; returns the metadata written beside it."""
  from brax.training.agents.ppo import checkpoint as ppo_checkpoint
  from brax.training.agents.ppo import networks as ppo_networks
  from brax.training.agents.ppo import train as ppo

  _compat.install_brax_compat()
  config = PPO_CONFIGS[env_name]
  if steps is not None:
    config = dataclasses.replace(config, num_timesteps=steps)
  if num_envs is not None:
    config = dataclasses.replace(config, num_envs=num_envs, batch_size=min(config.batch_size, num_envs))
  if episode_length is not None:
    config = dataclasses.replace(config, episode_length=episode_length)
  if num_evals is not None:
    config = dataclasses.replace(config, num_evals=num_evals)
  if discounting is not None:
    config = dataclasses.replace(config, discounting=discounting)
  env = make_env(env_name, **TRAIN_REWARD_OVERRIDES)
  evaluations = []
  start = time.perf_counter()

  def progress(step, metrics):
    reward = float(metrics.get("eval/episode_reward", float("nan")))
    elapsed = time.perf_counter() - start
    evaluations.append({"step": int(step), "eval_episode_reward": reward, "elapsed_s": elapsed})
    print(f"[{env_name}] step {int(step):>11,}  eval reward {reward:9.1f}  {elapsed:7.1f} s", flush=True)

  make_inference, params, _ = ppo.train(
      environment=env, seed=seed, progress_fn=progress, **dataclasses.asdict(config)
  )
  wall_clock = time.perf_counter() - start
  network_config = ppo_checkpoint.network_config(
      env.observation_size, env.action_size, config.normalize_observations, ppo_networks.make_ppo_networks
  )
  staging = out.with_name(out.name + ".partial")
  shutil.rmtree(staging, ignore_errors=True)
  staging.mkdir(parents=True)
  ppo_checkpoint.save(staging, config.num_timesteps, params, network_config)
  loaded = load_policy(staging, env)
  metadata = {
      "env": env_name,
      "seed": seed,
      "ppo_config": dataclasses.asdict(config),
      "train_reward_overrides": TRAIN_REWARD_OVERRIDES,
      "train_wall_clock_s": wall_clock,
      "train_env_steps_per_s": config.num_timesteps / wall_clock,
      "evaluations": evaluations,
      **provenance.provenance(),
  }
  provenance.write_json(staging / "metadata.json", metadata)
  scores = quality(env_name, loaded.policy, jax.random.PRNGKey(seed + 1), quality_rollouts, quality_horizon)
  provenance.write_json(staging / "quality.json", {**scores, **provenance.provenance()})
  if out.exists():
    shutil.rmtree(out)
  staging.rename(out)
  return {**metadata, "quality": scores}


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(prog="python -m mjx_attack.train", description=__doc__.splitlines()[0])
  parser.add_argument("--env", required=True, choices=ENV_NAMES)
  parser.add_argument("--steps", type=int, help="environment steps (default: the robot's PPO config)")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--num-envs", type=int, help="parallel training envs (default: the robot's PPO config)")
  parser.add_argument("--episode-length", type=int, help="training episode length (default 1000)")
  parser.add_argument("--num-evals", type=int, help="evaluations during training (default: the robot's PPO config)")
  parser.add_argument("--discounting", type=float, help="PPO's γ (default: the robot's PPO config)")
  parser.add_argument("--out", type=Path, help="checkpoint folder (default: policies/<env>)")
  parser.add_argument("--quality-rollouts", type=int, default=100)
  parser.add_argument("--quality-horizon", type=int, default=1000)
  args = parser.parse_args(argv)
  if args.steps is not None and args.steps < 1:
    parser.error(f"--steps must be >= 1, got {args.steps}")
  if args.discounting is not None and not 0 < args.discounting <= 1:
    parser.error(f"--discounting must be in (0, 1], got {args.discounting}")
  out = args.out or Path(__file__).resolve().parents[1] / "policies" / args.env
  result = train(args.env, out, steps=args.steps, seed=args.seed, num_envs=args.num_envs,
                 episode_length=args.episode_length, num_evals=args.num_evals, discounting=args.discounting,
                 quality_rollouts=args.quality_rollouts, quality_horizon=args.quality_horizon)
  q = result["quality"]
  print(f"[{args.env}] saved {out}: {result['train_wall_clock_s']:.0f} s, "
        f"return {q['mean_return']:.1f}, reached T {q['fraction_reaching_horizon']:.0%}, "
        f"speed {q['mean_forward_speed_m_per_s']:.2f} m/s")
  return 0


if __name__ == "__main__":
  sys.exit(main())
