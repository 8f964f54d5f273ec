"""What the package knows of each built-in robot, in one record a robot (as Playground's per-env ``default_config()``).

    from mjx_attack.robots import paper_population, robot
    robot("ant").paper.population          # 120, the paper's NP
    robot("hopper").training.ppo           # its PPO recipe; .training.bar: what its shipped victim must show
    paper_population("reacher")            # 30: the paper's 15 per actuator, for a robot the paper did not run

A :class:`Robot` holds the paper's sizes and budget where the paper ran the robot, the shipped victim, the
PPO recipe, the physics it trains in and the bar its victim must meet, whether it has a MuJoCo C reference
(:mod:`mjx_attack.reference`), the reproduction's budgets and the hardening's PPO steps. The workflows read it;
the cpu / paper sizes built on it are :mod:`mjx_attack.presets`. The physics a robot is attacked in is its
shipped victim's training physics (its ``metadata.json``, :func:`mjx_attack.policies.policy_physics`).
"""

from __future__ import annotations

import dataclasses

from mjx_attack.envs import NATIVE_PHYSICS, make_env
from mjx_attack.external_policies import shipped_gymnasium_policy
from mjx_attack.envs.gymnasium_source import PREFIX as GYMNASIUM_PREFIX
from mjx_attack.physics import DEFAULT_PHYSICS

PAPER_POPULATION_PER_ACTUATOR = 15  # the paper's NP = 120 for Ant's 8 actuators and 255 for Humanoid's 17
PAPER_ROLLOUTS = 100  # the paper's M, rollouts per candidate
PAPER_HORIZON = 1000  # the paper's T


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


@dataclasses.dataclass(frozen=True)
class QualityBar:
  """What an unattacked victim must show on fresh rollouts in its training physics to be shipped.

  Attributes:
    reach_horizon: least fraction of episodes that reach T; None for a robot that cannot
      fall (no termination, e.g. HalfCheetah), where every episode reaches T.
    speed: least mean forward speed, m/s (checkpoint selection's floor as well).
    mean_return: least mean return, or None where no reference return is compared.
    reference: where the return and speed come from, and which number they compare with.
  """

  reach_horizon: float | None
  speed: float
  mean_return: float | None = None
  reference: str = ""

  def __post_init__(self):
    if self.reach_horizon is not None and not 0 < self.reach_horizon <= 1:
      raise ValueError(f"QualityBar.reach_horizon must be in (0, 1] or None, got {self.reach_horizon}")

  def check(self, score: dict) -> dict:
    """Each target of the bar against ``score`` (a :func:`mjx_attack.quality.summarize_unattacked` dict):
    measured, needed, met."""
    targets = [("mean_forward_speed_m_per_s", self.speed), ("mean_return", self.mean_return),
               ("fraction_reaching_horizon", self.reach_horizon)]
    checks = {name: {"measured": score[name], "needed": needed, "met": bool(score[name] >= needed)}
              for name, needed in targets if needed is not None}
    return {"passed": all(c["met"] for c in checks.values()), "checks": checks}

  def to_json(self) -> dict:
    return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class TrainingDefaults:
  """How a robot's victims are trained.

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
  bar: QualityBar
  train_reward_overrides: dict = dataclasses.field(default_factory=dict)
  source: str = ""


@dataclasses.dataclass(frozen=True)
class PaperFacts:
  """What the paper ran on a robot: its DE population, rollouts and horizon, and one search's budget.

  Attributes:
    population: DE's NP.
    actuators: the robot's action size D (NP = 15·D).
    search_minutes: minutes of one-core MuJoCo C per search.
    estimated_env_steps_per_search: those minutes in env steps at the one-core rates measured here (an
      estimate: the paper's machine and episode lengths are not ours).
    gym_env: the paper's Gym environment.
    ours_beside_gym: how our robot differs from that environment (the reproduction's report says it).
    rollouts, horizon: M and T.
  """

  population: int
  actuators: int
  search_minutes: int
  estimated_env_steps_per_search: int
  gym_env: str
  ours_beside_gym: str
  rollouts: int = PAPER_ROLLOUTS
  horizon: int = PAPER_HORIZON


@dataclasses.dataclass(frozen=True)
class ExperimentBudget:
  """How long the experiment units search, at one preset (:mod:`mjx_attack.reproduce.scale` says why the
  reproduction's fit).

  Attributes:
    sweep_generations: DE generations of each ε lane of the sweep, at most.
    compare_generations: each compared method's budget, in the env steps of this many DE generations
      (None: no comparison).
    horizon: T, where the preset's does not fit the robot (None: the preset's).
  """

  sweep_generations: int
  compare_generations: int | None
  horizon: int | None = None


@dataclasses.dataclass(frozen=True)
class HardenSteps:
  """PPO env steps of a hardening run on a GPU: randomized gains from the shipped policy, randomized gains
  from scratch, and one adversarial round."""

  from_shipped: int
  from_scratch: int
  per_round: int


@dataclasses.dataclass(frozen=True)
class Robot:
  """One built-in robot.

  Attributes:
    name: the env name (:func:`mjx_attack.envs.make_env`).
    victim: its shipped victim's name (:func:`mjx_attack.policies.load_policy` reads it as '<name>/seed0').
    training: how its victims are trained (None: not trained here).
    paper: what the paper ran on it (None: the paper did not run it).
    mujoco_c_reference: whether :mod:`mjx_attack.reference` steps it in MuJoCo C.
    reproduction: preset name -> the reproduction's budget there (empty: not reproduced).
    harden: the hardening's PPO steps on a GPU (None: not hardened; hardening is checked in MuJoCo C).
  """

  name: str
  victim: str
  training: TrainingDefaults | None = None
  paper: PaperFacts | None = None
  mujoco_c_reference: bool = False
  reproduction: dict[str, ExperimentBudget] = dataclasses.field(default_factory=dict)
  harden: HardenSteps | None = None


# Training uses the paper's reward without the contact term: it costs one extra
# rne_postconstraint per physics step and is tiny for both robots (each force
# component is clipped: at most 0.04 per step for Ant, 0.004 for Humanoid).
TRAIN_REWARD_OVERRIDES = {"contact_cost_weight": 0.0}

_PAPER_TARGETS = "the paper robots' victim targets: reach T in >= 95 % of fresh episodes, a speed floor"
# The Brax robots' reference: CleanRL's PPO on Gymnasium MuJoCo v4 (ppo_continuous_action.py, 1M steps, mean of
# 3 seeds; github.com/vwxyzjn/cleanrl docs/benchmark/ppo_continuous_action.md). Its speed is the one a
# 1000-step episode needs to score that return: (return - 1000 x healthy bonus) / 1000, the control cost
# (at most 0.003 a step for Hopper and Walker2d, 0.6 for HalfCheetah) left out.
_CLEANRL = ("CleanRL ppo_continuous_action {env}: mean return {value} (github.com/vwxyzjn/cleanrl "
            "docs/benchmark/ppo_continuous_action.md)")
_CPU_SOURCE = "CleanRL ppo_continuous_action's update sizes on Brax PPO (see _cpu_ppo)"


def _cpu_ppo(num_timesteps: int) -> PPOConfig:
  """Brax PPO for a CPU, after CleanRL's ppo_continuous_action: few env steps, many updates. 2048 transitions an
  update (64 envs × 32 steps), 10 epochs of 8 minibatches of 256, γ = 0.995 (minibatches of 64, CleanRL's,
  let Hopper's critic diverge at learning rate 3e-4)."""
  return PPOConfig(num_timesteps=num_timesteps, num_envs=64, batch_size=8, unroll_length=32, num_minibatches=8,
                   num_updates_per_batch=10, reward_scaling=0.1, entropy_cost=1e-3, discounting=0.995, num_evals=11)


def _brax_robot(name: str, ppo: PPOConfig, bar: QualityBar, source: str) -> Robot:
  """One of Brax's planar robots: trained in its MJCF's own physics, stepped in MuJoCo C by the reference."""
  return Robot(name, victim=name, training=TrainingDefaults(ppo=ppo, physics=NATIVE_PHYSICS, bar=bar, source=source),
               mujoco_c_reference=True)


ROBOTS: dict[str, Robot] = {robot.name: robot for robot in (
    Robot("ant", victim="ant",
          training=TrainingDefaults(
              ppo=PPOConfig(num_timesteps=50_000_000, num_envs=4096, batch_size=2048, unroll_length=5,
                            num_minibatches=32, num_updates_per_batch=4, reward_scaling=10.0, entropy_cost=1e-2),
              physics=DEFAULT_PHYSICS, train_reward_overrides=TRAIN_REWARD_OVERRIDES,
              bar=QualityBar(reach_horizon=0.95, speed=1.5, reference=_PAPER_TARGETS),
              source="Brax's MJX Ant settings (brax notebooks/training.ipynb)"),
          paper=PaperFacts(population=120, actuators=8, search_minutes=1250,
                           estimated_env_steps_per_search=750_000_000, gym_env="Ant-v2",
                           ours_beside_gym="Brax's observation (27 entries, without the contact forces; Gym's "
                                           "has 111)"),
          mujoco_c_reference=True,
          reproduction={"paper": ExperimentBudget(5, 5), "cpu": ExperimentBudget(3, 2)},
          # Brax's Ant recipe ran 50M steps in 186 s on an H100 (policies/candidates/ant-seed0-v1-brax/metadata.json)
          harden=HardenSteps(from_shipped=30_000_000, from_scratch=50_000_000, per_round=10_000_000)),
    Robot("humanoid", victim="humanoid",
          training=TrainingDefaults(
              ppo=PPOConfig(num_timesteps=30_000_000, num_envs=2048, batch_size=1024, unroll_length=10,
                            num_minibatches=32, num_updates_per_batch=8, reward_scaling=0.1, entropy_cost=1e-3,
                            num_evals=4),  # 30M steps (Brax's recipe: 50M)
              physics=DEFAULT_PHYSICS, train_reward_overrides=TRAIN_REWARD_OVERRIDES,
              bar=QualityBar(reach_horizon=0.95, speed=1.0, reference=_PAPER_TARGETS),
              source="Brax's MJX Humanoid settings (brax notebooks/training.ipynb), 30M steps"),
          paper=PaperFacts(population=255, actuators=17, search_minutes=2250,
                           estimated_env_steps_per_search=1_200_000_000, gym_env="Humanoid-v2",
                           ours_beside_gym="Brax's observation (244 entries; Gym's has 376) and the paper's "
                                           "forward weight 3 (Gym's source has 1.25)"),
          mujoco_c_reference=True,
          reproduction={"paper": ExperimentBudget(3, 3), "cpu": ExperimentBudget(2, 2, horizon=10)},
          harden=HardenSteps(from_shipped=10_000_000, from_scratch=30_000_000, per_round=5_000_000)),
    _brax_robot(
        # CleanRL's ratio clip and gradient clip too: Brax's defaults let its updates undo its gait
        # (benchmarks/results/victims/hopper-seed0)
        "hopper", dataclasses.replace(_cpu_ppo(4_000_000), clipping_epsilon=0.2, max_grad_norm=0.5),
        QualityBar(reach_horizon=0.95, speed=1.38, mean_return=2382.86,
                   reference=_CLEANRL.format(env="Hopper-v4", value="2382.86 +- 271.74")),
        _CPU_SOURCE + ", with its clip coefficient 0.2 and gradient norm 0.5"),
    _brax_robot(
        "walker2d", _cpu_ppo(4_000_000),
        QualityBar(reach_horizon=0.95, speed=1.29, mean_return=2287.95,
                   reference=_CLEANRL.format(env="Walker2d-v4", value="2287.95 +- 571.78")),
        _CPU_SOURCE),
    _brax_robot(
        # it has no termination: every episode reaches T, so only return and speed are compared
        "halfcheetah", _cpu_ppo(4_000_000),
        QualityBar(reach_horizon=None, speed=1.44, mean_return=1442.64,
                   reference=_CLEANRL.format(env="HalfCheetah-v4", value="1442.64 +- 46.03")),
        _CPU_SOURCE),
)}


def robot(name: str) -> Robot:
  """The record of built-in robot ``name``; ValueError naming the robots that have one."""
  if name not in ROBOTS:
    raise ValueError(f"no record of robot {name!r}; there is one for {', '.join(ROBOTS)}")
  return ROBOTS[name]


def robot_names(having: str) -> tuple[str, ...]:
  """The robots whose record has field ``having`` set: 'training', 'paper', 'mujoco_c_reference',
  'reproduction' or 'harden'."""
  if having not in {field.name for field in dataclasses.fields(Robot)} - {"name", "victim"}:
    raise ValueError(f"Robot has no optional field {having!r}")
  return tuple(name for name, record in ROBOTS.items() if getattr(record, having))


def paper_population(env_name: str) -> int:
  """The paper's DE population for a robot: its own NP where the paper ran it, else 15 per actuator."""
  record = ROBOTS.get(env_name)
  if record is not None and record.paper is not None:
    return record.paper.population
  return PAPER_POPULATION_PER_ACTUATOR * make_env(env_name, impl="jax").action_size


def shipped_policy(env_name: str) -> str:
  """The name of a robot's default victim: its record's (:func:`mjx_attack.policies.load_policy` reads it as
  '<env>/seed0', and refuses, naming the shipped policies, when there is none; a robot without a record: its
  own name); for a Gymnasium env its shipped SB3 policy
  (:func:`mjx_attack.external_policies.shipped_gymnasium_policy`)."""
  if env_name.startswith(GYMNASIUM_PREFIX):
    return shipped_gymnasium_policy(env_name)
  return ROBOTS[env_name].victim if env_name in ROBOTS else env_name
