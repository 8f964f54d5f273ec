"""The shipped policy loads and walks; bad checkpoints give clear errors."""

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import cpu_baseline
from mjx_attack.envs import make_env
from mjx_attack.policies import load_policy


def test_shipped_ant_policy_loads_and_walks(ant_env):
  victim = load_policy("ant", ant_env)
  assert (victim.observation_size, victim.action_size) == (27, 8)
  assert victim.metadata["env"] == "ant"
  from mjx_attack.evaluate import make_fitness

  evaluation = jax.jit(make_fitness(ant_env, victim.policy, num_rollouts=2, horizon=40))(
      jax.random.PRNGKey(0), jnp.zeros((1, 8)))
  assert float(np.mean(evaluation.mean_speed)) > 0.3  # it moves forward, unlike an untrained net
  assert not bool(jnp.any(evaluation.diverged))


def test_shipped_humanoid_policy_loads_and_walks():
  env = make_env("humanoid")
  victim = load_policy("humanoid", env)
  assert (victim.observation_size, victim.action_size) == (244, 17)
  assert victim.metadata["env"] == "humanoid"
  from mjx_attack.evaluate import make_fitness

  evaluation = jax.jit(make_fitness(env, victim.policy, num_rollouts=2, horizon=30))(
      jax.random.PRNGKey(0), jnp.zeros((1, 17)))
  assert not bool(jnp.any(evaluation.fell)) and not bool(jnp.any(evaluation.diverged))
  assert float(np.mean(evaluation.mean_speed)) > 0.2


def test_numpy_policy_matches_the_jax_policy(ant_env):
  victim = load_policy("ant", ant_env)
  obs = np.random.default_rng(0).normal(size=27)
  np.testing.assert_allclose(cpu_baseline.numpy_policy(victim.params)(obs), victim.policy(jnp.asarray(obs)),
                             atol=1e-5)


def test_checkpoint_errors(tmp_path, ant_env):
  with pytest.raises(FileNotFoundError, match="not found"):
    load_policy(tmp_path / "nope")
  (tmp_path / "empty").mkdir()
  with pytest.raises(ValueError, match="not a Brax PPO checkpoint"):
    load_policy(tmp_path / "empty")
  with pytest.raises(ValueError, match="observations of size 27 and 8 actions, but the env has 244 and 17"):
    load_policy("ant", make_env("humanoid"))
  corrupt = tmp_path / "corrupt"
  shutil.copytree(load_policy("ant").path, corrupt)
  for data in (corrupt / "ocdbt.process_0" / "d").iterdir():
    data.write_bytes(b"garbage")
  with pytest.raises(ValueError, match="corrupt policy checkpoint"):
    load_policy(corrupt, ant_env)
  (corrupt / "ppo_network_config.json").write_text("{not json")
  with pytest.raises(ValueError, match="bad ppo_network_config.json"):
    load_policy(corrupt, ant_env)
