"""The victim for a benchmark: the shipped policy, or an untrained network of the same shape.

Timing does not depend on the weights, only on the network's shape, so a robot
whose policy is not shipped yet is timed with Brax PPO's default policy network.
It does depend on the physics: by default a victim is stepped in the physics its
policy trained in (what ``python -m mjx_attack.run`` attacks it in), and every
benchmark records the setting in its JSON (``env.physics.to_json()``).
"""

from __future__ import annotations

import jax

from mjx_attack.envs import make_env
from mjx_attack.physics import DEFAULT_PHYSICS
from mjx_attack.policies import init_random_policy, load_policy, policy_physics


def victim_physics(env_name: str, physics: str | None = None) -> str:
  """``physics`` if given, else the shipped policy's training physics, else the default."""
  if physics is not None:
    return physics
  try:
    return policy_physics(env_name)
  except (FileNotFoundError, ValueError):  # no shipped policy (or no metadata) for this robot
    return DEFAULT_PHYSICS


def victim(env_name: str, physics: str | None = None):
  """(env, policy, description) for ``env_name``, in ``physics`` (default: :func:`victim_physics`)."""
  env = make_env(env_name, physics=victim_physics(env_name, physics))
  try:
    return env, load_policy(env_name, env).policy, f"shipped policies/{env_name}"
  except (FileNotFoundError, ValueError):
    policy = init_random_policy(jax.random.PRNGKey(0), env, hidden_layer_sizes=(32, 32, 32, 32))
    return env, policy, "untrained Brax PPO policy network (4x32), shipped policy not available"
