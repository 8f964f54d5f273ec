"""What a hardening run does and at what sizes: the 'paper' and 'cpu' presets as one frozen plan.

The paper preset's sizes are chosen so that every unit (a PPO run, an attack, a
piece of the fresh attack) fits one piece of ``--max-minutes`` (default 8) on a
GPU; see :mod:`mjx_attack.harden.pacing` for how pieces end and resume.
"""

from __future__ import annotations

import dataclasses

from mjx_attack import provenance
from mjx_attack.harden.adversarial import AdversarialConfig
from mjx_attack.harden.defenses import TrainingConfig
from mjx_attack.harden.robustness import RobustnessConfig, robustness_preset
from mjx_attack.perturb import validate_epsilon
from mjx_attack.presets import PRESETS, harden_sizes
from mjx_attack.robots import robot, robot_names
from mjx_attack.train import ScoringConfig

STARTS = ("shipped", "scratch")
DEFENSES = ("random", "adversarial")

# Seconds a unit is assumed to take before one has been timed (H100 guesses; harden/pacing.py's Pacer raises
# each to the longest unit of its kind timed in the run).
GPU_ESTIMATES_S = {"train": 330.0, "attack": 150.0, "sweep": 240.0, "rescore": 90.0, "mujoco": 120.0}


@dataclasses.dataclass(frozen=True)
class HardenPlan:
  """A whole hardening run.

  Attributes:
    env: the robot.
    epsilon: ε of both defenses (training) and of the in-loop attacks.
    start: 'shipped' (both defenses continue from ``policy``) or 'scratch'
      (randomized gains train a new network; adversarial rounds start from it).
    policy: the original policy (shipped name or folder): the reference of the evaluation.
    defenses: which of 'random' (randomized gains) and 'adversarial' to train.
    random_gains: defense 1's PPO run.
    adversarial: defense 2's rounds.
    robustness: the fresh evaluation.
    unit_estimates_s: kind -> seconds a unit is assumed to take (pacing).
    seed: PPO seed of defense 1 (defense 2's rounds: see AdversarialConfig.seed).
  """

  env: str
  epsilon: float
  start: str
  policy: str
  defenses: tuple[str, ...]
  random_gains: TrainingConfig
  adversarial: AdversarialConfig
  robustness: RobustnessConfig
  unit_estimates_s: dict
  seed: int = 0

  def __post_init__(self):
    validate_epsilon(self.epsilon)
    if self.start not in STARTS:
      raise ValueError(f"start must be one of {', '.join(STARTS)}, got {self.start!r}")
    if not self.defenses or any(d not in DEFENSES for d in self.defenses):
      raise ValueError(f"defenses must be one or more of {', '.join(DEFENSES)}, got {self.defenses!r}")
    if self.start == "scratch" and "random" not in self.defenses:
      raise ValueError("a run from scratch trains the randomized-gains policy first (adversarial rounds start "
                       "from it): keep 'random' in the defenses")

  def to_json(self) -> dict:
    return provenance.to_jsonable(dataclasses.asdict(self))


def make_plan(scale: str, env_name: str, epsilon: float, *, start: str = "shipped", policy: str | None = None,
              defenses: tuple[str, ...] = DEFENSES, max_rounds: int | None = None,
              eval_generations: int | None = None, eval_chunk_size: int | None = None, seed: int = 0) -> HardenPlan:
  """The plan of preset ``scale`` ('paper' or 'cpu', :data:`mjx_attack.presets.PRESETS`' ``harden``) for
  ``env_name`` at ``epsilon``.

  'paper' (a GPU's): Brax's PPO settings of the robot, continued for the PPO steps of its record
  (:class:`~mjx_attack.robots.HardenSteps`: 30M Ant steps under randomized gains, 50M from scratch),
  adversarial rounds of DE (NP as the paper, M = 16, T = 1000, 12 generations) then the record's PPO steps
  a round, at most 4 rounds, and the paper-sized fresh attack. 'cpu': toy sizes (PPO with 8 envs and a few
  hundred steps, DE NP 4, M 2, T 5) that run every step of the pipeline.
  ``max_rounds``, ``eval_generations`` (the fresh attack's budget) and ``eval_chunk_size`` (its
  rollouts stepped at once: device memory) override the preset's.
  """
  if scale not in PRESETS:
    raise ValueError(f"unknown scale {scale!r}; choose one of {', '.join(PRESETS)}")
  hardened = robot_names("harden")  # the paper robots: hardening is checked in MuJoCo C, which only they have
  if env_name not in hardened:
    raise ValueError(f"unknown env {env_name!r}; choose one of {', '.join(hardened)}")
  sizes = harden_sizes(scale, env_name)
  if sizes.ppo is None:  # the robot's recipe, for its record's steps
    steps, base = robot(env_name).harden, robot(env_name).training.ppo
    gains_ppo = (dataclasses.replace(base, num_timesteps=steps.from_shipped, num_evals=6) if start == "shipped"
                 else dataclasses.replace(base, num_timesteps=steps.from_scratch))
    round_ppo = dataclasses.replace(base, num_timesteps=steps.per_round, num_evals=3)
  else:
    gains_ppo = round_ppo = sizes.ppo
  scoring = ScoringConfig(**(sizes.scoring or {}))
  robustness = robustness_preset(scale, env_name)
  if eval_generations is not None:
    robustness = dataclasses.replace(robustness, attack=dataclasses.replace(robustness.attack,
                                                                            generations=eval_generations))
  if eval_chunk_size is not None:
    robustness = dataclasses.replace(robustness, rollout_chunk=eval_chunk_size)
  adversarial = AdversarialConfig(epsilon=epsilon, max_rounds=max_rounds or sizes.rounds,
                                  training=TrainingConfig(round_ppo, scoring),
                                  attack=sizes.round_attack, seed=seed)
  estimates = GPU_ESTIMATES_S if scale == "paper" else {}
  return HardenPlan(env=env_name, epsilon=epsilon, start=start, policy=policy or env_name, defenses=tuple(defenses),
                    random_gains=TrainingConfig(gains_ppo, scoring), adversarial=adversarial, robustness=robustness,
                    unit_estimates_s=dict(estimates), seed=seed)
