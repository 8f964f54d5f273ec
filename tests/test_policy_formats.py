"""Policies of any network size: Brax PPO and SAC checkpoints saved by Brax itself, and plain functions.

No MJX here: an env stand-in gives the sizes, so these run in seconds.
"""

import functools
import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import checkpoint as ppo_checkpoint
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.sac import checkpoint as sac_checkpoint
from brax.training.agents.sac import networks as sac_networks
from flax import linen

import mjx_attack
from mjx_attack.policies import LoadedPolicy, load_policy, policy_physics

OBS, ACT = 11, 3  # Brax's hopper sizes
SIZES = types.SimpleNamespace(observation_size=OBS, action_size=ACT)  # all load_policy asks of an env


def _normalizer(key):
  """Observation statistics that are not the identity, so normalization is exercised."""
  state = running_statistics.init_state(specs.Array((OBS,), jnp.float32))
  batch = jax.random.normal(key, (64, OBS)) * 2.0 + 0.5
  return running_statistics.update(state, batch)


def save_ppo_checkpoint(folder, key, *, policy_hidden=(8, 8), value_hidden=(8,), activation=linen.tanh, step=7):
  """A tiny untrained PPO policy written by Brax's own ``ppo.checkpoint.save``; returns (step folder, reference fn)."""
  factory = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=policy_hidden,
                              value_hidden_layer_sizes=value_hidden, activation=activation)
  config = ppo_checkpoint.network_config(OBS, ACT, normalize_observations=True, network_factory=factory)
  network = factory(OBS, ACT, preprocess_observations_fn=running_statistics.normalize)
  policy_key, value_key, stats_key = jax.random.split(key, 3)
  params = (_normalizer(stats_key), network.policy_network.init(policy_key), network.value_network.init(value_key))
  ppo_checkpoint.save(folder, step, params, config)
  reference = ppo_networks.make_inference_fn(network)(params[:2], deterministic=True)
  return folder / f"{step:012d}", lambda obs: reference(obs, key)[0]


def save_sac_checkpoint(folder, key, *, hidden=(8, 8), step=5):
  """A tiny untrained SAC policy written by Brax's own ``sac.checkpoint.save``; returns (step folder, reference fn)."""
  factory = functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=hidden)
  config = sac_checkpoint.network_config(OBS, ACT, normalize_observations=True, network_factory=factory)
  network = factory(OBS, ACT, preprocess_observations_fn=running_statistics.normalize)
  policy_key, stats_key = jax.random.split(key)
  params = (_normalizer(stats_key), network.policy_network.init(policy_key))  # what Brax's SAC saves
  sac_checkpoint.save(folder, step, params, config)
  reference = sac_networks.make_inference_fn(network)(params, deterministic=True)
  return folder / f"{step:012d}", lambda obs: reference(obs, key)[0]


def _observations():
  return jax.random.normal(jax.random.PRNGKey(9), (5, OBS)) * 3.0


def test_ppo_checkpoint_of_other_sizes_and_activation_loads(tmp_path):
  folder, reference = save_ppo_checkpoint(tmp_path / "ppo", jax.random.PRNGKey(0))
  victim = load_policy(tmp_path / "ppo", SIZES)  # the parent: the newest step is taken
  assert victim.algorithm == "ppo" and victim.path == folder
  assert (victim.observation_size, victim.action_size) == (OBS, ACT)
  assert victim.params[1]["params"]["hidden_0"]["kernel"].shape == (OBS, 8)  # the checkpoint's sizes, not ours
  obs = _observations()
  actions = jax.vmap(victim.policy)(obs)
  np.testing.assert_allclose(actions, jax.vmap(reference)(obs), rtol=1e-6, atol=1e-6)
  assert actions.shape == (5, ACT) and bool(jnp.all(jnp.abs(actions) <= 1))


def test_sac_checkpoint_loads(tmp_path):
  folder, reference = save_sac_checkpoint(tmp_path / "sac", jax.random.PRNGKey(1))
  victim = load_policy(folder, SIZES)
  assert victim.algorithm == "sac" and victim.path == folder and len(victim.params) == 2
  obs = _observations()
  np.testing.assert_allclose(jax.vmap(victim.policy)(obs), jax.vmap(reference)(obs), rtol=1e-6, atol=1e-6)
  with pytest.raises(ValueError, match="is for observations of size 11 and 3 actions, but the env has 11 and 4"):
    load_policy(folder, types.SimpleNamespace(observation_size=OBS, action_size=4))


def test_bad_sac_config_and_missing_configs_are_clear_errors(tmp_path):
  folder, _ = save_sac_checkpoint(tmp_path / "sac", jax.random.PRNGKey(1))
  (folder / "sac_network_config.json").write_text("{truncated")
  with pytest.raises(ValueError, match="corrupt policy checkpoint .*bad sac_network_config.json"):
    load_policy(folder)
  (tmp_path / "empty").mkdir()
  with pytest.raises(ValueError, match="not a Brax PPO checkpoint.*nor a Brax SAC checkpoint"):
    load_policy(tmp_path / "empty")


def test_policy_function_is_wrapped_and_checked_by_shape():
  gains = jnp.linspace(-0.5, 0.5, OBS * ACT).reshape(OBS, ACT)

  def policy(obs):
    return jnp.tanh(obs @ gains)

  victim = load_policy(policy, SIZES)
  assert isinstance(victim, LoadedPolicy) and victim.algorithm == "function"
  assert victim.params is None and victim.path is None and victim.metadata == {}
  assert load_policy(victim, SIZES) is victim
  np.testing.assert_array_equal(victim.policy(jnp.ones(OBS)), policy(jnp.ones(OBS)))
  with pytest.raises(ValueError, match="a policy function needs env="):
    load_policy(policy)
  with pytest.raises(ValueError, match=r"policy returns actions of shape \(4,\), but the env has 3 actuators"):
    load_policy(lambda obs: jnp.zeros(4), SIZES)
  with pytest.raises(ValueError, match="policy cannot take this env's observation of size 11"):
    load_policy(lambda obs: obs.reshape(2, 2)[0], SIZES)


def test_policy_physics_comes_from_the_metadata(tmp_path):
  folder, _ = save_ppo_checkpoint(tmp_path / "ppo", jax.random.PRNGKey(0))
  assert policy_physics(tmp_path / "ppo") == "brax"  # no metadata: policies trained before it named physics
  assert mjx_attack.policy_physics("ant") == "newton4"  # the README's library example attacks it in that
  (tmp_path / "ppo" / "metadata.json").write_text(json.dumps({"physics": "newton4"}))
  assert policy_physics(tmp_path / "ppo") == "newton4"
  (tmp_path / "ppo" / "metadata.json").write_text(json.dumps({"physics": "newton4", "policy_physics": "converged"}))
  assert policy_physics(tmp_path / "ppo") == "converged"
  assert load_policy(tmp_path / "ppo", SIZES).metadata["policy_physics"] == "converged"
  (tmp_path / "ppo" / "metadata.json").write_text(json.dumps({"physics": 4}))
  with pytest.raises(ValueError, match="names its physics as 4"):
    policy_physics(tmp_path / "ppo")
  (tmp_path / "ppo" / "metadata.json").write_text("[1, 2]")
  with pytest.raises(ValueError, match="corrupt policy metadata .*expected a JSON object"):
    policy_physics(tmp_path / "ppo")
