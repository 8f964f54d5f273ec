"""The README's Cart robot and its policy function, registered as this module is imported: what
``--policy cart_robot:policy`` gives the CLIs (subprocess tests put tests/ on PYTHONPATH)."""

import jax
import jax.numpy as jnp
from brax.envs.base import State

from mjx_attack import register_env
from mjx_attack.envs import env_names


class Cart:
  """Two motors push a cart; a "fall" once |v| > 0.3."""

  action_size, observation_size = 2, 2
  actuator_names = ("left", "right")

  def reset(self, key):
    zero = jnp.zeros(())
    obs = jnp.stack([jax.random.uniform(key, (), minval=-1.0, maxval=1.0), zero])
    return State(None, obs, zero, zero, {"x_velocity": zero})

  def step(self, state, action):
    x, v = state.obs
    v = v + 0.1 * (action[0] + 0.5 * action[1]) - 0.05 * x
    done = jnp.where(jnp.abs(v) > 0.3, 1.0, 0.0)
    return state.replace(obs=jnp.stack([x + 0.1 * v, v]), reward=1.0 - jnp.abs(v), done=done,
                         metrics={"x_velocity": v})


def policy(obs):
  return jnp.tanh(-3.0 * obs[::-1])


if "cart" not in env_names():
  register_env("cart", lambda physics: Cart())
