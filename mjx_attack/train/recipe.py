"""A victim's training recipe: PPO settings, physics, training-only reward changes, seed, start, fine-tune.

Everything that determines a trained policy, as its ``metadata.json`` stores it (:meth:`Recipe.to_json`,
:meth:`Recipe.from_metadata`), and each robot's defaults in one table, :data:`ROBOT_DEFAULTS` (PPO
settings, training physics, training-only reward changes, the bar a shipped victim must meet).
"""

from __future__ import annotations

import dataclasses

from mjx_attack import quality
from mjx_attack.envs import NATIVE_PHYSICS
from mjx_attack.physics import DEFAULT_PHYSICS


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """Brax PPO hyperparameters (defaults: Brax's published MJX Ant / Humanoid settings)."""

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
  clipping_epsilon: float = 0.3  # Brax's
  max_grad_norm: float | None = None  # Brax's: no clipping


# Training uses the paper's reward without the contact term: it costs one extra
# rne_postconstraint per physics step and is tiny for both robots (each force
# component is clipped: at most 0.04 per step for Ant, 0.004 for Humanoid).
TRAIN_REWARD_OVERRIDES = {"contact_cost_weight": 0.0}

# PPO trains in MJX's JAX implementation: Brax's auto-reset selects every leaf of the state by its done flag,
# and MuJoCo Warp's contact buffers are shared by the batch, not one per env.
TRAINING_IMPL = "jax"

_PAPER_TARGETS = "the paper robots' victim targets: reach T in >= 95 % of fresh episodes, a speed floor"
# The Brax robots' reference: CleanRL's PPO on Gymnasium MuJoCo v4 (ppo_continuous_action.py, 1M steps, mean of
# 3 seeds; github.com/vwxyzjn/cleanrl docs/benchmark/ppo_continuous_action.md). Its speed is the one a
# 1000-step episode needs to score that return: (return - 1000 x healthy bonus) / 1000, the control cost
# (at most 0.003 a step for Hopper and Walker2d, 0.6 for HalfCheetah) left out.
_CLEANRL = ("CleanRL ppo_continuous_action {env}: mean return {value} (github.com/vwxyzjn/cleanrl "
            "docs/benchmark/ppo_continuous_action.md)")


def _cpu_ppo(num_timesteps: int) -> PPOConfig:
  """Brax PPO for a CPU, after CleanRL's ppo_continuous_action: few env steps, many updates. 2048 transitions an
  update (64 envs × 32 steps), 10 epochs of 8 minibatches of 256, γ = 0.995 (minibatches of 64, CleanRL's,
  let Hopper's critic diverge at learning rate 3e-4)."""
  return PPOConfig(num_timesteps=num_timesteps, num_envs=64, batch_size=8, unroll_length=32, num_minibatches=8,
                   num_updates_per_batch=10, reward_scaling=0.1, entropy_cost=1e-3, discounting=0.995, num_evals=11)


_CPU_SOURCE = "CleanRL ppo_continuous_action's update sizes on Brax PPO (see _cpu_ppo)"


@dataclasses.dataclass(frozen=True)
class RobotDefaults:
  """One robot's training defaults, all in one place (as mujoco_playground's ``default_config(env)``).

  Attributes:
    ppo: the PPO hyperparameters.
    physics: the training physics: a setting of :mod:`mjx_attack.physics`, or 'native' (the Brax
      env's own solver options, its MJCF's: what Brax trains its robots in).
    bar: what a shipped victim must show on fresh rollouts; its speed is checkpoint selection's floor.
    train_reward_overrides: reward fields changed for training only (arguments of the env's factory).
    source: where the PPO settings come from.
  """

  ppo: PPOConfig
  physics: str
  bar: quality.QualityBar
  train_reward_overrides: dict = dataclasses.field(default_factory=dict)
  source: str = ""


ROBOT_DEFAULTS: dict[str, RobotDefaults] = {
    "ant": RobotDefaults(
        ppo=PPOConfig(num_timesteps=50_000_000, num_envs=4096, batch_size=2048, unroll_length=5,
                      num_minibatches=32, num_updates_per_batch=4, reward_scaling=10.0, entropy_cost=1e-2),
        physics=DEFAULT_PHYSICS, train_reward_overrides=TRAIN_REWARD_OVERRIDES,
        bar=quality.QualityBar(reach_horizon=0.95, speed=1.5, reference=_PAPER_TARGETS),
        source="Brax's MJX Ant settings (brax notebooks/training.ipynb)"),
    "humanoid": RobotDefaults(
        ppo=PPOConfig(num_timesteps=30_000_000, num_envs=2048, batch_size=1024, unroll_length=10,
                      num_minibatches=32, num_updates_per_batch=8, reward_scaling=0.1, entropy_cost=1e-3,
                      num_evals=4),  # 30M steps (not Brax's 50M): one GPU call of 10 minutes
        physics=DEFAULT_PHYSICS, train_reward_overrides=TRAIN_REWARD_OVERRIDES,
        bar=quality.QualityBar(reach_horizon=0.95, speed=1.0, reference=_PAPER_TARGETS),
        source="Brax's MJX Humanoid settings (brax notebooks/training.ipynb), 30M steps"),
    "hopper": RobotDefaults(
        # CleanRL's ratio clip and gradient clip too: Brax's defaults let its updates undo its gait
        # (benchmarks/results/victims/hopper-seed0)
        ppo=dataclasses.replace(_cpu_ppo(4_000_000), clipping_epsilon=0.2, max_grad_norm=0.5),
        physics=NATIVE_PHYSICS,
        bar=quality.QualityBar(reach_horizon=0.95, speed=1.38, mean_return=2382.86,
                               reference=_CLEANRL.format(env="Hopper-v4", value="2382.86 +- 271.74")),
        source=_CPU_SOURCE + ", with its clip coefficient 0.2 and gradient norm 0.5"),
    "walker2d": RobotDefaults(
        ppo=_cpu_ppo(4_000_000), physics=NATIVE_PHYSICS,
        bar=quality.QualityBar(reach_horizon=0.95, speed=1.29, mean_return=2287.95,
                               reference=_CLEANRL.format(env="Walker2d-v4", value="2287.95 +- 571.78")),
        source=_CPU_SOURCE),
    "halfcheetah": RobotDefaults(
        ppo=_cpu_ppo(4_000_000), physics=NATIVE_PHYSICS,
        # it has no termination: every episode reaches T, so only return and speed are compared
        bar=quality.QualityBar(reach_horizon=None, speed=1.44, mean_return=1442.64,
                               reference=_CLEANRL.format(env="HalfCheetah-v4", value="1442.64 +- 46.03")),
        source=_CPU_SOURCE),
}
TRAINABLE_ENV_NAMES: tuple[str, ...] = tuple(ROBOT_DEFAULTS)
# Views of the table, by robot.
PPO_CONFIGS: dict[str, PPOConfig] = {name: robot.ppo for name, robot in ROBOT_DEFAULTS.items()}
SPEED_FLOORS: dict[str, float] = {name: robot.bar.speed for name, robot in ROBOT_DEFAULTS.items()}


def robot_defaults(env_name: str) -> RobotDefaults:
  """The training defaults of robot ``env_name``; ValueError for a robot without any."""
  if env_name not in ROBOT_DEFAULTS:
    raise ValueError(f"no training defaults for env {env_name!r}; there are for {', '.join(ROBOT_DEFAULTS)}")
  return ROBOT_DEFAULTS[env_name]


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
      None: the robot's default (:data:`ROBOT_DEFAULTS`).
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
  """Robot ``env_name``'s recipe from :data:`ROBOT_DEFAULTS` (PPO settings, physics, reward overrides)."""
  return Recipe(env=env_name, seed=seed, ppo=robot_defaults(env_name).ppo)
