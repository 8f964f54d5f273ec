"""The biped Humanoid on MJX with the paper's reward (its Eq. 13)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from brax.envs import humanoid as brax_humanoid
from brax.envs.base import State

from mjx_attack.envs import base
from mjx_attack.physics import DEFAULT_PHYSICS, PhysicsSetting

# Paper Eq. 13: R = 3·v_fwd − 0.1‖a‖² − 0.5·10⁻⁶‖f‖² + 5.  Gym's Humanoid-v2 source
# uses a forward weight of 1.25, not 3; we follow the paper (the spec we reproduce)
# and keep the weight a config value: ``make(forward_weight=1.25)`` gives Gym's.
# Gym clips contact forces to (−inf, 10] (we use −1e9 for −inf) and keeps z in [1, 2].
HUMANOID_REWARD = base.RewardConfig(
    forward_weight=3.0,
    ctrl_cost_weight=0.1,
    contact_cost_weight=0.5e-6,
    contact_force_range=(-1e9, 10.0),
    healthy_reward=5.0,
    healthy_z_range=(1.0, 2.0),
    reset_noise_scale=1e-2,
)


class Humanoid(base.PhysicsMixin, base.AbstractObservationSize, brax_humanoid.Humanoid):
  """Brax's Humanoid (same MJCF, observation and reset) on the MJX backend.

  The policy's action in [−1, 1] is mapped linearly onto each actuator's
  symmetric ctrlrange ([−0.4, 0.4]) as in Brax; that map commutes with the
  multiplicative perturbation, so perturbing the action perturbs the torque
  signal by the same factor. The control cost is taken on the mapped signal,
  as Gym does.
  """

  def __init__(self, reward: base.RewardConfig = HUMANOID_REWARD, physics: str | PhysicsSetting = DEFAULT_PHYSICS,
               **kwargs):
    super().__init__(
        forward_reward_weight=reward.forward_weight,
        ctrl_cost_weight=reward.ctrl_cost_weight,
        healthy_reward=reward.healthy_reward,
        healthy_z_range=reward.healthy_z_range,
        reset_noise_scale=reward.reset_noise_scale,
        backend="mjx",
        **kwargs,
    )
    self.reward_config = reward
    self._set_physics(physics)

  def step(self, state: State, action: jax.Array) -> State:
    """Steps the physics ``n_frames`` times under policy action ``action`` [17]."""
    low = self.sys.actuator.ctrl_range[:, 0]
    high = self.sys.actuator.ctrl_range[:, 1]
    ctrl = (action + 1) * (high - low) * 0.5 + low
    data0 = state.pipeline_state
    data = self.pipeline_step(data0, ctrl)
    com_before = self._com(data0)[0]
    com_after = self._com(data)[0]
    velocity = (com_after - com_before) / self.dt
    contact = base.contact_cost(self.sys, data, self.reward_config)
    reward, terms = base.step_reward(velocity[0], ctrl, contact, self.reward_config)
    is_healthy = base.healthy(data.x.pos[0, 2], self.reward_config)
    state.metrics.update(
        forward_reward=terms["reward_forward"],
        reward_linvel=terms["reward_forward"],
        reward_quadctrl=terms["reward_ctrl"],
        reward_alive=terms["reward_survive"],
        x_position=com_after[0],
        y_position=com_after[1],
        distance_from_origin=jnp.linalg.norm(com_after),
        x_velocity=velocity[0],
        y_velocity=velocity[1],
    )
    return state.replace(
        pipeline_state=data, obs=self._get_obs(data, ctrl), reward=reward, done=1.0 - is_healthy
    )


def make(physics: str | PhysicsSetting = DEFAULT_PHYSICS, **reward_overrides) -> Humanoid:
  """Humanoid with the paper's reward (any field overridden by keyword) in a named physics setting."""
  return Humanoid(dataclasses.replace(HUMANOID_REWARD, **reward_overrides), physics=physics)
