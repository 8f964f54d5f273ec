"""Brax's other robots on MJX, with Brax's own reward, in a named physics setting.

Each class is Brax's env (same MJCF, observation, reset, reward and termination)
built with ``backend='mjx'``, with three additions:

* the physics setting replaces the solver options (:class:`~mjx_attack.envs.base.PhysicsMixin`;
  'native' keeps the MJCF's, which is what Brax itself steps these robots in), and the env
  steps its own MJX model in either implementation, JAX or MuJoCo Warp
  (:mod:`mjx_attack.envs.pipeline`);
* ``observation_size`` from an abstract trace of ``reset`` (Brax's runs it eagerly);
* reward-term metrics under the evaluator's names (:data:`~mjx_attack.envs.base.REWARD_TERMS`),
  only where one of Brax's terms means the same, zero at reset so reset and step
  metrics have one structure. The terms each robot reports:

  ================================  ==========================================================
  hopper, walker2d                  reward_forward, reward_ctrl, reward_survive (Brax's
                                    reward_healthy), reward_ctrl_applied: they sum to the reward
  halfcheetah                       reward_forward (Brax's reward_run), reward_ctrl,
                                    reward_ctrl_applied: forward + ctrl is the reward
  humanoidstandup                   reward_ctrl (Brax's reward_quadctrl); the upward term and
                                    the +1 bonus are not evaluator terms
  reacher, pusher                   reward_ctrl (Brax's own; distance terms are not evaluator terms)
  inverted_pendulum,                none (Brax reports no reward metrics)
  inverted_double_pendulum
  ================================  ==========================================================

  ``reward_ctrl_applied`` is Brax's control cost on the torque MuJoCo applies
  (clamped to the ctrl range), reported, not rewarded: Brax charges the commanded
  signal, so an attack pushing past the range pays for torque it never gets.

Swimmer is left out (Brax builds it only on its 'generalized' backend), and so
is 'fast' (Brax's physics-free test env).
"""

from __future__ import annotations

import contextlib
import inspect
import pathlib
import types
from xml.etree import ElementTree

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs import half_cheetah as brax_half_cheetah
from brax.envs import hopper as brax_hopper
from brax.envs import humanoidstandup as brax_humanoidstandup
from brax.envs import inverted_double_pendulum as brax_inverted_double_pendulum
from brax.envs import inverted_pendulum as brax_inverted_pendulum
from brax.envs import pusher as brax_pusher
from brax.envs import reacher as brax_reacher
from brax.envs import walker2d as brax_walker2d
from brax.envs.base import State
from brax.io import mjcf

from mjx_attack.envs import base
from mjx_attack.physics import DEFAULT_PHYSICS, PhysicsSetting


class BraxRobot(base.PhysicsMixin, base.AbstractObservationSize):
  """Base of Brax's stock robots here: put it before the Brax class.

  Class attributes:
    TERM_SOURCES: evaluator term name -> the Brax metric that equals it.
    CTRL_APPLIED: the action is the MuJoCo ctrl and Brax charges
      ``_ctrl_cost_weight·‖action‖²``, so ``reward_ctrl_applied`` is reported.
  """

  TERM_SOURCES: dict[str, str] = {}
  CTRL_APPLIED: bool = False

  def __init__(self, physics: str | PhysicsSetting = DEFAULT_PHYSICS, impl: str | None = None, **reward_overrides):
    super().__init__(backend="mjx", **reward_overrides)
    self._set_physics(physics, impl)

  def _added_terms(self) -> tuple[str, ...]:
    return (*self.TERM_SOURCES, *(("reward_ctrl_applied",) if self.CTRL_APPLIED else ()))

  def reset(self, rng: jax.Array) -> State:
    state = super().reset(rng)
    zero = jnp.zeros_like(state.reward)
    return state.replace(metrics={**state.metrics, **{name: zero for name in self._added_terms()}})

  def step(self, state: State, action: jax.Array) -> State:
    """Brax's step under the (perturbed) action [N_a], plus the evaluator's term names."""
    state = super().step(state, action)
    added = {name: state.metrics[source] for name, source in self.TERM_SOURCES.items()}
    if self.CTRL_APPLIED:
      ctrl_range = self.sys.actuator.ctrl_range
      applied = jnp.clip(action, ctrl_range[:, 0], ctrl_range[:, 1])
      added["reward_ctrl_applied"] = -self._ctrl_cost_weight * jnp.sum(jnp.square(applied))
    return state.replace(metrics={**state.metrics, **added})


class Hopper(BraxRobot, brax_hopper.Hopper):
  """Brax's one-legged Hopper on MJX (3 actuators)."""

  TERM_SOURCES = {"reward_survive": "reward_healthy"}
  CTRL_APPLIED = True


class Walker2d(BraxRobot, brax_walker2d.Walker2d):
  """Brax's planar biped Walker2d on MJX (6 actuators)."""

  TERM_SOURCES = {"reward_survive": "reward_healthy"}
  CTRL_APPLIED = True


def load_total_mass_scaled(path) -> mujoco.MjModel:
  """The MuJoCo model of an MJCF file whose ``<compiler settotalmass=...>`` is applied after compiling.

  MuJoCo deprecates that attribute: compiling Brax's half_cheetah.xml with it prints a warning on
  every load and appends it to MUJOCO_LOG.TXT in the working directory. The attribute is dropped and
  its scaling done the way MuJoCo's warning names (``mj_setTotalmass``, then ``mj_setConst``), and the
  two statistics the compiler takes after scaling, which ``mj_setConst`` leaves, are set as it sets
  them (the mean body mass, and the mean diagonal of the mass matrix at ``qpos0``: the solver's
  tolerance scale). The model is the one the attribute compiles (``tests/test_robots.py``). For an MJCF
  without meshes or joint-less bodies (Brax's loader would fuse those), as half_cheetah.xml is.
  """
  root = ElementTree.fromstring(pathlib.Path(path).read_text())
  compiler = root.find("compiler")
  total = compiler.attrib.pop("settotalmass", None) if compiler is not None else None
  model = mujoco.MjModel.from_xml_string(ElementTree.tostring(root, encoding="unicode"))
  if total is not None:
    mujoco.mj_setTotalmass(model, float(total))
    data = mujoco.MjData(model)
    mujoco.mj_setConst(model, data)
    mujoco.mj_forward(model, data)  # at qpos0
    mass_matrix = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    model.stat.meaninertia = np.trace(mass_matrix) / model.nv
    model.stat.meanmass = np.sum(model.body_mass[1:]) / (model.nbody - 1)
  return model


@contextlib.contextmanager
def _loading_total_mass_scaled(brax_module):
  """While a Brax env's constructor runs, its ``mjcf.load(path)`` goes through :func:`load_total_mass_scaled`."""
  original = brax_module.mjcf
  brax_module.mjcf = types.SimpleNamespace(load=lambda path: mjcf.load_model(load_total_mass_scaled(path)))
  try:
    yield
  finally:
    brax_module.mjcf = original


class Halfcheetah(BraxRobot, brax_half_cheetah.Halfcheetah):
  """Brax's planar HalfCheetah on MJX (6 actuators; it never terminates)."""

  TERM_SOURCES = {"reward_forward": "reward_run"}
  CTRL_APPLIED = True

  def __init__(self, *args, **kwargs):
    with _loading_total_mass_scaled(brax_half_cheetah):  # its MJCF sets the total mass in a deprecated way
      super().__init__(*args, **kwargs)


class HumanoidStandup(BraxRobot, brax_humanoidstandup.HumanoidStandup):
  """Brax's HumanoidStandup on MJX (17 actuators; rewarded for rising, never terminates)."""

  TERM_SOURCES = {"reward_ctrl": "reward_quadctrl"}


class InvertedPendulum(BraxRobot, brax_inverted_pendulum.InvertedPendulum):
  """Brax's cart-pole on MJX (1 actuator, the cart)."""


class InvertedDoublePendulum(BraxRobot, brax_inverted_double_pendulum.InvertedDoublePendulum):
  """Brax's double cart-pole on MJX (1 actuator, the cart)."""


class Reacher(BraxRobot, brax_reacher.Reacher):
  """Brax's two-link Reacher on MJX (2 actuators; it never terminates)."""


class Pusher(BraxRobot, brax_pusher.Pusher):
  """Brax's seven-joint arm Pusher on MJX (7 actuators; it never terminates)."""


ROBOTS: dict[str, type[BraxRobot]] = {
    "hopper": Hopper,
    "walker2d": Walker2d,
    "halfcheetah": Halfcheetah,
    "humanoidstandup": HumanoidStandup,
    "inverted_pendulum": InvertedPendulum,
    "inverted_double_pendulum": InvertedDoublePendulum,
    "reacher": Reacher,
    "pusher": Pusher,
}


def reward_arguments(robot: type[BraxRobot]) -> tuple[str, ...]:
  """The named arguments of Brax's constructor for ``robot`` (reward weights, health ranges, reset
  noise, observation options), e.g. Hopper's ctrl_cost_weight; Reacher's has none."""
  brax_class = next(c for c in robot.__mro__ if c.__module__.startswith("brax."))
  parameters = inspect.signature(brax_class.__init__).parameters.values()
  return tuple(p.name for p in parameters
               if p.name not in ("self", "backend") and p.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD)


def make(name: str, physics: str | PhysicsSetting = DEFAULT_PHYSICS, impl: str | None = None,
         **reward_overrides) -> BraxRobot:
  """Brax's robot ``name`` on MJX in a physics setting and implementation, with Brax's reward (arguments
  overridden by keyword).

  Raises:
    ValueError: an override is not one of the Brax constructor's arguments.
  """
  robot = ROBOTS[name]
  allowed = reward_arguments(robot)
  unknown = sorted(set(reward_overrides) - set(allowed))
  if unknown:
    takes = f"takes only {', '.join(allowed)}" if allowed else "takes no reward overrides"
    raise ValueError(f"env {name!r} (Brax's {robot.__name__}) {takes}; got {', '.join(unknown)}")
  return robot(physics, impl, **reward_overrides)
