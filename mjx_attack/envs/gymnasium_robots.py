"""Gymnasium's MuJoCo v5 robots on MJX: ``make_env("gymnasium:Hopper-v5")``.

Each robot is Gymnasium's own: the MJCF file its ``xml_file`` names, compiled as Gymnasium compiles
it, and every constructor value (reward weights, healthy ranges, termination, reset noise,
``frame_skip``, observation options, ``cfrc_ext`` where v5 observes it) read from the installed
Gymnasium (:mod:`mjx_attack.envs.gymnasium_source`), overridable as ``gymnasium.make`` takes them.
The classes below hold only the v5 formulas, in JAX, term for term as Gymnasium's ``step`` computes
them; their metrics carry the same names as Gymnasium's ``info`` (``reward_forward``,
``reward_ctrl``, ``reward_contact``, ``reward_survive``, ``x_velocity``).

The physics is the MJCF's own solver options ('native', the default for these robots) or a named
setting. Humanoid-v5's MJCF asks for the PGS solver, which MJX does not implement: it runs under a
named setting only (``physics='converged'``), and says so.

``tests/test_gymnasium_envs.py`` steps each robot beside Gymnasium's own env (MuJoCo C) from the
same state and action.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
from brax.envs.base import PipelineEnv, State
from brax.io import mjcf

from mjx_attack.envs import base
from mjx_attack.envs.gymnasium_source import GymnasiumSource, read_source, split_name
from mjx_attack.physics import PhysicsSetting

_PENDULUM = ("xml_file", "frame_skip", "default_camera_config", "reset_noise_scale")
_COMMON = (*_PENDULUM, "exclude_current_positions_from_observation")


class GymnasiumRobot(base.PhysicsMixin, base.AbstractObservationSize, PipelineEnv):
  """A Gymnasium MuJoCo v5 env on MJX. Subclasses give the v5 formulas.

  Class attributes:
    PARAMETERS: the constructor parameters of Gymnasium's class that the formulas implement.
    SKIPPED_QPOS: leading qpos entries dropped from the observation when
      ``exclude_current_positions_from_observation`` (the root's x, or x and y).
    NORMAL_QVEL_NOISE: the reset adds ``reset_noise_scale·N(0, 1)`` to qvel (else uniform noise).
    TERMS: the reward terms in ``state.metrics``.
  """

  PARAMETERS: tuple[str, ...] = _COMMON
  SKIPPED_QPOS = 1
  NORMAL_QVEL_NOISE = False
  TERMS: tuple[str, ...] = ("reward_forward", "reward_ctrl", "reward_survive")
  LOCOMOTION = True  # a forward speed and position: x_velocity and x_position metrics

  def __init__(self, source: GymnasiumSource, physics: str | PhysicsSetting = base.NATIVE_PHYSICS,
               impl: str | None = None):
    self.source = source
    self.kw = source.kwargs
    model = source.mj_model()
    if physics == base.NATIVE_PHYSICS and model.opt.solver == mujoco.mjtSolver.mjSOL_PGS:
      raise ValueError(f"env gymnasium:{source.env_id}: its MJCF's solver is PGS, which MJX does not implement; "
                       "give a named physics setting (e.g. physics 'converged': Newton to tolerance)")
    if isinstance(physics, PhysicsSetting):
      model = physics.apply_mujoco(model)  # before MJX sees the model (PGS: it cannot put it)
    super().__init__(mjcf.load_model(model), backend="mjx", n_frames=int(self.kw["frame_skip"]))
    # Gymnasium's reference is MuJoCo C: its contact frames (mjx_attack.envs.contact_frames).
    self._set_physics(physics, impl, external_forces_needed=self._needs_external_forces(),
                      mujoco_c_contact_frames=True)
    if physics == base.NATIVE_PHYSICS:
      self.physics = dataclasses.replace(self.physics, description=f"the solver options of Gymnasium's "
                                         f"{source.kwargs['xml_file']} (its MJCF's), untouched")
    self._qpos0 = jnp.asarray(model.qpos0)

  def _needs_external_forces(self) -> bool:
    return False

  # --- the v5 formulas ------------------------------------------------------------------------------

  def _position(self, data) -> jax.Array:
    """[2] the point whose velocity is rewarded (x, y); planar robots: the root's x and 0."""
    return jnp.stack([data.qpos[0], jnp.zeros_like(data.qpos[0])])

  def _observe(self, data, at_reset: bool) -> jax.Array:
    skip = self.kw.get("exclude_current_positions_from_observation", False)
    position = data.qpos[self.SKIPPED_QPOS:] if skip else data.qpos
    return jnp.concatenate([position, self._observed_velocity(data)])

  def _observed_velocity(self, data) -> jax.Array:
    return data.qvel

  def _healthy(self, data) -> jax.Array:
    return jnp.ones(())

  def _costs(self, data, action) -> dict[str, jax.Array]:
    """Gymnasium's cost terms, negated as its ``info`` reports them."""
    return {"reward_ctrl": -self.kw["ctrl_cost_weight"] * jnp.sum(jnp.square(action))}

  def _terminates(self) -> bool:
    return bool(self.kw.get("terminate_when_unhealthy", False))

  def _terms(self, data0, data, action, healthy) -> tuple[dict[str, jax.Array], dict[str, jax.Array]]:
    """The reward terms of ``info`` (summing to the reward), and the other metrics."""
    velocity = (self._position(data) - self._position(data0)) / self.dt
    terms = {"reward_forward": self.kw["forward_reward_weight"] * velocity[0], **self._costs(data, action)}
    if "reward_survive" in self.TERMS:
      terms["reward_survive"] = healthy * self.kw["healthy_reward"]
    return terms, {"x_velocity": velocity[0], "x_position": data.qpos[0]}

  # --- reset and step -------------------------------------------------------------------------------

  def reset(self, rng: jax.Array) -> State:
    """Gymnasium's ``reset_model``: qpos0 plus uniform noise, zero velocity plus uniform or normal noise."""
    scale = self.kw["reset_noise_scale"]
    key_q, key_v = jax.random.split(rng)
    nq, nv = self.sys.mj_model.nq, self.sys.mj_model.nv
    q = self._qpos0 + jax.random.uniform(key_q, (nq,), minval=-scale, maxval=scale)
    if self.NORMAL_QVEL_NOISE:
      qd = scale * jax.random.normal(key_v, (nv,))
    else:
      qd = jax.random.uniform(key_v, (nv,), minval=-scale, maxval=scale)
    return self.reset_to(q, qd)

  def reset_to(self, q: jax.Array, qd: jax.Array) -> State:
    """The episode's first state at ``q`` [nq], ``qd`` [nv], as Gymnasium's ``set_state`` then observation: an
    episode from the very start a Gymnasium env was reset to."""
    data = self.pipeline_init(q, qd)
    zero = jnp.zeros(())
    metrics = {name: zero for name in (*self.TERMS, *(("x_velocity", "x_position") if self.LOCOMOTION else ()))}
    return State(data, self._observe(data, at_reset=True), zero, zero, metrics)

  def step(self, state: State, action: jax.Array) -> State:
    """Gymnasium's ``step`` under the (perturbed) action [N_a]: ``frame_skip`` physics steps, the reward
    terms, the observation and ``terminated``."""
    data0 = state.pipeline_state
    data = self.pipeline_step(data0, action)
    healthy = self._healthy(data)
    terms, others = self._terms(data0, data, action, healthy)
    reward = sum(terms[name] for name in self.TERMS)
    done = (1.0 - healthy) if self._terminates() else jnp.zeros(())
    return state.replace(pipeline_state=data, obs=self._observe(data, at_reset=False), reward=reward,
                         done=done, metrics={**terms, **others})


def _inside(value, bounds, closed: bool = False) -> jax.Array:
  low, high = bounds
  if closed:
    return (low <= value) & (value <= high)
  return (low < value) & (value < high)


class Hopper(GymnasiumRobot):
  """Gymnasium's Hopper-v5 (HopperEnv)."""

  PARAMETERS = (*_COMMON, "forward_reward_weight", "ctrl_cost_weight", "healthy_reward", "terminate_when_unhealthy",
                "healthy_state_range", "healthy_z_range", "healthy_angle_range")

  def _observed_velocity(self, data):
    return jnp.clip(data.qvel, -10, 10)

  def _healthy(self, data):
    state = jnp.concatenate([data.qpos, data.qvel])[2:]
    ok = jnp.all(_inside(state, self.kw["healthy_state_range"]))
    ok &= _inside(data.qpos[1], self.kw["healthy_z_range"]) & _inside(data.qpos[2], self.kw["healthy_angle_range"])
    return ok.astype(jnp.float32)


class Walker2d(Hopper):
  """Gymnasium's Walker2d-v5 (Walker2dEnv)."""

  PARAMETERS = (*_COMMON, "forward_reward_weight", "ctrl_cost_weight", "healthy_reward", "terminate_when_unhealthy",
                "healthy_z_range", "healthy_angle_range")

  def _healthy(self, data):
    ok = _inside(data.qpos[1], self.kw["healthy_z_range"]) & _inside(data.qpos[2], self.kw["healthy_angle_range"])
    return ok.astype(jnp.float32)


class HalfCheetah(GymnasiumRobot):
  """Gymnasium's HalfCheetah-v5 (HalfCheetahEnv; it never terminates)."""

  PARAMETERS = (*_COMMON, "forward_reward_weight", "ctrl_cost_weight")
  NORMAL_QVEL_NOISE = True
  TERMS = ("reward_forward", "reward_ctrl")


class Ant(GymnasiumRobot):
  """Gymnasium's Ant-v5 (AntEnv): the main body's velocity, clipped contact forces observed and charged."""

  PARAMETERS = (*_COMMON, "forward_reward_weight", "ctrl_cost_weight", "contact_cost_weight", "healthy_reward",
                "main_body", "terminate_when_unhealthy", "healthy_z_range", "contact_force_range",
                "include_cfrc_ext_in_observation")
  SKIPPED_QPOS = 2
  NORMAL_QVEL_NOISE = True
  TERMS = ("reward_forward", "reward_ctrl", "reward_contact", "reward_survive")

  def _needs_external_forces(self):
    return True

  def _main_body(self) -> int:
    body = self.kw["main_body"]
    if isinstance(body, str):
      index = mujoco.mj_name2id(self.sys.mj_model, mujoco.mjtObj.mjOBJ_BODY, body)
      if index < 0:
        raise ValueError(f"env gymnasium:{self.source.env_id}: main_body {body!r} is not a body of its MJCF")
      return index
    return int(body)

  def _position(self, data):
    return data.xpos[self._main_body(), :2]

  def _contact_forces(self, data, at_reset: bool = False) -> jax.Array:
    """[nbody, 6] cfrc_ext clipped to ``contact_force_range``; zero at reset (MuJoCo C's reset clears it and
    ``mj_forward`` does not compute it)."""
    if at_reset:
      return jnp.zeros((self.sys.mj_model.nbody, 6))
    return jnp.clip(self._pipeline.external_forces(data), *self.kw["contact_force_range"])

  def _observe(self, data, at_reset):
    observation = super()._observe(data, at_reset)
    if self.kw["include_cfrc_ext_in_observation"]:
      observation = jnp.concatenate([observation, self._contact_forces(data, at_reset)[1:].ravel()])
    return observation

  def _costs(self, data, action):
    contact = self.kw["contact_cost_weight"] * jnp.sum(jnp.square(self._contact_forces(data)))
    return {**super()._costs(data, action), "reward_contact": -contact}

  def _healthy(self, data):
    state = jnp.concatenate([data.qpos, data.qvel])
    ok = jnp.all(jnp.isfinite(state)) & _inside(data.qpos[2], self.kw["healthy_z_range"], closed=True)
    return ok.astype(jnp.float32)


class Humanoid(GymnasiumRobot):
  """Gymnasium's Humanoid-v5 (HumanoidEnv): the centre of mass's velocity; inertia, velocities, actuator and
  contact forces observed; a capped contact cost."""

  PARAMETERS = (*_COMMON, "forward_reward_weight", "ctrl_cost_weight", "contact_cost_weight", "contact_cost_range",
                "healthy_reward", "terminate_when_unhealthy", "healthy_z_range", "include_cinert_in_observation",
                "include_cvel_in_observation", "include_qfrc_actuator_in_observation",
                "include_cfrc_ext_in_observation")
  SKIPPED_QPOS = 2
  TERMS = ("reward_forward", "reward_ctrl", "reward_contact", "reward_survive")

  def _needs_external_forces(self):
    return True

  def _position(self, data):
    mass = jnp.asarray(self.sys.mj_model.body_mass)
    return (mass @ data.xipos / jnp.sum(mass))[:2]

  def _external_forces(self, data, at_reset: bool) -> jax.Array:
    if at_reset:  # MuJoCo C's reset clears cfrc_ext and mj_forward does not compute it
      return jnp.zeros((self.sys.mj_model.nbody, 6))
    return self._pipeline.external_forces(data)

  def _observe(self, data, at_reset):
    parts = [super()._observe(data, at_reset)]
    if self.kw["include_cinert_in_observation"]:
      parts.append(data._impl.cinert[1:].ravel())
    if self.kw["include_cvel_in_observation"]:
      parts.append(data.cvel[1:].ravel())
    if self.kw["include_qfrc_actuator_in_observation"]:
      parts.append(data.qfrc_actuator[6:])
    if self.kw["include_cfrc_ext_in_observation"]:
      parts.append(self._external_forces(data, at_reset)[1:].ravel())
    return jnp.concatenate(parts)

  def _costs(self, data, action):
    contact = self.kw["contact_cost_weight"] * jnp.sum(jnp.square(self._external_forces(data, False)))
    contact = jnp.clip(contact, *self.kw["contact_cost_range"])
    return {"reward_ctrl": -self.kw["ctrl_cost_weight"] * jnp.sum(jnp.square(data.ctrl)), "reward_contact": -contact}

  def _healthy(self, data):
    return _inside(data.qpos[2], self.kw["healthy_z_range"]).astype(jnp.float32)


class InvertedPendulum(GymnasiumRobot):
  """Gymnasium's InvertedPendulum-v5: 1 while the pole is within 0.2 rad, which ends the episode."""

  PARAMETERS = _PENDULUM
  TERMS = ("reward_survive",)
  LOCOMOTION = False

  def _terminates(self):
    return True

  def _healthy(self, data):
    finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
    return (finite & (jnp.abs(data.qpos[1]) <= 0.2)).astype(jnp.float32)

  def _terms(self, data0, data, action, healthy):
    return {"reward_survive": healthy}, {}


class InvertedDoublePendulum(GymnasiumRobot):
  """Gymnasium's InvertedDoublePendulum-v5: an alive bonus while the tip is above 1 m, less distance and
  velocity penalties."""

  PARAMETERS = (*_PENDULUM, "healthy_reward")
  NORMAL_QVEL_NOISE = True
  TERMS = ("reward_survive", "distance_penalty", "velocity_penalty")
  LOCOMOTION = False

  def _terminates(self):
    return True

  def _observe(self, data, at_reset):
    return jnp.concatenate([data.qpos[:1], jnp.sin(data.qpos[1:]), jnp.cos(data.qpos[1:]),
                            jnp.clip(data.qvel, -10, 10), jnp.clip(data.qfrc_constraint, -10, 10)[:1]])

  def _healthy(self, data):
    return (data.site_xpos[0, 2] > 1).astype(jnp.float32)

  def _terms(self, data0, data, action, healthy):
    x, y = data.site_xpos[0, 0], data.site_xpos[0, 2]
    v1, v2 = data.qvel[1], data.qvel[2]
    return {"reward_survive": self.kw["healthy_reward"] * healthy,
            "distance_penalty": -(0.01 * x**2 + (y - 2) ** 2),
            "velocity_penalty": -(1e-3 * v1**2 + 5e-3 * v2**2)}, {}


ROBOTS: dict[str, type[GymnasiumRobot]] = {
    "HopperEnv": Hopper, "Walker2dEnv": Walker2d, "HalfCheetahEnv": HalfCheetah, "AntEnv": Ant,
    "HumanoidEnv": Humanoid, "InvertedPendulumEnv": InvertedPendulum,
    "InvertedDoublePendulumEnv": InvertedDoublePendulum,
}
KNOWN_PARAMETERS = {name: robot.PARAMETERS for name, robot in ROBOTS.items()}


def make(name: str, physics: str | PhysicsSetting = base.NATIVE_PHYSICS, impl: str | None = None,
         **kwargs) -> GymnasiumRobot:
  """The Gymnasium env ``name`` ('gymnasium:Hopper-v5', optionally with JSON kwargs) on MJX; ``kwargs`` are
  more constructor arguments, as ``gymnasium.make`` takes them.

  Raises:
    ValueError: gymnasium missing or of an unknown version, an id without an MJX copy, an unknown kwarg,
      or 'native' physics for an MJCF whose solver MJX lacks.
  """
  env_id, named = split_name(name)
  source = read_source(env_id, {**named, **kwargs}, KNOWN_PARAMETERS)
  return ROBOTS[source.class_name](source, physics, impl)
