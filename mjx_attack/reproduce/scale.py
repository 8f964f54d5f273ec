"""Sizes of the reproduction and what they cost: the paper's NP, M and T with budgets a GPU can give.

The paper ran each search on one core for 1250 min (Ant) or 2250 min
(Humanoid): about 750 M and 1.2 B env steps at the one-core MuJoCo C rates
measured here. Eight searches per robot (DE at five ε, then random search, DE
and FD at ε = 0.5), one policy, one search seed. At the committed rates of the
victims' own physics (MuJoCo Warp on an H200, ``benchmarks/results``) that
budget costs 26 GPU-min (Ant) and 49 GPU-min (Humanoid) per policy seed ×
search seed: 11 GPU-hours for 3 × 3 seeds of both robots, and 3.8 for the
claims F1–F3 alone. The paper's budget does not fit a few GPU-hours.

What fits instead ('paper' scale): NP, M = 100 and T = 1000 as the paper, with
budgets in DE generations (2·NP candidates × M × T env steps each) chosen so
that the claims F1–F3 (policy seed 0, three search seeds, both robots) take
the first ~40 GPU-minutes at the best measured rates. That limit binds; the
whole reproduction (3 policy × 3 search seeds, the attribution and the
transfer) then takes about two of its three GPU-hours. Every search gets the
same budget, as in the paper (each robot's record holds it,
:attr:`mjx_attack.robots.Robot.reproduction`; the sizes are :data:`mjx_attack.presets.PRESETS`'):

* the ε sweep: 5 DE generations in each of the five ε lanes (Ant), 3
  (Humanoid). Its stall rule (every lane's best within 1 % of |unattacked
  return| over three generations) can end an Ant sweep at its fourth
  generation at the earliest, and never a Humanoid one;
* the method comparison: the env steps of as many DE generations per method;
* 1000 fresh rollouts per δ in the re-score, the attribution and the transfer
  (a few GPU-seconds each).

One more generation of either robot's sweep or comparison would push F1–F3
past 40 minutes. The searches are therefore 16 % (Ant) and 13 % (Humanoid)
of the paper's per search, up from 3–9 % at the JAX rates: a vulnerability
found (F2) holds a fortiori, while robustness (F3) and "DE is strongest" (F1)
rest on searches a sixth to an eighth of the paper's (the report's sizes
table shows both).

A unit jits its own evaluator, so its overhead is the measured compile plus
the measured first call's excess over a steady one (Warp builds or loads its
kernels and captures its CUDA graphs there). The Humanoid's was measured with
Warp's kernel cache cold (26 s of its 31 s): a process on a cold cache pays
that once, later units and warm processes under 2 s. Its minutes are
therefore an upper bound, by up to 6 minutes in F1–F3 and 20 in all (a
fourth Humanoid generation would fit F1–F3 if only the compile counted).

The budget per unit and per tier beside the paper's, at the committed rates or at a queue's own newest
measurements: ``make gpu-status`` (``python -m benchmarks.gpu_session --status``) prints it
(:func:`mjx_attack.reproduce.plan.budget_lines`).
"""

from __future__ import annotations

from mjx_attack.experiments.sizes import COMPARE_METHODS, EPSILONS, RobotScale
from mjx_attack.presets import PRESETS, reproduction_scale
from mjx_attack.robots import robot, robot_names

CLAIMS_MINUTES = 40.0  # F1–F3 of both robots, at the best measured rates
TOTAL_MINUTES = 180.0  # the whole reproduction
REPRODUCED_ROBOTS = robot_names("reproduction")  # the paper's robots


def _paper_budget(env_name: str) -> dict:
  """The paper's sizes and budget for one robot (its record's), and the searches it ran per policy."""
  paper = robot(env_name).paper
  return {"population": paper.population, "rollouts": paper.rollouts, "horizon": paper.horizon,
          "search_minutes": paper.search_minutes, "actuators": paper.actuators,
          "searches": len(EPSILONS) + len(COMPARE_METHODS),
          "estimated_env_steps_per_search": paper.estimated_env_steps_per_search}


# Views of the robots' records and the presets (mjx_attack.robots, mjx_attack.presets), by robot.
PAPER: dict[str, dict] = {name: _paper_budget(name) for name in REPRODUCED_ROBOTS}
SCALES: dict[str, dict[str, RobotScale]] = {
    preset: {name: reproduction_scale(preset, name) for name in REPRODUCED_ROBOTS} for preset in PRESETS}


def unit_env_steps(scale: RobotScale, kind: str, actuators: int) -> int:
  """Env steps one unit of ``kind`` simulates at ``scale`` (an upper bound: a sweep may stall earlier).

  Args:
    kind: 'sweep', 'compare', 'rescore', 'attribution' or 'transfer' (see :mod:`mjx_attack.reproduce.plan`).
    actuators: the robot's action size D (the attribution scores 2 + 3·D candidates).
  """
  episode = scale.rollouts * scale.horizon
  if kind == "sweep":  # every ε lane's generations, and the unattacked in-search baseline
    return len(EPSILONS) * scale.generation_env_steps * scale.sweep_max_generations + episode
  if kind == "compare":
    return scale.compare_env_steps
  if kind == "rescore":  # δ = 0, every sweep lane's and every method's final δ, per search seed
    return (1 + (len(EPSILONS) + len(COMPARE_METHODS)) * len(scale.search_seeds)) * scale.rescore_rollouts * scale.horizon
  if kind == "attribution":  # δ = 0, the best δ, each actuator alone at ±ε and left out
    return (2 + 3 * actuators) * scale.attribution_rollouts * scale.horizon
  if kind == "transfer":  # δ = 0 and the other policy seeds' best δ
    return len(scale.policy_seeds) * scale.rescore_rollouts * scale.horizon
  raise ValueError(f"unknown unit kind {kind!r}; choose sweep, compare, rescore, attribution or transfer")
