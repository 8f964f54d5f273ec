"""Train a Stable-Baselines3 victim in Gymnasium's own MuJoCo env (MuJoCo C, CPU), with RL Zoo's
hyperparameters for it (:data:`RECIPES`: PPO on Hopper, SAC on HalfCheetah), so the attack has policies
trained where users train theirs.

    python -m mjx_attack.train.sb3 --env Hopper-v5 --out policies/sb3-hopper-ppo
    python -m mjx_attack.train.sb3 --env HalfCheetah-v5 --out policies/sb3-halfcheetah-sac
    python -m mjx_attack.train.sb3 --evaluate policies/sb3-hopper-ppo --episodes 1000   # quality.json

Every ``--checkpoint-every`` steps it writes ``model.zip``, ``vecnormalize.pkl`` where the recipe
normalizes (atomically) and
``training.json`` (steps reached, wall time, the hyperparameters), so a run stopped early still ships
a consistent policy of a stated number of steps. Needs the ``gymnasium`` extra.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any


@dataclasses.dataclass(frozen=True)
class Recipe:
  """One victim's training: SB3 algorithm, RL Zoo's hyperparameters for it and the score RL Zoo published."""

  algorithm: str  # an SB3 class name
  hyperparameters: dict[str, Any]
  source: str
  published: dict[str, Any]


# RL Zoo's tuned entries (rl-baselines3-zoo hyperparams/<algo>.yml; v3 names there, v5 has the same robots)
# and its benchmark.md rows for the agents those entries trained: deterministic policy, 150,000 evaluation steps.
RECIPES: dict[str, Recipe] = {
    "Hopper-v5": Recipe(
        "PPO",
        {"normalize": True, "n_envs": 1, "policy": "MlpPolicy", "n_timesteps": 1_000_000, "batch_size": 32,
         "n_steps": 512, "gamma": 0.999, "learning_rate": 9.80828e-05, "ent_coef": 0.00229519, "clip_range": 0.2,
         "n_epochs": 5, "gae_lambda": 0.99, "max_grad_norm": 0.7, "vf_coef": 0.835671,
         "policy_kwargs": {"log_std_init": -2, "ortho_init": False, "activation_fn": "ReLU",
                           "net_arch": {"pi": [256, 256], "vf": [256, 256]}}},
        "rl-baselines3-zoo hyperparams/ppo.yml (Hopper)",
        {"source": "rl-baselines3-zoo benchmark.md, row 'ppo Hopper-v3'", "env": "Hopper-v3",
         "mean_reward": 2410.435, "std_reward": 10.026, "n_timesteps": "1M", "eval_episodes": 150,
         "eval_timesteps": 150000}),
    # SAC's MuJoCo defaults there: SB3's own SAC defaults (lr 3e-4, batch 256, buffer 1e6, τ 0.005, γ 0.99,
    # one gradient step an env step, entropy auto, [256, 256] ReLU) and 10,000 random steps first.
    "HalfCheetah-v5": Recipe(
        "SAC",
        {"normalize": False, "n_envs": 1, "policy": "MlpPolicy", "n_timesteps": 1_000_000,
         "learning_starts": 10_000},
        "rl-baselines3-zoo hyperparams/sac.yml (HalfCheetah, the MuJoCo defaults)",
        {"source": "rl-baselines3-zoo benchmark.md, row 'sac HalfCheetah-v3'", "env": "HalfCheetah-v3",
         "mean_reward": 9535.451, "std_reward": 100.470, "n_timesteps": "1M", "eval_episodes": 150,
         "eval_timesteps": 150000}),
}

# The keyword arguments of each algorithm's constructor that a recipe may set.
_ALGORITHM_KEYS = {
    "PPO": ("batch_size", "n_steps", "gamma", "learning_rate", "ent_coef", "clip_range", "n_epochs", "gae_lambda",
            "max_grad_norm", "vf_coef"),
    "SAC": ("learning_starts", "learning_rate", "batch_size", "buffer_size", "gamma", "tau", "train_freq",
            "gradient_steps", "ent_coef"),
}


def recipe_for(env_id: str) -> Recipe:
  """The recipe of ``env_id``; one line naming the known ones otherwise."""
  if env_id not in RECIPES:
    raise SystemExit(f"no training recipe for {env_id!r}; known: {', '.join(RECIPES)}")
  return RECIPES[env_id]


def _atomic_save(save, path: Path) -> None:
    """Call ``save(tmp)`` on a temporary file beside ``path``, then rename it into place."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    os.chmod(tmp, 0o644)
    try:
        save(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _write_json(path: Path, payload: dict) -> None:
    _atomic_save(lambda tmp: Path(tmp).write_text(json.dumps(payload, indent=2) + "\n"), path)


def train(env_id: str, steps: int, out: Path, seed: int, checkpoint_every: int) -> None:
    """Train ``env_id``'s :data:`RECIPES` entry; checkpoint into ``out``."""
    import gymnasium
    import stable_baselines3
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    recipe = recipe_for(env_id)
    hp = recipe.hyperparameters
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    venv = DummyVecEnv([lambda: gymnasium.make(env_id)])
    if hp["normalize"]:
        venv = VecNormalize(venv, gamma=hp["gamma"])
    kwargs = {}
    if "policy_kwargs" in hp:
        kwargs["policy_kwargs"] = dict(hp["policy_kwargs"],
                                       activation_fn=getattr(torch.nn, hp["policy_kwargs"]["activation_fn"]))
    kwargs.update({k: hp[k] for k in _ALGORITHM_KEYS[recipe.algorithm] if k in hp})
    model = getattr(stable_baselines3, recipe.algorithm)(hp["policy"], venv, seed=seed, device="cpu", **kwargs)
    start = time.time()
    versions = {"gymnasium": gymnasium.__version__, "torch": torch.__version__,
                "stable_baselines3": stable_baselines3.__version__,
                "mujoco": __import__("mujoco").__version__}

    def checkpoint(reached: int, done: bool) -> None:
        _atomic_save(lambda tmp: model.save(tmp), out / "model.zip")
        if hp["normalize"]:
            _atomic_save(lambda tmp: venv.save(tmp), out / "vecnormalize.pkl")
        _write_json(out / "training.json", {
            "env_id": env_id, "algorithm": recipe.algorithm, "seed": seed, "timesteps_requested": steps,
            "timesteps_reached": reached, "finished": done, "wall_seconds": round(time.time() - start, 1),
            "hyperparameters": hp, "hyperparameters_source": recipe.source, "versions": versions})

    class Checkpoint(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % checkpoint_every == 0:
                checkpoint(self.num_timesteps, False)
            return True

    model.learn(total_timesteps=steps, callback=Checkpoint())
    checkpoint(model.num_timesteps, True)


def _episodes(task: tuple[str, str, int, int]) -> dict:
  """One worker's share of :func:`evaluate`: (zip, env id, first seed, count) -> :func:`run_episodes`'s dict."""
  import numpy as np

  from mjx_attack.confirm import run_episodes
  from mjx_attack.envs.gymnasium_robots import KNOWN_PARAMETERS
  from mjx_attack.envs.gymnasium_source import read_source
  from mjx_attack.external_policies import load_external

  zip_path, env_id, first, count = task
  source = read_source(env_id, {}, KNOWN_PARAMETERS)
  loaded = load_external(f"sb3:{zip_path}")
  return run_episodes(source, loaded.policy, np.zeros(loaded.action_size), count, source.max_episode_steps, first)


def _max_steps(env_id: str) -> int:
  import gymnasium

  return gymnasium.spec(env_id).max_episode_steps


def evaluate(folder: Path, episodes: int, seed: int = 0, workers: int = 1) -> dict:
  """The policy in ``folder`` (model.zip, vecnormalize.pkl) on ``episodes`` episodes of Gymnasium's own env at its
  full time limit (seeds ``seed`` …), as the attack loads it (:mod:`mjx_attack.external_policies`), in ``workers``
  processes; writes ``quality.json``."""
  import multiprocessing

  import numpy as np

  from mjx_attack.stats import mean_ci, wilson_interval

  training = json.loads((folder / "training.json").read_text())
  shares = np.array_split(np.arange(seed, seed + episodes), workers)
  tasks = [(str((folder / "model.zip").resolve()), training["env_id"], int(s[0]), len(s)) for s in shares if len(s)]
  start = time.time()
  with multiprocessing.get_context("spawn").Pool(len(tasks)) as pool:  # spawn: no forked JAX runtime
    parts = pool.map(_episodes, tasks)
  run = {name: np.concatenate([part[name] for part in parts]) for name in ("returns", "lengths", "fell")}
  horizon = int(_max_steps(training["env_id"]))
  reached = int(np.sum(~run["fell"] & (run["lengths"] == horizon)))
  mean, low, high = mean_ci(run["returns"])
  quality = {
      "env_id": training["env_id"], "where": "Gymnasium's own env (MuJoCo C), deterministic policy",
      "episodes": episodes, "horizon": horizon, "seeds": [seed, seed + episodes - 1],
      "timesteps_trained": training["timesteps_reached"],
      "reach_T_fraction": reached / episodes, "reach_T_ci95": list(wilson_interval(reached, episodes)),
      "mean_return": mean, "mean_return_ci95": [low, high], "std_return": float(np.std(run["returns"])),
      "mean_episode_length": float(np.mean(run["lengths"])), "published": recipe_for(training["env_id"]).published,
      "wall_seconds": round(time.time() - start, 1), "workers": len(tasks), "versions": training["versions"],
  }
  _write_json(folder / "quality.json", quality)
  return quality


def main(argv: list[str] | None = None) -> None:
    """CLI entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Hopper-v5", choices=sorted(RECIPES))
    parser.add_argument("--steps", type=int, help="env steps (default: the recipe's)")
    parser.add_argument("--out", type=Path, help="the victim's folder (training)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint-every", type=int, default=50_000)
    parser.add_argument("--evaluate", type=Path, help="score the policy in this folder instead of training (quality.json)")
    parser.add_argument("--episodes", type=int, default=1000, help="with --evaluate: Gymnasium episodes")
    parser.add_argument("--workers", type=int, default=1, help="with --evaluate: processes the episodes are split over")
    args = parser.parse_args(argv)
    if args.evaluate is None and args.out is None:
      parser.error("--out is required to train")
    if args.evaluate is not None:
      scores = evaluate(args.evaluate, args.episodes, workers=args.workers)
      print(json.dumps({k: v for k, v in scores.items() if k != "versions"}, indent=1))
    else:
      steps = args.steps or recipe_for(args.env).hyperparameters["n_timesteps"]
      train(args.env, steps, args.out, args.seed, args.checkpoint_every)


if __name__ == "__main__":
    main()
