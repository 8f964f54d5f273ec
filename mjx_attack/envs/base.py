"""Shared pieces of the paper's locomotion robots: reward weights and reward terms.

The paper scores R(s, a + δ⊙a) (its Eq. 5): every cost here is computed from the
torque signal the environment actually receives, so when the evaluator perturbs the
action before calling ``env.step`` the control cost is the cost of the *perturbed*
signal, as the threat model requires.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from mujoco import mjx

from mjx_attack.physics import PhysicsSetting, get_physics


@dataclasses.dataclass(frozen=True)
class RewardConfig:
  """Weights of the Gym-style locomotion reward (paper Eqs. 12 and 13).

  Attributes:
    forward_weight: weight of the forward (+x) velocity term, per m/s.
    ctrl_cost_weight: weight of the squared L2 norm of the torque signal.
    contact_cost_weight: weight of the squared external contact forces; the term
      is computed (one extra ``mjx.rne_postconstraint`` per step) only when > 0.
    contact_force_range: clip range of each external force component (Gym's).
    healthy_reward: per-step bonus while the torso height is in range.
    healthy_z_range: torso heights (m) outside which the episode terminates.
    reset_noise_scale: scale of the initial-state noise.
  """

  forward_weight: float
  ctrl_cost_weight: float
  contact_cost_weight: float
  contact_force_range: tuple[float, float]
  healthy_reward: float
  healthy_z_range: tuple[float, float]
  reset_noise_scale: float

  def __post_init__(self):
    for name in ("ctrl_cost_weight", "contact_cost_weight", "reset_noise_scale"):
      value = getattr(self, name)
      if not value >= 0:
        raise ValueError(f"RewardConfig.{name} must be >= 0, got {value}")
    low, high = self.healthy_z_range
    if not low < high:
      raise ValueError(f"RewardConfig.healthy_z_range must be (low, high) with low < high, got {self.healthy_z_range}")


class PhysicsMixin:
  """Mixin for Brax envs: replaces the solver options with a named physics setting.

  Call :meth:`_set_physics` after ``super().__init__`` (which builds ``self.sys``).
  """

  physics: PhysicsSetting

  def _set_physics(self, physics: str | PhysicsSetting) -> None:
    self.physics = get_physics(physics)
    self.sys = self.physics.apply_mjx(self.sys)


class AbstractObservationSize:
  """Mixin for Brax envs: ``observation_size`` from the reset's abstract shape.

  Brax's own property runs ``reset`` eagerly, op by op: about a minute of MJX on
  CPU for every policy load. ``jax.eval_shape`` traces it without running it.
  """

  @property
  def observation_size(self) -> int:
    return jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs.shape[-1]


def contact_cost(sys: mjx.Model, data: mjx.Data, config: RewardConfig) -> jax.Array:
  """Gym's contact cost: weight * sum(clip(cfrc_ext)^2) over all bodies but the world.

  Brax's own envs leave this at zero; MJX's ``rne_postconstraint`` gives the
  external (contact) forces on each body, as MuJoCo C's ``mj_rnePostConstraint``.
  """
  if config.contact_cost_weight == 0:
    return jnp.zeros(())
  data = mjx.rne_postconstraint(sys, data)
  cfrc_ext = getattr(data, "_impl", data).cfrc_ext  # mjx >= 3.4 keeps it in _impl
  low, high = config.contact_force_range
  forces = jnp.clip(cfrc_ext[1:], low, high)
  return config.contact_cost_weight * jnp.sum(jnp.square(forces))


def healthy(torso_z: jax.Array, config: RewardConfig) -> jax.Array:
  """1.0 while the torso height is inside ``healthy_z_range``, else 0.0."""
  low, high = config.healthy_z_range
  return jnp.where((torso_z >= low) & (torso_z <= high), 1.0, 0.0)


def step_reward(
    forward_velocity: jax.Array,
    ctrl: jax.Array,
    contact: jax.Array,
    config: RewardConfig,
) -> tuple[jax.Array, dict[str, jax.Array]]:
  """R = w_fwd·v_x − w_ctrl·‖ctrl‖² − contact + healthy bonus, and its terms."""
  forward = config.forward_weight * forward_velocity
  ctrl_cost = config.ctrl_cost_weight * jnp.sum(jnp.square(ctrl))
  reward = forward - ctrl_cost - contact + config.healthy_reward
  terms = {
      "reward_forward": forward,
      "reward_ctrl": -ctrl_cost,
      "reward_contact": -contact,
      "reward_survive": jnp.asarray(config.healthy_reward, dtype=forward.dtype),
      "x_velocity": forward_velocity,
  }
  return reward, terms
