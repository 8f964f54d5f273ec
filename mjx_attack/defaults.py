"""Per-robot defaults in one place: the paper's population size and the shipped victim of each robot.

    from mjx_attack.defaults import paper_population, shipped_policy
    paper_population("ant")       # 120, the paper's NP
    paper_population("hopper")    # 45: the paper's 15 per actuator
"""

from __future__ import annotations

from pathlib import Path

PAPER_POPULATION_SIZE = {"ant": 120, "humanoid": 255}  # the paper's DE population (NP) for its two robots
PAPER_POPULATION_PER_ACTUATOR = 15  # the paper's NP = 120 for Ant's 8 actuators and 255 for Humanoid's 17


def paper_population(env_name: str) -> int:
  """The paper's DE population for a robot: its own NP for Ant and Humanoid, else 15 per actuator."""
  if env_name in PAPER_POPULATION_SIZE:
    return PAPER_POPULATION_SIZE[env_name]
  from mjx_attack.envs import make_env

  return PAPER_POPULATION_PER_ACTUATOR * make_env(env_name, impl="jax").action_size


def shipped_policy(env_name: str) -> str:
  """The name of a robot's default victim: the robot's own name, which :func:`mjx_attack.policies.load_policy`
  reads as its shipped '<env>/seed0' (and refuses, naming the shipped policies, when there is none); for a
  Gymnasium env its shipped SB3 policy (:func:`mjx_attack.external_policies.shipped_gymnasium_policy`)."""
  if env_name.startswith("gymnasium:"):
    from mjx_attack.external_policies import shipped_gymnasium_policy

    return shipped_gymnasium_policy(env_name)
  return env_name


def policy_argument(policy: str) -> str:
  """A policy as recorded and loaded: a shipped name as given, an existing folder as its absolute path
  (the result says where it came from whatever the working folder; orbax refuses relative paths)."""
  path = Path(policy).expanduser()
  return str(path.resolve()) if path.exists() else policy
