"""Robots beyond the paper's: Brax's MJX envs by name, the env protocol, and user envs through the registry.

User envs here are tiny: a point mass in plain JAX (no MJX) and a one-joint slider
from an inline MJCF, both with closed-form returns to check the evaluator against.
"""

import math
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from brax.envs import hopper as brax_hopper
from brax.envs.base import PipelineEnv, State
from brax.io import mjcf

from mjx_attack.envs import (ENV_NAMES, actuator_names, check_env, env_names, make_env, register_env,
                             unregister_env)
from mjx_attack.envs.base import AbstractObservationSize, PhysicsMixin
from mjx_attack.evaluate import evaluate_perturbations
from mjx_attack.fitness import make_fitness
from mjx_attack.policies import load_policy
from mjx_attack.search import Budget, make_method, run_search

BRAX_ROBOTS = ("hopper", "walker2d", "halfcheetah", "humanoidstandup", "inverted_pendulum",
               "inverted_double_pendulum", "reacher", "pusher")


# --------------------------------------------------------------------------- Brax's robots


def test_brax_robots_are_built_in_and_swimmer_is_not():
  assert set(BRAX_ROBOTS) <= set(ENV_NAMES) and "swimmer" not in ENV_NAMES
  assert env_names()[: len(ENV_NAMES)] == ENV_NAMES


def test_physics_settings_apply_to_a_brax_robot_and_native_keeps_the_mjcf():
  eulerdamp = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
  brax = make_env("hopper")
  assert brax.physics.name == "brax" and (int(brax.sys.opt.iterations), int(brax.sys.opt.ls_iterations)) == (1, 4)
  assert int(brax.sys.opt.disableflags) & eulerdamp
  newton4 = make_env("hopper", physics="newton4")
  assert (int(newton4.sys.opt.iterations), int(newton4.sys.opt.ls_iterations)) == (4, 8)
  native = make_env("hopper", physics="native")
  stock = brax_hopper.Hopper(backend="mjx")  # hopper.xml: iterations 4, MuJoCo's 50 line-search iterations
  assert native.physics.name == "native" and native.physics.euler_damping
  assert (native.physics.iterations, native.physics.ls_iterations) == (int(stock.sys.opt.iterations), 50) == (4, 50)
  assert int(native.sys.opt.disableflags) == int(stock.sys.opt.disableflags)


def test_converged_changes_the_solve_only_and_keeps_each_robots_damping():
  """``converged``: 100 / 50 iterations, and the integrator and implicit damping the model (hopper.xml: on) or
  Brax's env (its Ant: off) gives; the MuJoCo C reference gets the same flags."""
  from mjx_attack import reference

  eulerdamp = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
  stock = brax_hopper.Hopper(backend="mjx")
  hopper = make_env("hopper", physics="converged")
  assert (int(hopper.sys.opt.iterations), int(hopper.sys.opt.ls_iterations)) == (100, 50)
  assert int(hopper.sys.opt.disableflags) == int(stock.sys.opt.disableflags) and hopper.physics.euler_damping
  assert int(hopper.sys.opt.integrator) == int(stock.sys.opt.integrator)
  assert not int(reference.make_reference("hopper", "converged").model.opt.disableflags) & eulerdamp
  ant = make_env("ant", physics="converged")
  assert int(ant.sys.opt.disableflags) & eulerdamp and ant.physics.euler_damping is False
  assert int(reference.make_reference("ant", "converged").model.opt.disableflags) & eulerdamp


def test_brax_robot_overrides_and_sizes():
  env = make_env("hopper", ctrl_cost_weight=0.01)
  assert env._ctrl_cost_weight == 0.01 and env.action_size == 3 and env.observation_size == 11
  assert actuator_names(env) == ("thigh_joint", "leg_joint", "foot_joint")  # unnamed motors: their joints
  with pytest.raises(ValueError, match="env 'hopper' \\(Brax's Hopper\\) takes only forward_reward_weight, "
                                       "ctrl_cost_weight.*; got contact_cost_weight"):
    make_env("hopper", contact_cost_weight=1.0)
  with pytest.raises(ValueError, match="env 'reacher' \\(Brax's Reacher\\) takes no reward overrides; got x"):
    make_env("reacher", x=1)
  with pytest.raises(ValueError, match="env 'ant' takes only the reward overrides forward_weight"):
    make_env("ant", ctrl_cost=1)
  with pytest.raises(ValueError, match="unknown physics setting 'fast'; choose one of brax, newton4, converged, native"):
    make_env("hopper", physics="fast")


def test_hopper_keeps_brax_reward_and_adds_its_terms():
  """Our Hopper against Brax's own on the same system, one jitted program: same state, reward, done."""
  ours = make_env("hopper", physics="native")
  stock = brax_hopper.Hopper(backend="mjx")
  action = jnp.array([0.9, -1.4, 0.3])  # outside the ctrl range: the applied cost differs from the charged one

  @jax.jit
  def both(key):
    return ours.step(ours.reset(key), action), stock.step(stock.reset(key), action)

  a, b = both(jax.random.PRNGKey(4))
  np.testing.assert_array_equal(a.obs, b.obs)
  assert float(a.reward) == float(b.reward) and float(a.done) == float(b.done)
  for name, value in b.metrics.items():
    np.testing.assert_array_equal(a.metrics[name], value, err_msg=name)
  assert float(a.metrics["reward_survive"]) == float(b.metrics["reward_healthy"])
  terms = float(a.metrics["reward_forward"] + a.metrics["reward_ctrl"] + a.metrics["reward_survive"])
  np.testing.assert_allclose(terms, float(a.reward), rtol=1e-6)
  np.testing.assert_allclose(float(a.metrics["reward_ctrl_applied"]), -1e-3 * (0.81 + 1.0 + 0.09), rtol=1e-6)


def _numbers(model: mujoco.MjModel) -> dict:
  """Every numeric array of a MuJoCo model, its options and statistics included."""
  found = {}
  for owner, prefix in ((model, ""), (model.opt, "opt."), (model.stat, "stat.")):
    for name in dir(owner):
      value = getattr(owner, name) if not name.startswith("_") else None
      if isinstance(value, (np.ndarray, float, int)) and not isinstance(value, bool):
        found[prefix + name] = np.asarray(value)
  return found


def test_halfcheetah_is_the_model_its_deprecated_compiler_attribute_builds(tmp_path, monkeypatch):
  """half_cheetah.xml's ``settotalmass`` applied after compiling gives the model MuJoCo's compiler gives,
  every array and statistic, and building the robot prints no warning and writes no MUJOCO_LOG.TXT."""
  import brax
  from brax.envs import half_cheetah as brax_half_cheetah

  from mjx_attack.envs.brax_robots import load_total_mass_scaled

  path = pathlib.Path(brax.__file__).parent / "envs/assets/half_cheetah.xml"
  assert 'settotalmass="14"' in path.read_text()
  monkeypatch.chdir(tmp_path)  # where MuJoCo's log file would appear
  warnings = []
  previous = mujoco.get_mju_user_warning()
  mujoco.set_mju_user_warning(warnings.append)
  try:
    reference = mjcf.load_mjmodel(path)  # Brax's own load, through the compiler attribute
    assert len(warnings) == 1 and "settotalmass" in warnings[0]
    scaled = load_total_mass_scaled(path)
    env = make_env("halfcheetah", physics="native")
  finally:
    mujoco.set_mju_user_warning(previous)
  assert len(warnings) == 1 and not (tmp_path / "MUJOCO_LOG.TXT").exists()
  expected, got = _numbers(reference), _numbers(scaled)
  assert expected.keys() == got.keys() and {"body_mass", "stat.meaninertia", "stat.meanmass"} <= set(got)
  for name, value in expected.items():
    np.testing.assert_allclose(got[name], value, rtol=1e-12, atol=1e-12, err_msg=name)
  assert np.sum(scaled.body_mass) == pytest.approx(14.0)
  assert env.sys.mj_model.body_mass.tolist() == scaled.body_mass.tolist()
  assert brax_half_cheetah.mjcf is mjcf  # Brax's module is left as it was


@pytest.mark.slow
@pytest.mark.parametrize("name", BRAX_ROBOTS)
def test_every_brax_robot_follows_the_protocol_and_steps_finite(name):
  env = make_env(name)
  check_env(env, name)
  state = jax.jit(env.step)(jax.jit(env.reset)(jax.random.PRNGKey(0)), jnp.full(env.action_size, 0.3))
  assert state.obs.shape == (env.observation_size,) and bool(jnp.all(jnp.isfinite(state.obs)))
  assert math.isfinite(float(state.reward)) and len(actuator_names(env)) == env.action_size


# --------------------------------------------------------------------------- a user env without MJX


class PointMass:
  """A 1-D point mass under its one actuator's force: v += dt·a, x += dt·v; reward v; done once v >= v_max.

  No ``sys``: its actuator names are an attribute, as the protocol allows.
  """

  action_size = 1
  observation_size = 2
  actuator_names = ("push",)

  def __init__(self, dt: float = 0.1, v_max: float = 0.8):
    self.dt, self.v_max = dt, v_max

  def reset(self, key):
    zero = jnp.zeros(())
    obs = jnp.stack([jax.random.uniform(key, (), minval=-0.1, maxval=0.1), zero])
    return State(None, obs, zero, zero, {"x_velocity": zero, "reward_forward": zero})

  def step(self, state, action):
    v = state.obs[1] + self.dt * action[0]
    x = state.obs[0] + self.dt * v
    metrics = {"x_velocity": v, "reward_forward": v}
    return state.replace(obs=jnp.stack([x, v]), reward=v, done=jnp.where(v >= self.v_max, 1.0, 0.0), metrics=metrics)


def point_mass_return(force: float, horizon: int, dt: float = 0.1, v_max: float = 0.8) -> tuple[float, int]:
  """(return, length) by a plain Python loop: the reference for the evaluator on PointMass."""
  v, total = 0.0, 0.0
  for step in range(1, horizon + 1):
    v += dt * force
    total += v
    if v >= v_max:
      return total, step
  return total, horizon


@pytest.fixture
def registered():
  names = []

  def register(name, factory, **kwargs):
    register_env(name, factory, **kwargs)
    names.append(name)

  yield register
  for name in dict.fromkeys(names):  # once each, a replaced one too
    unregister_env(name)


def test_register_env_checks_names_factories_and_the_protocol(registered):
  registered("point_mass", lambda physics: PointMass())
  assert "point_mass" in env_names() and "point_mass" not in ENV_NAMES
  assert actuator_names(make_env("point_mass")) == ("push",)
  with pytest.raises(ValueError, match="env 'point_mass' is already registered; pass replace=True"):
    register_env("point_mass", lambda physics: PointMass())
  registered("point_mass", lambda physics, dt=0.1: PointMass(dt), replace=True)
  assert make_env("point_mass", dt=0.2).dt == 0.2  # overrides go to the factory
  with pytest.raises(ValueError, match="env 'hopper' is built in; register yours under another name"):
    register_env("hopper", lambda physics: PointMass())
  with pytest.raises(ValueError, match="must take a physics= argument"):
    register_env("no_physics", lambda: PointMass())
  with pytest.raises(ValueError, match="is not a registered env"):
    unregister_env("ant")

  class Drifting(PointMass):  # a metric only after a step: the evaluator's scan could not carry it
    def step(self, state, action):
      state = super().step(state, action)
      return state.replace(metrics={**state.metrics, "extra": state.reward})

  class Unnamed(PointMass):
    actuator_names = None

  class Wide(PointMass):
    observation_size = 3

  for name, env, message in [("drifting", Drifting, r"reset and step metrics differ \(only at reset: \[\], only "
                                                    r"after a step: \['extra'\]\)"),
                             ("unnamed", Unnamed, "has no sys.mj_model to read actuator names from"),
                             ("wide", Wide, r"observation_size is 3 but reset gives obs \(2,\)")]:
    registered(name, lambda physics, env=env: env())
    with pytest.raises(ValueError, match=message):
      make_env(name)


def test_user_env_and_policy_function_end_to_end(registered):
  """Registry -> protocol check -> policy function -> evaluator -> DE, against the Python-loop reference."""
  registered("point_mass", lambda physics: PointMass())
  env = make_env("point_mass")
  victim = load_policy(lambda obs: jnp.array([0.5]), env)  # hand-written: a constant push
  horizon = 20
  fitness = jax.jit(make_fitness(env, victim.policy, num_rollouts=2, horizon=horizon))
  deltas = jnp.array([[0.0], [-0.5], [0.4]])
  evaluation = fitness(jax.random.PRNGKey(0), deltas)
  for i, delta in enumerate(deltas[:, 0].tolist()):
    expected, length = point_mass_return(0.5 * (1 + delta), horizon)
    np.testing.assert_allclose(evaluation.returns[i], [expected, expected], rtol=1e-5)
    assert evaluation.lengths[i].tolist() == [length, length]
    assert evaluation.fell[i].tolist() == [length < horizon] * 2
    np.testing.assert_allclose(evaluation.terms["reward_forward"][i], evaluation.returns[i], rtol=1e-6)
  assert evaluation.lengths[:, 0].tolist() == [16, 20, 12]  # the weak push (δ = -ε) never reaches v_max

  result = run_search(make_method("de", 1, 0.5, population_size=4), fitness, jax.random.PRNGKey(1),
                      Budget(max_generations=3), generations_per_chunk=3)
  best = float(result.best_params[0])
  np.testing.assert_allclose(result.best_fitness, point_mass_return(0.5 * (1 + best), horizon)[0], rtol=1e-5)
  # Lower than δ = 0, and not below the true minimum over the box (a stronger push that ends the episode
  # sooner: about 4.8 at δ just above 16/11 - 1).
  grid = min(point_mass_return(0.5 * (1 + d), horizon)[0] for d in np.linspace(-0.5, 0.5, 20001))
  assert grid - 1e-4 <= result.best_fitness < point_mass_return(0.5, horizon)[0], (best, result.best_fitness, grid)


# --------------------------------------------------------------------------- a user env from an inline MJCF


SLIDER_XML = """
<mujoco model="slider">
  <option timestep="0.01"/>
  <worldbody>
    <body name="cart">
      <joint name="slide" type="slide" axis="1 0 0"/>
      <geom type="box" size="0.1 0.1 0.1" mass="1"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="slide" gear="1" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


class Slider(PhysicsMixin, AbstractObservationSize, PipelineEnv):
  """A 1 kg cart on a frictionless rail pushed by an (unnamed) motor: the protocol's MJX example.

  Reward: the cart's +x velocity. No contact, damping or gravity along the rail, so
  under MuJoCo's semi-implicit Euler x_N - x_0 = h² F N(N+1)/2 exactly.
  """

  def __init__(self, physics="brax", n_frames: int = 2):
    super().__init__(sys=mjcf.loads(SLIDER_XML), backend="mjx", n_frames=n_frames)
    self._set_physics(physics)

  def reset(self, key):
    data = self.pipeline_init(self.sys.init_q + jax.random.uniform(key, (1,), minval=-0.1, maxval=0.1),
                              jnp.zeros(1))
    zero = jnp.zeros(())
    return State(data, jnp.concatenate([data.q, data.qd]), zero, zero, {"x_velocity": zero})

  def step(self, state, action):
    data = self.pipeline_step(state.pipeline_state, action)
    velocity = (data.q[0] - state.pipeline_state.q[0]) / self.dt
    return state.replace(pipeline_state=data, obs=jnp.concatenate([data.q, data.qd]), reward=velocity,
                         metrics={"x_velocity": velocity})


def test_observation_size_traces_reset_once_per_env():
  traces = []

  class Counted(Slider):
    def reset(self, key):
      traces.append(key)
      return super().reset(key)

  env = Counted()
  assert env.observation_size == 2 and env.observation_size == 2 and len(traces) == 1  # one trace per env
  assert Counted().observation_size == 2 and len(traces) == 2  # ... not shared by another env


def test_evaluators_of_one_env_trace_its_physics_once():
  """A search's evaluator and the re-score after it (other sizes, another jit) share one trace of the physics."""
  traces = {"reset": 0, "step": 0}

  class Counted(Slider):
    def reset(self, key):
      traces["reset"] += 1
      return super().reset(key)

    def step(self, state, action):
      traces["step"] += 1
      return super().step(state, action)

  env, policy = Counted(), lambda obs: jnp.array([0.5])
  search = jax.jit(make_fitness(env, policy, num_rollouts=2, horizon=3))(jax.random.PRNGKey(0), jnp.zeros((3, 1)))
  rescore = evaluate_perturbations(jax.random.PRNGKey(0), env, policy, jnp.zeros((2, 1)), num_rollouts=4, horizon=5)
  assert traces == {"reset": 1, "step": 1}  # observation_size's eval_shape included
  for evaluation, horizon in ((search, 3), (rescore, 5)):  # each the cart's closed form (see the test below)
    steps = horizon * 2
    np.testing.assert_allclose(evaluation.returns, 0.01 * 0.5 * steps * (steps + 1) / 2 / 2, rtol=1e-4)


def test_an_env_whose_step_is_an_unhashable_callable_is_evaluated():
  """The protocol asks only for a callable step: one that cannot be hashed (no cached jit) still runs."""
  class Unhashable:
    __hash__ = None

    def __init__(self, step):
      self.step = step

    def __call__(self, state, action):
      return self.step(state, action)

  env = Slider()
  env.step = Unhashable(env.step)
  evaluation = evaluate_perturbations(jax.random.PRNGKey(0), env, lambda obs: jnp.array([0.5]), jnp.zeros((1, 1)),
                                      num_rollouts=2, horizon=3)
  steps = 3 * 2
  np.testing.assert_allclose(evaluation.returns, 0.01 * 0.5 * steps * (steps + 1) / 2 / 2, rtol=1e-4)


def test_user_mjcf_env_end_to_end(registered):
  registered("slider", lambda physics, n_frames=2: Slider(physics, n_frames))
  env = make_env("slider", physics="newton4")
  assert env.physics.name == "newton4" and int(env.sys.opt.iterations) == 4
  assert actuator_names(env) == ("slide",)  # unnamed motor: the joint it drives
  horizon, h, frames = 10, 0.01, 2
  fitness = jax.jit(make_fitness(env, lambda obs: jnp.array([0.5]), num_rollouts=2, horizon=horizon))
  evaluation = fitness(jax.random.PRNGKey(0), jnp.array([[0.0], [-0.5]]))
  steps = horizon * frames
  for i, delta in enumerate((0.0, -0.5)):
    expected = h * 0.5 * (1 + delta) * steps * (steps + 1) / 2 / frames  # (x_N - x_0) / dt
    np.testing.assert_allclose(evaluation.returns[i], [expected] * 2, rtol=1e-4)
  np.testing.assert_allclose(evaluation.mean_speed, evaluation.returns / horizon, rtol=1e-5)
  assert not bool(jnp.any(evaluation.fell))  # a done flag that is never set
