"""The victim for a benchmark: the shipped policy, or an untrained network of the same shape.

Timing does not depend on the weights, only on the network's shape, so a robot
whose policy is not shipped yet is timed with Brax PPO's default policy network.
"""

from __future__ import annotations

import jax

from mjx_attack.envs import make_env
from mjx_attack.policies import init_random_policy, load_policy


def victim(env_name: str):
  """(env, policy, description) for ``env_name``."""
  env = make_env(env_name)
  try:
    return env, load_policy(env_name, env).policy, f"shipped policies/{env_name}"
  except (FileNotFoundError, ValueError):
    policy = init_random_policy(jax.random.PRNGKey(0), env, hidden_layer_sizes=(32, 32, 32, 32))
    return env, policy, "untrained Brax PPO policy network (4x32), shipped policy not available"
