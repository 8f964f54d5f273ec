"""A victim's training recipe: PPO settings, physics, training-only reward changes, seed, start, fine-tune.

Everything that determines a trained policy, as its ``metadata.json`` stores it (:meth:`Recipe.to_json`,
:meth:`Recipe.from_metadata`). Each robot's defaults (PPO settings, training physics, training-only reward
changes, the bar a shipped victim must meet) are its record's, :attr:`mjx_attack.robots.Robot.training`.
"""

from __future__ import annotations

import dataclasses

from mjx_attack.physics import DEFAULT_PHYSICS
from mjx_attack.robots import PPOConfig, TrainingDefaults, robot, robot_names

# PPO trains in MJX's JAX implementation: Brax's auto-reset selects every leaf of the state by its done flag,
# and MuJoCo Warp's contact buffers are shared by the batch, not one per env.
TRAINING_IMPL = "jax"


def robot_defaults(env_name: str) -> TrainingDefaults:
  """The training defaults of robot ``env_name`` (its record's); ValueError for a robot without any."""
  trainable = robot_names("training")
  if env_name not in trainable:
    raise ValueError(f"no training defaults for env {env_name!r}; there are for {', '.join(trainable)}")
  return robot(env_name).training


@dataclasses.dataclass(frozen=True)
class FineTune:
  """A second PPO phase that continues from the first one's final params in another physics.

  Its evaluations are the candidate checkpoints, scored in its physics (the
  policy's training physics). PPO settings other than these are the recipe's.
  """

  num_timesteps: int
  physics: str
  num_evals: int = 5


@dataclasses.dataclass(frozen=True)
class Recipe:
  """Everything that determines a trained policy, as stored in its ``metadata.json``.

  Attributes:
    env: robot name.
    seed: PPO's seed (network init, training rollouts).
    ppo: the PPO hyperparameters.
    physics: named physics setting of (the first phase of) training, or 'native';
      None: the robot's default (:func:`robot_defaults`).
    train_reward_overrides: reward fields changed for training only (evaluation
      always uses the env's own reward and termination: the paper's for Ant and
      Humanoid, Brax's for its robots); None: the robot's default.
    init_from: a policy (name or folder) to fine-tune instead of starting from
      scratch, or None.
    finetune: an optional second phase in another physics.
    critic_warmup_steps: PPO steps that train only the value function (the
      policy frozen, see :func:`frozen_policy_networks`) before the first phase;
      for an ``init_from`` saved without its value net, whose fresh critic would
      otherwise steer the first updates.
    critic_warmup_learning_rate: Adam's learning rate during the warm-up
      (None: the PPO config's); the policy is frozen, so it may be higher.
  """

  env: str
  seed: int
  ppo: PPOConfig
  physics: str | None = None
  train_reward_overrides: dict | None = None
  init_from: str | None = None
  finetune: FineTune | None = None
  critic_warmup_steps: int = 0
  critic_warmup_learning_rate: float | None = None

  def __post_init__(self):
    defaults = robot_defaults(self.env)
    if self.physics is None:
      object.__setattr__(self, "physics", defaults.physics)
    if self.train_reward_overrides is None:
      object.__setattr__(self, "train_reward_overrides", dict(defaults.train_reward_overrides))

  @property
  def policy_physics(self) -> str:
    """The physics the policy was trained in last: where it is scored and, by default, attacked."""
    return self.finetune.physics if self.finetune is not None else self.physics

  def to_json(self) -> dict:
    return {"env": self.env, "seed": self.seed, "ppo_config": dataclasses.asdict(self.ppo), "physics": self.physics,
            "train_reward_overrides": self.train_reward_overrides, "init_from": self.init_from,
            "finetune": dataclasses.asdict(self.finetune) if self.finetune is not None else None,
            "policy_physics": self.policy_physics, "critic_warmup_steps": self.critic_warmup_steps,
            "critic_warmup_learning_rate": self.critic_warmup_learning_rate}

  @classmethod
  def from_metadata(cls, metadata: dict) -> "Recipe":
    """The recipe of a shipped policy's ``metadata.json`` (older files: Brax physics, the robot's reward
    overrides, from scratch)."""
    overrides = metadata.get("train_reward_overrides")
    overrides = dict(overrides if overrides is not None else robot_defaults(metadata["env"]).train_reward_overrides)
    if "healthy_z_range" in overrides:
      overrides["healthy_z_range"] = tuple(overrides["healthy_z_range"])
    finetune = metadata.get("finetune")
    return cls(env=metadata["env"], seed=int(metadata["seed"]), ppo=PPOConfig(**metadata["ppo_config"]),
               physics=metadata.get("physics", DEFAULT_PHYSICS), train_reward_overrides=overrides,
               init_from=metadata.get("init_from"), finetune=FineTune(**finetune) if finetune else None,
               critic_warmup_steps=int(metadata.get("critic_warmup_steps", 0)),
               critic_warmup_learning_rate=metadata.get("critic_warmup_learning_rate"))


def default_recipe(env_name: str, seed: int = 0) -> Recipe:
  """Robot ``env_name``'s recipe from its defaults (:func:`robot_defaults`: PPO settings, physics, reward overrides)."""
  return Recipe(env=env_name, seed=seed, ppo=robot_defaults(env_name).ppo)
