"""Train a Stable-Baselines3 PPO victim in Gymnasium's own MuJoCo env (MuJoCo C, CPU), with RL Zoo's
hyperparameters, so the attack has a policy trained where users train theirs.

    python -m mjx_attack.train.sb3 --env Hopper-v5 --steps 1000000 --out policies/sb3-hopper-ppo
    python -m mjx_attack.train.sb3 --evaluate policies/sb3-hopper-ppo --episodes 1000   # quality.json

Every ``--checkpoint-every`` steps it writes ``model.zip`` and ``vecnormalize.pkl`` (atomically) and
``training.json`` (steps reached, wall time, the hyperparameters), so a run stopped early still ships
a consistent policy of a stated number of steps. Needs the ``gymnasium`` extra.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

# RL Zoo's hyperparams/ppo.yml entry for the MuJoCo Hopper (v4 there; v5 has the same robot).
RL_ZOO_HOPPER_PPO: dict[str, Any] = {
    "normalize": True,
    "n_envs": 1,
    "policy": "MlpPolicy",
    "n_timesteps": 1_000_000,
    "batch_size": 32,
    "n_steps": 512,
    "gamma": 0.999,
    "learning_rate": 9.80828e-05,
    "ent_coef": 0.00229519,
    "clip_range": 0.2,
    "n_epochs": 5,
    "gae_lambda": 0.99,
    "max_grad_norm": 0.7,
    "vf_coef": 0.835671,
    "policy_kwargs": {"log_std_init": -2, "ortho_init": False, "activation_fn": "ReLU",
                      "net_arch": {"pi": [256, 256], "vf": [256, 256]}},
}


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
    """Train PPO with :data:`RL_ZOO_HOPPER_PPO` on ``env_id``; checkpoint into ``out``."""
    import gymnasium
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    hp = RL_ZOO_HOPPER_PPO
    venv = VecNormalize(DummyVecEnv([lambda: gymnasium.make(env_id)]), gamma=hp["gamma"])
    kwargs = dict(hp["policy_kwargs"], activation_fn=getattr(torch.nn, hp["policy_kwargs"]["activation_fn"]))
    model = PPO(hp["policy"], venv, seed=seed, device="cpu", policy_kwargs=kwargs,
                **{k: hp[k] for k in ("batch_size", "n_steps", "gamma", "learning_rate", "ent_coef",
                                      "clip_range", "n_epochs", "gae_lambda", "max_grad_norm", "vf_coef")})
    start = time.time()
    versions = {"gymnasium": gymnasium.__version__, "torch": torch.__version__,
                "stable_baselines3": __import__("stable_baselines3").__version__,
                "mujoco": __import__("mujoco").__version__}

    def checkpoint(reached: int, done: bool) -> None:
        _atomic_save(lambda tmp: model.save(tmp), out / "model.zip")
        _atomic_save(lambda tmp: venv.save(tmp), out / "vecnormalize.pkl")
        _write_json(out / "training.json", {
            "env_id": env_id, "algorithm": "PPO", "seed": seed, "timesteps_requested": steps,
            "timesteps_reached": reached, "finished": done, "wall_seconds": round(time.time() - start, 1),
            "hyperparameters": hp, "hyperparameters_source": "rl-baselines3-zoo hyperparams/ppo.yml (Hopper)",
            "versions": versions})

    class Checkpoint(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % checkpoint_every == 0:
                checkpoint(self.num_timesteps, False)
            return True

    model.learn(total_timesteps=steps, callback=Checkpoint())
    checkpoint(model.num_timesteps, True)


# RL Zoo's benchmark.md (rl-baselines3-zoo) for its PPO Hopper agent, the same hyperparameters and 1e6 steps:
# deterministic policy, 150 evaluation episodes (150,000 steps: every one ran the full 1000 steps).
PUBLISHED_SCORE = {"source": "rl-baselines3-zoo benchmark.md, row 'ppo Hopper-v3'", "env": "Hopper-v3",
                   "mean_reward": 2410.435, "std_reward": 10.026, "n_timesteps": "1M", "eval_episodes": 150,
                   "eval_timesteps": 150000}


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
      "mean_episode_length": float(np.mean(run["lengths"])), "published": PUBLISHED_SCORE,
      "wall_seconds": round(time.time() - start, 1), "workers": len(tasks), "versions": training["versions"],
  }
  _write_json(folder / "quality.json", quality)
  return quality


def main(argv: list[str] | None = None) -> None:
    """CLI entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=RL_ZOO_HOPPER_PPO["n_timesteps"])
    parser.add_argument("--out", type=Path, default=Path("policies/sb3-hopper-ppo"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint-every", type=int, default=50_000)
    parser.add_argument("--evaluate", type=Path, help="score the policy in this folder instead of training (quality.json)")
    parser.add_argument("--episodes", type=int, default=1000, help="with --evaluate: Gymnasium episodes")
    parser.add_argument("--workers", type=int, default=1, help="with --evaluate: processes the episodes are split over")
    args = parser.parse_args(argv)
    if args.evaluate is not None:
      scores = evaluate(args.evaluate, args.episodes, workers=args.workers)
      print(json.dumps({k: v for k, v in scores.items() if k != "versions"}, indent=1))
    else:
      train(args.env, args.steps, args.out, args.seed, args.checkpoint_every)


if __name__ == "__main__":
    main()
