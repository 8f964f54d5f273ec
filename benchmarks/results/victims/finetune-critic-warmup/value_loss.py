"""The critic warm-up's value loss, PPO iteration by iteration, from an Ant pick saved without its value net.

    python benchmarks/results/victims/finetune-critic-warmup/value_loss.py --seed 1 --learning-rate 1e-4

The warm-up of ``train --critic-warmup-steps`` (policy frozen, ``train.frozen_policy_networks``) with an
evaluation after every iteration, so Brax reports the value loss of each (``training/v_loss``, PPO's
0.5 · vf_coefficient · mean squared error against the GAE returns, averaged over the iteration). PPO
settings, training-only reward changes and physics are the pick's own recipe (its ``metadata.json``), as
in the runs in this folder. Writes ``value_loss-seed<S>-lr<LR>.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from mjx_attack import _compat, provenance, train
from mjx_attack.envs import make_env
from mjx_attack.policies import load_policy


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--seed", type=int, required=True)
  p.add_argument("--learning-rate", type=float, default=1e-4)
  p.add_argument("--iterations", type=int, default=5)
  args = p.parse_args()
  from brax.training.agents.ppo import train as ppo

  _compat.install_brax_compat()
  start_policy = f"policies/candidates/ant-seed{args.seed}-newton4"
  recipe = train.Recipe.from_metadata(json.loads((Path(start_policy) / "metadata.json").read_text()))
  base = recipe.ppo
  per_iteration = base.batch_size * base.unroll_length * base.num_minibatches
  config = dataclasses.replace(base, learning_rate=args.learning_rate,
                               num_timesteps=args.iterations * per_iteration, num_evals=args.iterations + 1)
  overrides = recipe.train_reward_overrides
  env = make_env(recipe.env, physics=recipe.policy_physics, **overrides)
  restore = load_policy(start_policy, env).params
  rows, start = [], time.perf_counter()

  def progress(step, metrics):
    row = {"step": int(step), "elapsed_s": time.perf_counter() - start,
           "eval_episode_reward": float(metrics["eval/episode_reward"]),
           "v_loss": float(metrics["training/v_loss"]) if "training/v_loss" in metrics else None}
    rows.append(row)
    print(row, flush=True)

  ppo.train(environment=env, seed=args.seed, progress_fn=progress, restore_params=restore, restore_value_fn=False,
            network_factory=train.frozen_policy_networks, **dataclasses.asdict(config))
  out = Path(__file__).resolve().parent / f"value_loss-seed{args.seed}-lr{args.learning_rate:g}.json"
  provenance.write_json(out, {"start_policy": start_policy, "physics": recipe.policy_physics,
                              "train_reward_overrides": overrides,
                              "ppo_config": dataclasses.asdict(config), "env_steps_per_iteration": per_iteration,
                              "evaluations": rows, **provenance.provenance()})
  print(out)


if __name__ == "__main__":
  main()
