"""The shipped policies load by name, carry their metadata and meet their quality targets; they walk;
bad checkpoints give clear errors."""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_attack.envs import ENV_PHYSICS_NAMES, make_env
from mjx_attack.policies import SHIPPED_POLICIES_DIR, load_policy, resolve_policy_path, shipped_policy_names
from mjx_attack.reference import numpy_policy
from mjx_attack.robots import ROBOTS, robot_names

# Each robot's bar (its record's, mjx_attack.robots) on fresh unattacked episodes in the training physics: reach T in
# >= 95 % where the robot can fall, its speed floor (the one checkpoint selection used), and for Brax's robots
# a reference return. Issue "Victims worth attacking" adds, for the robots with a MuJoCo C reference, >= 90 %
# in MuJoCo C with a converged solve.
CONVERGED_TARGET = 0.90
FRESH_ROLLOUTS = 1000
SHIPPED_BRAX_ROBOTS: tuple[str, ...] = ("hopper", "walker2d", "halfcheetah")  # Brax's robots with a shipped victim


@pytest.mark.committed_data
def test_every_shipped_policy_loads_by_name_with_its_metadata():
  names = shipped_policy_names()
  # Issue "Victims worth attacking": three independently trained seeds per paper robot; Brax's robots seed 0.
  assert set(names) >= {f"{robot}/seed{seed}" for robot in ("ant", "humanoid") for seed in (0, 1, 2)}, names
  assert set(names) >= {f"{robot}/seed0" for robot in SHIPPED_BRAX_ROBOTS}, names
  assert resolve_policy_path("ant") == resolve_policy_path("ant/seed0")
  for name in names:
    env_name, seed = name.split("/")
    victim = load_policy(name)  # no env: checks the checkpoint alone, no MJX compile
    metadata = victim.metadata
    assert metadata["env"] == env_name and metadata["seed"] == int(seed.removeprefix("seed")), name
    assert metadata["device"]["backend"] and metadata["versions"]["brax"] and metadata["commit"], name
    assert metadata["train_wall_clock_s"] > 0 and metadata["ppo_config"]["num_timesteps"] > 0, name
    assert metadata.get("policy_physics", metadata.get("physics")) in ENV_PHYSICS_NAMES, name
    assert (resolve_policy_path(name) / "quality.json").is_file(), name


@pytest.mark.committed_data
def test_candidate_policies_load_and_record_how_they_were_made_and_scored():
  """``policies/candidates/``: trained victims that are not (yet) shipped seeds, loaded by path."""
  folders = sorted((SHIPPED_POLICIES_DIR / "candidates").iterdir())
  assert folders
  for folder in folders:
    victim = load_policy(folder)
    metadata, quality = victim.metadata, json.loads((folder / "quality.json").read_text())
    assert metadata["commit"] and metadata["commit_note"] and metadata["policy_physics"] == quality["physics"]
    assert quality["training_physics"]["num_rollouts"] >= FRESH_ROLLOUTS
    assert quality["mujoco_c"]["converged"]["num_rollouts"] >= FRESH_ROLLOUTS


def _quality(name: str) -> dict:
  return json.loads((resolve_policy_path(name) / "quality.json").read_text())


@pytest.mark.committed_data
@pytest.mark.parametrize("name", shipped_policy_names())
def test_shipped_policy_meets_its_targets_on_fresh_rollouts(name):
  quality = _quality(name)
  env_name = name.split("/")[0]
  has_reference = env_name in robot_names("mujoco_c_reference")
  assert "training_physics" in quality and (not has_reference or "converged" in quality.get("mujoco_c", {})), (
      f"{name}: quality.json lacks the fresh or the converged MuJoCo C score "
      "(python -m mjx_attack.quality --policy NAME --physics converged <its training physics> --write)")
  training, bar = quality["training_physics"], ROBOTS[env_name].training.bar
  assert training["num_rollouts"] >= FRESH_ROLLOUTS and training["horizon"] == 1000
  assert training["fraction_reaching_horizon"] >= (bar.reach_horizon or 1.0), training  # no fall: all reach T
  assert training["mean_return"] >= (bar.mean_return if bar.mean_return is not None else -np.inf), training
  scores = [training]
  if has_reference:
    converged = quality["mujoco_c"]["converged"]
    assert converged["num_rollouts"] >= FRESH_ROLLOUTS
    assert converged["fraction_reaching_horizon"] >= CONVERGED_TARGET, converged
    scores.append(converged)
  for score in scores:
    assert score["mean_forward_speed_m_per_s"] >= ROBOTS[env_name].training.bar.speed, score
    low, high = score["fraction_reaching_horizon_wilson95"]
    assert low <= score["fraction_reaching_horizon"] <= high
  if "bar" in quality:  # written by train: the bar it was held to is the robot's bar in the code now
    assert {key: quality["bar"][key] for key in ("reach_horizon", "speed", "mean_return")} == {
        "reach_horizon": bar.reach_horizon, "speed": bar.speed, "mean_return": bar.mean_return}
    assert quality["bar"]["passed"], quality["bar"]


def test_shipped_ant_policy_loads_and_walks(ant_env):
  victim = load_policy("ant", ant_env)
  assert (victim.observation_size, victim.action_size) == (27, 8)
  assert victim.metadata["env"] == "ant"
  from mjx_attack.fitness import make_fitness

  evaluation = jax.jit(make_fitness(ant_env, victim.policy, num_rollouts=2, horizon=40))(
      jax.random.PRNGKey(0), jnp.zeros((1, 8)))
  assert float(np.mean(evaluation.mean_speed)) > 0.3  # it moves forward, unlike an untrained net
  assert not bool(jnp.any(evaluation.diverged))


@pytest.mark.slow  # a Humanoid compile (~1 min on CI); its checkpoint and metadata load in the fast test above
def test_shipped_humanoid_policy_loads_and_walks():
  env = make_env("humanoid")
  victim = load_policy("humanoid", env)
  assert (victim.observation_size, victim.action_size) == (244, 17)
  assert victim.metadata["env"] == "humanoid"
  from mjx_attack.fitness import make_fitness

  evaluation = jax.jit(make_fitness(env, victim.policy, num_rollouts=2, horizon=30))(
      jax.random.PRNGKey(0), jnp.zeros((1, 17)))
  assert not bool(jnp.any(evaluation.fell)) and not bool(jnp.any(evaluation.diverged))
  assert float(np.mean(evaluation.mean_speed)) > 0.2


def test_numpy_policy_matches_the_jax_policy(ant_env):
  victim = load_policy("ant", ant_env)
  obs = np.random.default_rng(0).normal(size=27)
  np.testing.assert_allclose(numpy_policy(victim.params)(obs), victim.policy(jnp.asarray(obs)),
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


def test_a_policy_fingerprint_names_its_weights_not_its_folder(tmp_path):
  seed0 = load_policy("ant/seed0")
  copied = shutil.copytree(resolve_policy_path("ant/seed0"), tmp_path / "renamed")
  assert load_policy(copied).fingerprint == seed0.fingerprint  # the same weights under another name
  assert len(seed0.fingerprint) == 64 and load_policy("ant/seed1").fingerprint != seed0.fingerprint
  leaves, tree = jax.tree.flatten(seed0.params)
  leaves[-1] = np.asarray(leaves[-1]).copy()
  leaves[-1].flat[0] = np.nextafter(leaves[-1].flat[0], np.inf)  # one weight moved by one ulp
  assert dataclasses.replace(seed0, params=jax.tree.unflatten(tree, leaves)).fingerprint != seed0.fingerprint
  assert dataclasses.replace(seed0, params=None, algorithm="function").fingerprint is None
