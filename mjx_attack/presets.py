"""The cpu and paper presets of every workflow, in one table.

    from mjx_attack.presets import PRESETS, audit_scale, reproduction_scale
    PRESETS["cpu"].attack                  # one attack job's sizes (python -m mjx_attack.run, attack_spec)
    audit_scale("paper", "hopper")         # the audit's RobotScale for a robot
    reproduction_scale("paper", "ant")     # the reproduction's, from the Ant's record's budget

A preset is the sizes a workflow starts from: ``cpu`` (minutes on a 2-core CPU: every step of a workflow,
at toy sizes) and ``paper`` (the paper's NP, M and T, :mod:`mjx_attack.robots`, and 1000 fresh rollouts per
δ), and ``auto`` picks one by the JAX backend. Each :class:`Preset` holds every workflow's part: the attack
job's, the audit's and the reproduction's experiment units, the hardening's. Where a size depends on the
robot it comes from the robot's record: the paper's NP, the reproduction's budgets
(:attr:`~mjx_attack.robots.Robot.reproduction`), the hardening's PPO steps.
"""

from __future__ import annotations

import dataclasses

from mjx_attack.experiments.sizes import RobotScale
from mjx_attack.robots import (PAPER_HORIZON, PAPER_ROLLOUTS, ROBOTS, ExperimentBudget, PPOConfig, paper_population,
                               robot)

AUTO = "auto"
FRESH_ROLLOUTS = 1000  # fresh rollouts per δ in the paper preset's re-scores


@dataclasses.dataclass(frozen=True)
class AttackSizes:
  """One DE attack's sizes and its re-score's: the attack job's (:func:`mjx_attack.spec.attack_spec`) and the
  hardening's attacks' (:func:`mjx_attack.harden.attacks.attack_sweep`).

  Attributes:
    population: DE's NP (None: the robot's paper NP, :func:`mjx_attack.robots.paper_population`).
    rollouts, horizon: M and T.
    generations: the budget.
    chunk: generations per jitted call.
    rescore_rollouts: fresh rollouts per δ in the re-score.
  """

  population: int | None
  rollouts: int
  horizon: int
  generations: int
  chunk: int
  rescore_rollouts: int

  def __post_init__(self):
    for name in ("rollouts", "horizon", "generations", "chunk", "rescore_rollouts"):
      value = getattr(self, name)
      if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"AttackSizes.{name} must be an integer >= 1, got {value!r}")
    if self.population is not None and (isinstance(self.population, bool) or not isinstance(self.population, int)
                                        or self.population < 3):
      raise ValueError(f"AttackSizes.population (DE's NP) must be an integer >= 3 or None, got {self.population!r}")

  def for_robot(self, env_name: str) -> AttackSizes:
    """These sizes with the population resolved for robot ``env_name``."""
    if self.population is not None:
      return self
    return dataclasses.replace(self, population=paper_population(env_name))


@dataclasses.dataclass(frozen=True)
class UnitSizes:
  """The experiment units' sizes (:class:`~mjx_attack.experiments.sizes.RobotScale`) but the robot's and the
  search budget.

  Attributes:
    population: DE's NP (None: the robot's paper NP).
    rollouts, horizon, stall_window, stall_tolerance, rescore_rollouts, attribution_rollouts,
      policy_seeds, search_seeds, chunk_generations: as :class:`RobotScale`.
  """

  population: int | None
  rollouts: int
  horizon: int
  stall_window: int
  rescore_rollouts: int
  attribution_rollouts: int
  policy_seeds: tuple[int, ...]
  search_seeds: tuple[int, ...]
  stall_tolerance: float = 0.01
  chunk_generations: int = 1

  def scale(self, env_name: str, budget: ExperimentBudget) -> RobotScale:
    """The :class:`RobotScale` of robot ``env_name`` at these sizes and ``budget`` (its horizon, if any,
    replacing these sizes')."""
    population = self.population if self.population is not None else paper_population(env_name)
    horizon = budget.horizon or self.horizon
    compare = (1 if budget.compare_generations is None  # no comparison: the least budget RobotScale takes
               else budget.compare_generations * 2 * population * self.rollouts * horizon)
    return RobotScale(population=population, rollouts=self.rollouts, horizon=horizon,
                      sweep_max_generations=budget.sweep_generations, stall_window=self.stall_window,
                      stall_tolerance=self.stall_tolerance, compare_env_steps=compare,
                      rescore_rollouts=self.rescore_rollouts, attribution_rollouts=self.attribution_rollouts,
                      policy_seeds=self.policy_seeds, search_seeds=self.search_seeds,
                      chunk_generations=self.chunk_generations)


@dataclasses.dataclass(frozen=True)
class HardenSizes:
  """A hardening run's sizes.

  Attributes:
    evaluation: the fresh attack on every policy, and its re-score.
    mujoco_episodes, mujoco_horizon, mujoco_workers: the MuJoCo C scoring in converged physics.
    round_attack: the attack of each adversarial round.
    rounds: at most this many adversarial rounds.
    ppo: every PPO run's settings (None: the robot's recipe for its record's
      :class:`~mjx_attack.robots.HardenSteps`).
    scoring: the checkpoint scoring's sizes, :class:`~mjx_attack.train.ScoringConfig`'s fields (None: its
      defaults).
  """

  evaluation: AttackSizes
  mujoco_episodes: int
  mujoco_horizon: int
  mujoco_workers: int
  round_attack: AttackSizes
  rounds: int
  ppo: PPOConfig | None = None
  scoring: dict | None = None


@dataclasses.dataclass(frozen=True)
class Preset:
  """Every workflow's sizes at one preset.

  Attributes:
    attack: one attack job (:func:`mjx_attack.spec.attack_spec`, ``python -m mjx_attack.run``).
    audit, audit_budget: the audit's units (one policy, one search seed) and how long they search.
    reproduction: the reproduction's units; each robot's budget is its record's (:func:`reproduction_scale`).
    harden: the hardening run.
  """

  attack: AttackSizes
  audit: UnitSizes
  audit_budget: ExperimentBudget
  reproduction: UnitSizes
  harden: HardenSizes


_PAPER_ATTACK = AttackSizes(population=None, rollouts=PAPER_ROLLOUTS, horizon=PAPER_HORIZON, generations=30,
                            chunk=5, rescore_rollouts=FRESH_ROLLOUTS)
_PAPER_UNITS = UnitSizes(population=None, rollouts=PAPER_ROLLOUTS, horizon=PAPER_HORIZON, stall_window=3,
                         rescore_rollouts=FRESH_ROLLOUTS, attribution_rollouts=FRESH_ROLLOUTS, policy_seeds=(0,),
                         search_seeds=(0,))
_CPU_ATTACK = AttackSizes(population=4, rollouts=2, horizon=20, generations=2, chunk=1, rescore_rollouts=4)

PRESETS: dict[str, Preset] = {
    "cpu": Preset(
        # a clear drop of the shipped Ant's fresh return in minutes, compilation included
        attack=AttackSizes(population=8, rollouts=8, horizon=300, generations=8, chunk=1, rescore_rollouts=64),
        # T = 300 as the attack's: long enough that falling (not only slowing down) is what lowers the return most
        audit=UnitSizes(population=6, rollouts=4, horizon=300, stall_window=2, rescore_rollouts=32,
                        attribution_rollouts=8, policy_seeds=(0,), search_seeds=(0,)),
        audit_budget=ExperimentBudget(sweep_generations=6, compare_generations=None),
        # a smoke test of the whole pipeline: two policy seeds (the transfer needs two), two search seeds
        reproduction=UnitSizes(population=6, rollouts=2, horizon=20, stall_window=2, rescore_rollouts=8,
                               attribution_rollouts=4, policy_seeds=(0, 1), search_seeds=(0, 1)),
        harden=HardenSizes(
            evaluation=_CPU_ATTACK, mujoco_episodes=2, mujoco_horizon=_CPU_ATTACK.horizon, mujoco_workers=1,
            round_attack=dataclasses.replace(_CPU_ATTACK, horizon=5, rescore_rollouts=2), rounds=2,
            ppo=PPOConfig(num_timesteps=400, num_envs=8, batch_size=8, unroll_length=5, num_minibatches=2,
                          num_updates_per_batch=1, reward_scaling=10.0, entropy_cost=1e-2, episode_length=50,
                          num_evals=3),
            scoring={"rollouts_per_batch": 4, "selection_batches": 1, "fresh_batches": 2, "horizon": 20})),
    "paper": Preset(
        attack=_PAPER_ATTACK,
        audit=_PAPER_UNITS,
        audit_budget=ROBOTS["ant"].reproduction["paper"],  # the Ant reproduction's, on any robot (at its NP)
        # 3 policy seeds × 3 search seeds; each robot's budget fits a GPU (its record, reproduce/scale.py)
        reproduction=dataclasses.replace(_PAPER_UNITS, policy_seeds=(0, 1, 2), search_seeds=(0, 1, 2)),
        # the fresh attack at the paper's sizes; in the loop, DE at the paper's NP and T on M = 16 for 12
        # generations, each piece of a GPU call (mjx_attack.harden.pacing)
        harden=HardenSizes(
            evaluation=dataclasses.replace(_PAPER_ATTACK, chunk=1), mujoco_episodes=100,
            mujoco_horizon=PAPER_HORIZON, mujoco_workers=8,
            round_attack=dataclasses.replace(_PAPER_ATTACK, rollouts=16, generations=12, chunk=4,
                                             rescore_rollouts=250), rounds=4)),
}
PRESET_NAMES = (AUTO, *PRESETS)


def resolve_preset(name: str) -> str:
  """A preset's name, 'auto' resolved by the JAX backend ('cpu' on a CPU, else 'paper')."""
  if name == AUTO:
    import jax

    return "cpu" if jax.default_backend() == "cpu" else "paper"
  if name not in PRESETS:
    raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESET_NAMES)}")
  return name


def describe_presets() -> str:
  """One line per preset with its attack sizes (for a CLI's help)."""
  papers = ", ".join(f"{name.capitalize()} {record.paper.population}" for name, record in ROBOTS.items()
                     if record.paper is not None)
  lines = []
  for name, preset in PRESETS.items():
    sizes = preset.attack
    population = (f"the paper's NP ({papers}, else 15 per actuator)" if sizes.population is None
                  else f"NP {sizes.population}")
    lines.append(f"{name}: {population}, M {sizes.rollouts}, T {sizes.horizon}, {sizes.generations} generations, "
                 f"{sizes.rescore_rollouts} fresh rollouts")
  return "; ".join(lines) + f"; {AUTO}: cpu on a CPU backend, else paper"


def audit_scale(preset: str, env_name: str, search_seed: int = 0) -> RobotScale:
  """The audit's sizes for robot ``env_name`` at ``preset`` ('cpu' or 'paper'), its search seed ``search_seed``."""
  if preset not in PRESETS:
    raise ValueError(f"unknown audit scale {preset!r}; choose one of {', '.join(PRESETS)}")
  sizes = PRESETS[preset]
  return dataclasses.replace(sizes.audit, search_seeds=(search_seed,)).scale(env_name, sizes.audit_budget)


def reproduction_scale(preset: str, env_name: str) -> RobotScale:
  """The reproduction's sizes for robot ``env_name`` at ``preset``: the preset's, with the budget (and the
  horizon, where it gives one) of the robot's record."""
  budget = robot(env_name).reproduction.get(preset)
  if budget is None:
    raise ValueError(f"robot {env_name!r} has no reproduction budget at preset {preset!r}")
  return PRESETS[preset].reproduction.scale(env_name, budget)


def harden_sizes(preset: str, env_name: str) -> HardenSizes:
  """The hardening's sizes for robot ``env_name`` at ``preset``, every population resolved."""
  if preset not in PRESETS:
    raise ValueError(f"unknown scale {preset!r}; choose one of {', '.join(PRESETS)}")
  sizes = PRESETS[preset].harden
  return dataclasses.replace(sizes, evaluation=sizes.evaluation.for_robot(env_name),
                             round_attack=sizes.round_attack.for_robot(env_name))
