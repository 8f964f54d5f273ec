"""Gymnasium's MuJoCo v5 robots on MJX against Gymnasium's own step (MuJoCo C), from the same state and action.

Gymnasium's env walks a trajectory under random actions (resetting where it terminates); at every step its
qpos, qvel, solver warm start and body positions are put into the MJX env, which takes the same action.
Compared: the observation, each reward term of ``info`` and ``terminated``. The body positions are part of
the state a step starts from: Ant and Humanoid reward the displacement of a body's ``xpos`` / ``xipos``, and
after a step (MuJoCo C's and MJX's alike) those hold the kinematics of the last integrator stage (RK4: the
fourth), not of the new qpos; a forward pass from qpos alone would move the starting point by up to ~2 mm
after an impact. The MJX copies make MuJoCo C's plane-capsule contact frames (mjx_attack.envs.contact_frames):
with MJX's own, Ant-v5's steep legs get a rotated friction pyramid and its joint velocities drift by up to
0.85 rad/s over the 32 steps compared.

Tolerances. MJX computes in float32, MuJoCo C in float64: one control step (``frame_skip`` physics steps,
contacts, a Newton solve to 1e-8) from the same float32-rounded state leaves positions and velocities a few
1e-6 apart (relative). The forward reward divides a position difference by dt (0.008-0.05 s), so its error is
that of qpos[0] (float32: ~1e-7 m at the metre scale) over dt: ATOL_VELOCITY. Contact forces (``cfrc_ext``)
come out of the constraint solve and carry its tolerance relative to their size: RTOL_FORCES.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from mjx_attack.envs import gymnasium_robots, gymnasium_source, make_env  # noqa: E402

RTOL, ATOL = 1e-4, 1e-4  # observation entries and the ctrl / survive terms
ATOL_VELOCITY = 2e-3  # forward reward and x_velocity: float32 qpos[0] differences over dt
RTOL_FORCES, ATOL_FORCES = 2e-3, 2e-3  # cfrc_ext entries of the observation and the contact cost


def gymnasium_trajectory(env_id, steps: int, seed: int = 0):
  """Gymnasium's env (an id or the env) under uniform random actions: the states it steps from, the actions,
  and what it returned."""
  env = gymnasium.make(env_id).unwrapped if isinstance(env_id, str) else env_id
  rng = np.random.default_rng(seed)
  env.reset(seed=seed)
  low, high = env.action_space.low, env.action_space.high
  record = {"qpos": [], "qvel": [], "warm": [], "xpos": [], "xipos": [], "action": [], "obs": [], "terminated": [],
            "info": []}
  for _ in range(steps):
    action = rng.uniform(low, high).astype(np.float32)
    record["qpos"].append(env.data.qpos.copy())
    record["qvel"].append(env.data.qvel.copy())
    record["warm"].append(env.data.qacc_warmstart.copy())
    record["xpos"].append(env.data.xpos.copy())
    record["xipos"].append(env.data.xipos.copy())
    obs, _, terminated, _, info = env.step(action)
    record["action"].append(action)
    record["obs"].append(obs)
    record["terminated"].append(terminated)
    record["info"].append(info)
    if terminated:
      env.reset(seed=int(rng.integers(1 << 30)))
  return {name: (values if name == "info" else np.stack(values)) for name, values in record.items()}


def mjx_steps(env, record):
  """The MJX env's step from each recorded state under each recorded action (one vmapped, jitted step)."""
  template = env.reset(jax.random.PRNGKey(0))

  def one(qpos, qvel, warm, xpos, xipos, action):
    data = env.pipeline_init(qpos, qvel)
    data = data.replace(qacc_warmstart=warm, xpos=xpos, xipos=xipos)
    return env.step(template.replace(pipeline_state=data), action)

  f32 = lambda x: jnp.asarray(x, jnp.float32)
  fields = ("qpos", "qvel", "warm", "xpos", "xipos", "action")
  return jax.jit(jax.vmap(one))(*(f32(record[name]) for name in fields))


def assert_agrees(env, record, stepped):
  """Observation, every reward term and terminated, within the tolerances above."""
  obs = np.asarray(stepped.obs)
  forces = slice(obs.shape[1], obs.shape[1])
  if isinstance(env, (gymnasium_robots.Ant, gymnasium_robots.Humanoid)) and env.kw["include_cfrc_ext_in_observation"]:
    forces = slice(obs.shape[1] - 6 * (env.sys.mj_model.nbody - 1), obs.shape[1])
  state_part = np.ones(obs.shape[1], bool)
  state_part[forces] = False
  np.testing.assert_allclose(obs[:, state_part], record["obs"][:, state_part], rtol=RTOL, atol=ATOL)
  np.testing.assert_allclose(obs[:, forces], record["obs"][:, forces], rtol=RTOL_FORCES, atol=ATOL_FORCES)
  for term in env.TERMS:
    expected = np.array([info[term] for info in record["info"]])
    tolerance = {"reward_forward": dict(rtol=0, atol=ATOL_VELOCITY),
                 "reward_contact": dict(rtol=RTOL_FORCES, atol=ATOL_FORCES)}.get(term, dict(rtol=RTOL, atol=ATOL))
    np.testing.assert_allclose(np.asarray(stepped.metrics[term]), expected, err_msg=term, **tolerance)
  if env.LOCOMOTION:
    np.testing.assert_allclose(np.asarray(stepped.metrics["x_velocity"]),
                               [info["x_velocity"] for info in record["info"]], rtol=0, atol=ATOL_VELOCITY)
  np.testing.assert_array_equal(np.asarray(stepped.done) != 0, record["terminated"])


def test_hopper_steps_as_gymnasium_does():
  record = gymnasium_trajectory("Hopper-v5", 48)
  assert record["terminated"].any() and not record["terminated"].all()  # both outcomes are compared
  env = make_env("gymnasium:Hopper-v5", impl="jax")
  assert env.physics.name == "native" and env.physics.iterations == 100  # the MJCF's own solver options
  assert_agrees(env, record, mjx_steps(env, record))


@pytest.mark.slow
def test_hopper_episodes_from_gymnasium_starts_are_gymnasium_episodes():
  """Whole episodes, not single steps: MJX from the starts Gymnasium's seeds reset to (``reset_to``), the shipped
  SB3 Hopper acting, unattacked and under a δ that fells it from some starts. Each episode falls (or not) at
  the same step in both worlds, and its return is Gymnasium's up to float32's drift over 40 steps."""
  from benchmarks.gymnasium_agreement import compare_paired
  from mjx_attack.policies import load_policy
  from mjx_attack.robots import shipped_policy

  env = make_env("gymnasium:Hopper-v5", impl="jax")
  policy = load_policy(shipped_policy("gymnasium:Hopper-v5"), env).policy
  deltas = [np.zeros(3), np.array([-0.393, 0.5, -0.5])]
  unattacked, attacked = compare_paired(env, policy, deltas, episodes=6, horizon=40, seed=0)
  assert unattacked["falls"]["both"] == 0 and 0 < attacked["falls"]["both"] < 6  # both outcomes are compared
  for case in (unattacked, attacked):
    assert case["lengths"]["mjx"] == case["lengths"]["gymnasium"]
    np.testing.assert_allclose(case["mjx"]["returns"], case["gymnasium"]["returns"], rtol=1e-2, atol=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["Walker2d-v5", "HalfCheetah-v5", "Ant-v5",
                                    "InvertedPendulum-v5", "InvertedDoublePendulum-v5"])
def test_robot_steps_as_gymnasium_does(env_id):
  record = gymnasium_trajectory(env_id, 32)
  env = make_env(f"gymnasium:{env_id}", impl="jax")
  assert env.observation_size == record["obs"].shape[1]
  assert_agrees(env, record, mjx_steps(env, record))


@pytest.mark.slow
def test_humanoid_steps_as_gymnasium_does_under_a_converged_newton_solve():
  """Humanoid-v5's MJCF asks for PGS, which MJX lacks: Gymnasium's env is given the same Newton solve."""
  with pytest.raises(ValueError, match="PGS"):
    make_env("gymnasium:Humanoid-v5", impl="jax")
  env = make_env("gymnasium:Humanoid-v5", physics="converged", impl="jax")
  gym_env = env.source.make().unwrapped
  solved = env.physics.apply_mujoco(gym_env.model)
  for field in ("solver", "iterations", "ls_iterations", "tolerance", "disableflags"):
    setattr(gym_env.model.opt, field, getattr(solved.opt, field))
  record = gymnasium_trajectory(gym_env, 16)
  assert env.observation_size == record["obs"].shape[1] == 348
  assert_agrees(env, record, mjx_steps(env, record))


def test_defaults_are_read_from_the_installed_gymnasium():
  import inspect

  from gymnasium.envs.mujoco.hopper_v5 import HopperEnv

  env = make_env("gymnasium:Hopper-v5", impl="jax")
  for name, parameter in inspect.signature(HopperEnv.__init__).parameters.items():
    if parameter.default is not inspect.Parameter.empty:
      assert env.kw[name] == parameter.default, name
  assert env.dt == pytest.approx(gymnasium.make("Hopper-v5").unwrapped.dt)
  assert (env.observation_size, env.action_size) == (11, 3)


def test_keyword_arguments_as_gymnasium_make_takes_them():
  env = make_env('gymnasium:Hopper-v5{"ctrl_cost_weight": 0.5}', impl="jax", healthy_reward=2.0)
  assert env.kw["ctrl_cost_weight"] == 0.5 and env.kw["healthy_reward"] == 2.0
  assert make_env("gymnasium:Ant-v5", impl="jax", include_cfrc_ext_in_observation=False).observation_size == 27
  with pytest.raises(ValueError, match="takes the keyword arguments .*; got no_such_weight$"):
    make_env("gymnasium:Hopper-v5", impl="jax", no_such_weight=1.0)
  for other in ("CartPole-v1", "Hopper-v4"):  # not MuJoCo; an older version's formulas
    with pytest.raises(ValueError, match="no MJX copy"):
      make_env(f"gymnasium:{other}", impl="jax")


def test_a_gymnasium_version_it_does_not_know_is_refused_in_one_line(monkeypatch):
  monkeypatch.setattr(gymnasium, "__version__", "9.0.0")
  with pytest.raises(ValueError) as error:
    make_env("gymnasium:Hopper-v5", impl="jax")
  assert "gymnasium 9.0.0 is not a version mjx_attack knows" in str(error.value)
  assert "\n" not in str(error.value)


def test_names_round_trip():
  name = gymnasium_source.join_name("Hopper-v5", {"b": 1, "a": [0.1, 2]})
  assert name == 'gymnasium:Hopper-v5{"a":[0.1,2],"b":1}'
  assert gymnasium_source.split_name(name) == ("Hopper-v5", {"a": [0.1, 2], "b": 1})
  assert gymnasium_source.join_name("Hopper-v5") == "gymnasium:Hopper-v5"


def test_gymnasium_make_turns_mujocos_printed_warnings_into_one_python_warning(capfd):
  """Gymnasium's HalfCheetah XML sets the deprecated ``settotalmass``: MuJoCo C would print its warning at every
  ``gymnasium.make``; the source's ``make`` raises it as a UserWarning instead and prints nothing."""
  import warnings

  source = gymnasium_source.read_source("HalfCheetah-v5", {}, gymnasium_robots.KNOWN_PARAMETERS)
  with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    for _ in range(2):
      source.make().close()
  assert [str(w.message).count("settotalmass") for w in caught if w.category is UserWarning] == [1, 1]
  printed = capfd.readouterr()
  assert "settotalmass" not in printed.out + printed.err
