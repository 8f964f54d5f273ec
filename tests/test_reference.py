"""The MuJoCo C reference against the MJX engine: same observation, actions, returns and physics setting."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_attack import reference
from mjx_attack.envs import make_env
from mjx_attack.evaluate import evaluate_perturbations
from mjx_attack.policies import load_policy

HORIZON = 8


@pytest.mark.parametrize("env_name, physics", [
    ("ant", "newton4"),
    pytest.param("humanoid", "brax", marks=pytest.mark.slow),  # ~3 min on CI; its quality is scored in MuJoCo C
    ("hopper", "native"),  # Brax's robots: the MJCF's own solve, observations without x, Brax's health rules
    pytest.param("halfcheetah", "native", marks=pytest.mark.slow),  # Brax's robots' path: the Hopper's
    pytest.param("walker2d", "native", marks=pytest.mark.slow),
])
def test_reference_episode_matches_the_engine(env_name, physics):
  """A short perturbed episode of the shipped policy from the engine's own initial state."""
  env = make_env(env_name, physics=physics)
  robot = reference.make_reference(env_name, physics)
  assert (robot.model.opt.iterations, robot.model.opt.ls_iterations) == (env.sys.opt.iterations,
                                                                         env.sys.opt.ls_iterations)
  victim = load_policy(env_name, env)
  key = jax.random.PRNGKey(5)
  delta = jnp.linspace(-0.3, 0.3, env.action_size)
  engine = evaluate_perturbations(key, env, victim.policy, delta[None], num_rollouts=1, horizon=HORIZON)
  # The evaluator's reset key for rollout 0 (common random numbers: split(key, M)[0]).
  start = jax.jit(env.reset)(jax.random.split(key, 1)[0])
  obs = robot.observe([_data(robot, start)], np.zeros((1, env.action_size)))[0]
  np.testing.assert_allclose(obs, np.asarray(start.obs), atol=1e-4)

  episodes = reference.run_episodes(
      robot, reference.numpy_policy(victim.params), np.asarray(delta)[None], [None], HORIZON,
      initial_states=[(np.asarray(start.pipeline_state.q), np.asarray(start.pipeline_state.qd))])
  assert int(episodes.lengths[0]) == int(engine.lengths[0, 0])
  np.testing.assert_allclose(episodes.returns[0], float(engine.returns[0, 0]), rtol=2e-3)
  np.testing.assert_allclose(episodes.mean_speed[0], float(engine.mean_speed[0, 0]), rtol=1e-2, atol=1e-3)


def _data(robot, state):
  import mujoco

  data = mujoco.MjData(robot.model)
  data.qpos[:], data.qvel[:] = np.asarray(state.pipeline_state.q), np.asarray(state.pipeline_state.qd)
  mujoco.mj_forward(robot.model, data)
  return data


def test_reference_rejects_unknown_robot():
  with pytest.raises(ValueError, match="no MuJoCo C reference for env 'reacher'"):
    reference.make_reference("reacher", "brax")


def test_quality_cli_refuses_a_robot_without_a_reference_in_one_line(capsys):
  from mjx_attack import quality

  with pytest.raises(SystemExit) as refused:
    quality.main(["--policy", "hopper", "--env", "reacher"])
  assert refused.value.code == 2 and "no MuJoCo C reference for env 'reacher'" in capsys.readouterr().err
