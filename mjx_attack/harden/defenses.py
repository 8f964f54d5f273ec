"""Defenses as PPO training: randomized torque gains, and the gains of an attack population.

Both train with :func:`mjx_attack.train.train` (Brax PPO on MJX, honest checkpoint
choice, ``metadata.json`` and ``quality.json``) on the env wrapped by
:class:`~mjx_attack.harden.wrapper.TorqueGainWrapper`; the defense (ε, where δ
comes from, the population itself) is recorded in ``metadata.json``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mjx_attack.harden.wrapper import GainDistribution, TorqueGainWrapper, make_sampler
from mjx_attack.physics import DEFAULT_PHYSICS
from mjx_attack.train import Defense, PPOConfig, Recipe, ScoringConfig, train

THREAT_MODEL = "a' = (1 + δ)⊙a, one δ per training episode, not observed by the policy"


@dataclasses.dataclass(frozen=True)
class TrainingConfig:
  """One PPO run of a defense.

  Attributes:
    ppo: PPO settings (``num_timesteps`` = this run's env steps; ``episode_length``
      also bounds each δ's episode).
    scoring: train()'s checkpoint selection and fresh score.
    physics: training physics (a name of :mod:`mjx_attack.physics`).
  """

  ppo: PPOConfig
  scoring: ScoringConfig
  physics: str = DEFAULT_PHYSICS


def gain_defense(action_size: int, distribution: GainDistribution, episode_length: int,
                 population: np.ndarray | None = None, **description) -> Defense:
  """The :class:`~mjx_attack.train.Defense` that trains on per-episode torque gains.

  Args:
    action_size: N_a.
    distribution: ε and the share of episodes drawn from ``population``.
    episode_length: PPO's episode length (δ is redrawn at the time limit too).
    population: [K, N_a] attack perturbations, or None for uniform gains only.
    **description: more JSON-able fields for ``metadata.json``'s ``defense``.
  """
  sample = make_sampler(distribution, action_size, population)
  kind = "randomized_torque_gains" if population is None else "attack_population_gains"
  recorded = {"kind": kind, "threat_model": THREAT_MODEL, "epsilon": distribution.epsilon,
              "attack_fraction": distribution.attack_fraction, "episode_length": episode_length,
              "population_size": 0 if population is None else int(np.shape(population)[0]),
              **description}
  if population is not None:
    recorded["population"] = np.asarray(population).tolist()
  return Defense(wrap=lambda env: TorqueGainWrapper(env, sample, episode_length), description=recorded)


def train_with_gains(env_name: str, out: Path, training: TrainingConfig, defense: Defense, *, seed: int,
                     init_from: str | None, log: Callable[[str], None] = lambda line: None) -> dict:
  """PPO under ``defense`` from ``init_from`` (a policy name or folder; None: from scratch) into ``out``.

  Returns train()'s metadata (with ``quality``).
  """
  recipe = Recipe(env=env_name, seed=seed, ppo=training.ppo, physics=training.physics, init_from=init_from)
  return train(recipe, out, training.scoring, defense=defense, log=log)


def train_randomized_gains(env_name: str, epsilon: float, out: Path, training: TrainingConfig, *, action_size: int,
                           seed: int = 0, init_from: str | None = None,
                           log: Callable[[str], None] = lambda line: None) -> dict:
  """Defense 1: PPO where every episode draws δ ~ U([−ε, ε]^N_a) (see :func:`train_with_gains`)."""
  defense = gain_defense(action_size, GainDistribution(epsilon), training.ppo.episode_length,
                         start=init_from or "scratch")
  return train_with_gains(env_name, out, training, defense, seed=seed, init_from=init_from, log=log)
