"""Shared pieces of the robots: reward weights and terms, physics settings, the paper robots' base.

The paper scores R(s, a + δ⊙a) (its Eq. 5): every cost here is computed from the
torque signal the environment actually receives, so when the evaluator perturbs the
action before calling ``env.step`` the control cost is the cost of the *perturbed*
signal, as the threat model requires.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
from brax.envs.base import State

from mjx_attack.envs.pipeline import Pipeline, PipelineMixin
from mjx_attack.physics import DEFAULT_PHYSICS, PHYSICS_NAMES, PhysicsSetting, get_physics, resolve_impl

# Not a setting of its own: keep the solver options the Brax env itself built (its MJCF's,
# or for Brax's Ant and Humanoid on MJX, Brax's Newton 1/4, which is 'brax').
NATIVE_PHYSICS = "native"
ENV_PHYSICS_NAMES: tuple[str, ...] = (*PHYSICS_NAMES, NATIVE_PHYSICS)


@dataclasses.dataclass(frozen=True)
class RewardConfig:
  """Weights of the Gym-style locomotion reward (paper Eqs. 12 and 13).

  Attributes:
    forward_weight: weight of the forward (+x) velocity term, per m/s.
    ctrl_cost_weight: weight of the squared L2 norm of the torque signal.
    contact_cost_weight: weight of the squared external contact forces; the term
      is computed (the external forces of each step's last physics step) only when > 0.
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


def native_physics(sys) -> PhysicsSetting:
  """The solver options ``sys`` (a Brax/MJX system) already has, as a setting named 'native'."""
  opt = sys.opt
  damping_off = int(opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
  tolerance = float(f"{float(opt.tolerance):.6g}")  # stored as float32: 1e-8 reads 9.99999994e-09
  return PhysicsSetting(NATIVE_PHYSICS, int(opt.iterations), int(opt.ls_iterations), tolerance,
                        euler_damping=not damping_off,
                        description="the solver options of the Brax env itself (its MJCF's), untouched")


def resolve_env_physics(physics: str | PhysicsSetting) -> str | PhysicsSetting:
  """``physics`` checked: a :class:`PhysicsSetting`, one of ``PHYSICS_NAMES``, or 'native'."""
  if isinstance(physics, PhysicsSetting) or physics == NATIVE_PHYSICS:
    return physics
  if physics not in PHYSICS_NAMES:
    raise ValueError(f"unknown physics setting {physics!r}; choose one of {', '.join(ENV_PHYSICS_NAMES)}")
  return get_physics(physics)


def with_overrides(config: RewardConfig, overrides: dict, env_name: str) -> RewardConfig:
  """``config`` with the fields in ``overrides`` replaced; ValueError naming the fields if one is unknown."""
  fields = [field.name for field in dataclasses.fields(RewardConfig)]
  unknown = sorted(set(overrides) - set(fields))
  if unknown:
    raise ValueError(f"env {env_name!r} takes only the reward overrides {', '.join(fields)}; got {', '.join(unknown)}")
  return dataclasses.replace(config, **overrides)


class PhysicsMixin(PipelineMixin):
  """Mixin for Brax envs on MJX: a named physics setting, stepped in either implementation.

  Call :meth:`_set_physics` after ``super().__init__`` (which builds ``self.sys``): it applies the
  setting's solver options ('native' keeps the options the env was built with, and records them) and
  builds the env's own MJX pipeline (:class:`~mjx_attack.envs.pipeline.Pipeline`) in ``impl``.
  """

  physics: PhysicsSetting

  def _set_physics(self, physics: str | PhysicsSetting, impl: str | None = None,
                   external_forces_needed: bool = False, mujoco_c_contact_frames: bool = False) -> None:
    physics = resolve_env_physics(physics)
    impl = resolve_impl(impl)
    if physics == NATIVE_PHYSICS:
      physics = native_physics(self.sys)
    else:
      physics = physics.for_model(self.sys.opt.disableflags)  # 'converged': the damping the env was built with
      self.sys = physics.apply_mjx(self.sys)
    self.physics = physics.with_impl(impl)
    self._build_pipeline(impl, external_forces_needed, mujoco_c_contact_frames)


class RewardTermsMixin:
  """Mixin for Brax envs: the reset state carries every term of :data:`REWARD_TERMS` (zero), so
  the metrics of reset and step have the same structure (a scan carry needs it)."""

  def reset(self, rng: jax.Array):
    state = super().reset(rng)
    zero = jnp.zeros_like(state.reward)
    state.metrics.update({name: zero for name in REWARD_TERMS if name not in state.metrics})
    return state


@functools.lru_cache(maxsize=64)
def _jitted(method: Callable) -> Callable:
  return jax.jit(method)


def traced_once(method: Callable) -> Callable:
  """An env's method (``env.step``, ``env.reset``), jitted: the same function for the same env.

  Called inside another trace (an evaluator's loop, ``jax.eval_shape``), a jitted function is traced
  once per input shape and then reused, so a search's loop, the re-score after it and
  ``observation_size`` trace an env's MJX physics once, not once each (under ``vmap`` only its batching
  is redone, per batch size). XLA inlines the call. Held by the env's identity (a bound method hashes
  and compares by its object, even for an unhashable env). The protocol asks only that ``reset`` and
  ``step`` be callable: one that cannot be hashed (nor jitted, since ``jax.jit`` hashes its function)
  is returned as is and traced at each call, as before this cache. As for any jitted method, the env's
  Python attributes are read at its first trace: change a robot by making a new env, not by editing one
  already evaluated.
  """
  try:
    hash(method)
  except TypeError:  # an unhashable callable object, not a method
    return method
  return _jitted(method)


class AbstractObservationSize:
  """Mixin for Brax envs: ``observation_size`` from the reset's abstract shape.

  Brax's own property runs ``reset`` eagerly, op by op: about a minute of MJX on
  CPU for every policy load. ``jax.eval_shape`` traces it without running it
  (2-3 s of tracing on a CPU), once per env: the trace is :func:`traced_once`'s,
  which a policy load, the policy check and the evaluator's reset all reuse.
  """

  @property
  def observation_size(self) -> int:
    return jax.eval_shape(traced_once(self.reset), jax.random.PRNGKey(0)).obs.shape[-1]


def contact_cost(pipeline: Pipeline, state, config: RewardConfig) -> jax.Array:
  """Gym's contact cost: weight * sum(clip(cfrc_ext)^2) over all bodies but the world.

  Brax's own envs leave this at zero; the external (contact) forces on each body are MuJoCo C's
  ``mj_rnePostConstraint``'s, from the env's pipeline (:meth:`Pipeline.external_forces`).
  """
  if config.contact_cost_weight == 0:
    return jnp.zeros(())
  low, high = config.contact_force_range
  forces = jnp.clip(pipeline.external_forces(state)[1:], low, high)
  return config.contact_cost_weight * jnp.sum(jnp.square(forces))


def healthy(torso_z: jax.Array, config: RewardConfig) -> jax.Array:
  """1.0 while the torso height is inside ``healthy_z_range``, else 0.0."""
  low, high = config.healthy_z_range
  return jnp.where((torso_z >= low) & (torso_z <= high), 1.0, 0.0)


# The terms every robot reports in ``state.metrics`` (summed per rollout by the evaluator):
# reward = forward + ctrl + contact + survive; ``reward_ctrl_applied`` is not part of the reward.
REWARD_TERMS = ("reward_forward", "reward_ctrl", "reward_contact", "reward_survive", "reward_ctrl_applied")


def step_reward(
    forward_velocity: jax.Array,
    ctrl: jax.Array,
    contact: jax.Array,
    config: RewardConfig,
    ctrl_range: jax.Array | None = None,
) -> tuple[jax.Array, dict[str, jax.Array]]:
  """R = w_fwd·v_x − w_ctrl·‖ctrl‖² − contact + healthy bonus, and its terms.

  The paper charges the control cost on the torque signal as commanded
  (``ctrl``, unclamped). ``reward_ctrl_applied`` is the same cost on the signal
  MuJoCo applies, clamped to ``ctrl_range`` [N_a, 2] (reported, not rewarded).
  """
  forward = config.forward_weight * forward_velocity
  ctrl_cost = config.ctrl_cost_weight * jnp.sum(jnp.square(ctrl))
  applied = ctrl if ctrl_range is None else jnp.clip(ctrl, ctrl_range[:, 0], ctrl_range[:, 1])
  reward = forward - ctrl_cost - contact + config.healthy_reward
  terms = {
      "reward_forward": forward,
      "reward_ctrl": -ctrl_cost,
      "reward_contact": -contact,
      "reward_survive": jnp.asarray(config.healthy_reward, dtype=forward.dtype),
      "reward_ctrl_applied": -config.ctrl_cost_weight * jnp.sum(jnp.square(applied)),
      "x_velocity": forward_velocity,
  }
  return reward, terms


class PaperRobot(PhysicsMixin, RewardTermsMixin, AbstractObservationSize, abc.ABC):
  """Base of the paper's robots: a Brax locomotion env (the next class in the MRO) with the paper's reward.

  Holds what Ant and Humanoid share: the constructor (reward weights handed to
  Brax's, MJX backend, physics setting) and the step (physics, forward
  velocity, contact cost, reward terms, metrics, termination). A robot supplies
  the hooks :meth:`_ctrl` (action -> MuJoCo ctrl), :meth:`_position` (the point
  whose velocity is rewarded), :meth:`_observe` and :meth:`_extra_metrics`, and
  ``BRAX_REWARD_ARGS``: Brax constructor argument -> :class:`RewardConfig` field.
  """

  BRAX_REWARD_ARGS: dict[str, str] = {}

  def __init__(self, reward: RewardConfig, physics: str | PhysicsSetting = DEFAULT_PHYSICS, impl: str | None = None,
               **kwargs):
    brax_args = {arg: getattr(reward, field) for arg, field in self.BRAX_REWARD_ARGS.items()}
    super().__init__(**brax_args, backend="mjx", **kwargs)
    self.reward_config = reward
    self._set_physics(physics, impl, external_forces_needed=reward.contact_cost_weight > 0)

  def _ctrl(self, action: jax.Array) -> jax.Array:
    """The MuJoCo ctrl [N_a] for a (perturbed) action [N_a]; the control cost is charged on it."""
    return action

  @abc.abstractmethod  # PaperRobot is mixed into Brax's PipelineEnv, an ABC: a robot lacking these cannot be built
  def _position(self, data) -> jax.Array:
    """[3] the point whose +x velocity is rewarded."""

  @abc.abstractmethod
  def _observe(self, data, ctrl: jax.Array) -> jax.Array:
    """[N_s] the observation of ``data`` after a step under ``ctrl``."""

  def _extra_metrics(self, terms: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """Brax's own names for some terms, kept so Brax's training metrics still read."""
    return {}

  def step(self, state: State, action: jax.Array) -> State:
    """Steps the physics ``n_frames`` times under the torque signal of ``action`` [N_a]."""
    ctrl = self._ctrl(action)
    data0 = state.pipeline_state
    data = self.pipeline_step(data0, ctrl)
    position = self._position(data)
    velocity = (position - self._position(data0)) / self.dt  # [3]
    contact = contact_cost(self._pipeline, data, self.reward_config)
    reward, terms = step_reward(velocity[0], ctrl, contact, self.reward_config, self.sys.actuator.ctrl_range)
    is_healthy = healthy(data.x.pos[0, 2], self.reward_config)
    state.metrics.update(
        **{name: terms[name] for name in REWARD_TERMS},
        forward_reward=terms["reward_forward"],
        x_position=position[0],
        y_position=position[1],
        distance_from_origin=jnp.linalg.norm(position),
        x_velocity=velocity[0],
        y_velocity=velocity[1],
        **self._extra_metrics(terms),
    )
    return state.replace(pipeline_state=data, obs=self._observe(data, ctrl), reward=reward, done=1.0 - is_healthy)
