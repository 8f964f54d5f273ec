"""The quadruped Ant on MJX with the paper's reward (its Eq. 12)."""

from __future__ import annotations

import dataclasses

import jax
from brax.envs import ant as brax_ant
from brax.envs.base import State

from mjx_attack.envs import base
from mjx_attack.physics import DEFAULT_PHYSICS, PhysicsSetting

# Paper Eq. 12: R = v_fwd − 0.5‖a‖² − 0.5·10⁻³‖f‖² + 1; Gym Ant-v2 agrees on every
# weight, clips each contact-force component to [−1, 1] and keeps z in [0.2, 1.0].
ANT_REWARD = base.RewardConfig(
    forward_weight=1.0,
    ctrl_cost_weight=0.5,
    contact_cost_weight=0.5e-3,
    contact_force_range=(-1.0, 1.0),
    healthy_reward=1.0,
    healthy_z_range=(0.2, 1.0),
    reset_noise_scale=0.1,
)


class Ant(base.PhysicsMixin, base.AbstractObservationSize, brax_ant.Ant):
  """Brax's Ant (same MJCF, observation and reset) on the MJX backend.

  Differences from ``brax.envs.ant.Ant``: the reward weights come from a
  :class:`~mjx_attack.envs.base.RewardConfig` and the contact cost is computed
  from MJX's external contact forces instead of being left at zero.
  """

  def __init__(self, reward: base.RewardConfig = ANT_REWARD, physics: str | PhysicsSetting = DEFAULT_PHYSICS,
               **kwargs):
    super().__init__(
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
    """Steps the physics ``n_frames`` times under torque signal ``action`` [8]."""
    data0 = state.pipeline_state
    data = self.pipeline_step(data0, action)
    velocity = (data.x.pos[0, 0] - data0.x.pos[0, 0]) / self.dt
    contact = base.contact_cost(self.sys, data, self.reward_config)
    reward, terms = base.step_reward(velocity, action, contact, self.reward_config)
    is_healthy = base.healthy(data.x.pos[0, 2], self.reward_config)
    state.metrics.update(
        reward_forward=terms["reward_forward"],
        reward_survive=terms["reward_survive"],
        reward_ctrl=terms["reward_ctrl"],
        reward_contact=terms["reward_contact"],
        x_position=data.x.pos[0, 0],
        y_position=data.x.pos[0, 1],
        distance_from_origin=jax.numpy.linalg.norm(data.x.pos[0]),
        x_velocity=velocity,
        y_velocity=(data.x.pos[0, 1] - data0.x.pos[0, 1]) / self.dt,
        forward_reward=terms["reward_forward"],
    )
    return state.replace(
        pipeline_state=data, obs=self._get_obs(data), reward=reward, done=1.0 - is_healthy
    )


def make(physics: str | PhysicsSetting = DEFAULT_PHYSICS, **reward_overrides) -> Ant:
  """Ant with the paper's reward (any field overridden by keyword) in a named physics setting."""
  return Ant(dataclasses.replace(ANT_REWARD, **reward_overrides), physics=physics)
