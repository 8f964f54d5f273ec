"""Victim training: the recipe the CLI builds, and one tiny PPO run end to end (slow)."""

import dataclasses
import json

import pytest

from mjx_attack import train
from mjx_attack.presets import PRESETS
from mjx_attack.robots import ROBOTS, TRAIN_REWARD_OVERRIDES, QualityBar

TINY_PPO = PRESETS["cpu"].harden.ppo


def _recipe(*argv):
  return train.recipe_from_args(train.build_parser().parse_args(list(argv)))


def test_cli_flags_become_the_recorded_recipe():
  recipe = _recipe("--env", "ant", "--init-from", "ant", "--physics", "newton4", "--train-healthy-z", "0.2", "0.9",
                   "--train-reset-noise", "0.2", "--train-healthy-reward", "4", "--steps", "3300000",
                   "--num-evals", "6", "--discounting", "0.99", "--learning-rate", "1e-4",
                   "--episode-length", "100", "--critic-warmup-steps", "1000000", "--critic-warmup-learning-rate", "1e-3",
                   "--clipping-epsilon", "0.2", "--max-grad-norm", "0.5")
  assert (recipe.ppo.clipping_epsilon, recipe.ppo.max_grad_norm) == (0.2, 0.5)
  assert (recipe.critic_warmup_steps, recipe.critic_warmup_learning_rate) == (1_000_000, 1e-3)
  assert (recipe.physics, recipe.policy_physics, recipe.init_from) == ("newton4", "newton4", "ant")
  assert (recipe.ppo.num_timesteps, recipe.ppo.num_evals, recipe.ppo.discounting) == (3_300_000, 6, 0.99)
  assert (recipe.ppo.learning_rate, recipe.ppo.episode_length) == (1e-4, 100)
  assert recipe.train_reward_overrides == {**TRAIN_REWARD_OVERRIDES, "healthy_z_range": (0.2, 0.9),
                                           "reset_noise_scale": 0.2, "healthy_reward": 4.0}
  # metadata.json round-trips to the same recipe (how --from-metadata retrains a shipped policy)
  assert train.Recipe.from_metadata(json.loads(json.dumps(recipe.to_json()))) == recipe
  finetuned = _recipe("--env", "ant", "--finetune-physics", "newton4", "--finetune-steps", "1000")
  assert (finetuned.physics, finetuned.policy_physics) == ("brax", "newton4")
  native = _recipe("--env", "ant", "--physics", "native", "--finetune-physics", "native", "--finetune-steps", "1000")
  assert (native.physics, native.policy_physics) == ("native", "native")


@pytest.mark.committed_data
def test_every_shipped_policy_is_retrained_from_its_metadata_alone():
  """``train --from-metadata policies/<env>/seed<n>/metadata.json``: the recipe it records, and its start."""
  from mjx_attack.policies import SHIPPED_POLICIES_DIR, resolve_policy_path, shipped_policy_names

  for name in shipped_policy_names():
    metadata_file = resolve_policy_path(name) / "metadata.json"
    recipe = _recipe("--from-metadata", str(metadata_file))
    metadata = json.loads(metadata_file.read_text())
    assert (recipe.env, recipe.seed, recipe.ppo.num_timesteps) == (
        metadata["env"], metadata["seed"], metadata["ppo_config"]["num_timesteps"]), name
    assert recipe.ppo.discounting == metadata["ppo_config"]["discounting"], name
    if recipe.init_from is not None:  # a fine-tune starts from a policy committed in this repository
      assert not recipe.init_from.startswith("/"), (name, recipe.init_from)  # works from any checkout
      start = resolve_policy_path(recipe.init_from)
      assert start.is_dir() and SHIPPED_POLICIES_DIR.parent in start.resolve().parents, (name, recipe.init_from)


BRAX_ROBOTS = ("hopper", "walker2d", "halfcheetah")


@pytest.mark.parametrize("env_name", BRAX_ROBOTS)
def test_a_brax_robot_trains_in_its_native_physics_with_brax_reward(env_name):
  """Brax's robots train as Brax trains them: the MJCF's solver options and Brax's reward, unchanged."""
  from mjx_attack.envs import brax_robots

  recipe = _recipe("--env", env_name)
  assert (recipe.physics, recipe.policy_physics, recipe.train_reward_overrides) == ("native", "native", {})
  assert "contact_cost_weight" not in brax_robots.reward_arguments(brax_robots.ROBOTS[env_name])
  defaults = ROBOTS[env_name].training
  assert recipe.ppo == defaults.ppo and train.robot_defaults(env_name) is defaults
  # PPO's shapes hold: every minibatch is whole and the envs split the batch evenly (Brax refuses otherwise)
  ppo = recipe.ppo
  assert (ppo.batch_size * ppo.num_minibatches) % ppo.num_envs == 0 and ppo.episode_length == 1000
  # a Recipe built without physics or overrides takes the robot's too (as mjx_attack.harden builds one)
  bare = train.Recipe(env=env_name, seed=3, ppo=ppo)
  assert (bare.physics, bare.train_reward_overrides) == ("native", {})
  assert train.Recipe.from_metadata(json.loads(json.dumps(recipe.to_json()))) == recipe


def test_the_paper_robots_keep_their_recipe():
  """Ant and Humanoid as before the table: Brax's solve, no contact term in training, their speed floors."""
  for env_name, floor, steps in (("ant", 1.5, 50_000_000), ("humanoid", 1.0, 30_000_000)):
    recipe = _recipe("--env", env_name)
    assert (recipe.physics, recipe.train_reward_overrides) == ("brax", {"contact_cost_weight": 0.0})
    assert ROBOTS[env_name].training.bar.speed == floor and recipe.ppo.num_timesteps == steps
  # a metadata.json from before overrides were recorded still reads as the paper robots' training reward
  old = {key: value for key, value in train.default_recipe("ant").to_json().items() if key != "train_reward_overrides"}
  assert train.Recipe.from_metadata(old).train_reward_overrides == {"contact_cost_weight": 0.0}


def test_quality_bars_follow_their_reference():
  """The bars: reach T >= 95 % where the robot can fall; return = CleanRL's PPO mean on Gymnasium v4, speed the
  one a 1000-step episode needs to score it (Hopper and Walker2d earn a bonus of 1 a step for standing)."""
  cleanrl = {"hopper": 2382.86, "walker2d": 2287.95, "halfcheetah": 1442.64}
  bonus = {"hopper": 1.0, "walker2d": 1.0, "halfcheetah": 0.0}
  for env_name, reference_return in cleanrl.items():
    bar = ROBOTS[env_name].training.bar
    assert bar.mean_return == reference_return and str(reference_return) in bar.reference
    assert bar.speed == pytest.approx((reference_return - 1000 * bonus[env_name]) / 1000, abs=0.005)
  assert ROBOTS["hopper"].training.bar.reach_horizon == ROBOTS["walker2d"].training.bar.reach_horizon == 0.95
  assert ROBOTS["halfcheetah"].training.bar.reach_horizon is None  # it cannot fall


def test_quality_bar_check_compares_each_target():
  bar = QualityBar(reach_horizon=0.95, speed=1.38, mean_return=2382.86)
  score = {"fraction_reaching_horizon": 0.96, "mean_forward_speed_m_per_s": 1.5, "mean_return": 2300.0}
  verdict = bar.check(score)
  assert not verdict["passed"]
  assert {name: check["met"] for name, check in verdict["checks"].items()} == {
      "fraction_reaching_horizon": True, "mean_forward_speed_m_per_s": True, "mean_return": False}
  assert verdict["checks"]["mean_return"] == {"measured": 2300.0, "needed": 2382.86, "met": False}
  assert bar.check({**score, "mean_return": 2382.86})["passed"]  # the reference itself meets it
  no_fall = QualityBar(reach_horizon=None, speed=1.44).check({**score, "fraction_reaching_horizon": 0.0})
  assert no_fall["passed"] and set(no_fall["checks"]) == {"mean_forward_speed_m_per_s"}
  with pytest.raises(ValueError, match="reach_horizon must be in"):
    QualityBar(reach_horizon=95, speed=1.0)


def test_a_robot_without_training_defaults_is_refused():
  with pytest.raises(ValueError, match="no training defaults for env 'reacher'; there are for ant, humanoid"):
    train.Recipe(env="reacher", seed=0, ppo=ROBOTS["ant"].training.ppo)


@pytest.mark.parametrize("argv,message", [
    (["--env", "ant", "--train-healthy-z", "0.9", "0.2"], "needs LOW < HIGH"),
    (["--env", "ant", "--finetune-physics", "newton4"], "go together"),
    (["--env", "ant", "--steps", "0"], "--steps must be >= 1"),
    (["--env", "ant", "--num-evals", "1"], "--num-evals must be >= 2"),
    (["--env", "ant", "--discounting", "1.5"], "--discounting must be in (0, 1]"),
    (["--env", "ant", "--learning-rate", "0"], "--learning-rate must be > 0"),
    (["--env", "ant", "--episode-length", "0"], "--episode-length must be >= 1"),
    (["--env", "ant", "--clipping-epsilon", "1"], "--clipping-epsilon must be in (0, 1)"),
    (["--env", "ant", "--max-grad-norm", "0"], "--max-grad-norm must be > 0"),
    (["--env", "ant", "--train-reset-noise", "-0.1"], "--train-reset-noise must be >= 0"),
    (["--env", "ant", "--train-healthy-reward", "-1"], "--train-healthy-reward must be >= 0"),
    (["--steps", "10"], "give --env or --from-metadata"),
    (["--env", "reacher"], "--env: no training defaults for 'reacher'; choose one of ant, humanoid, hopper"),
    (["--env", "hopper", "--physics", "fast"], "--physics: unknown physics 'fast'; choose one of brax"),
    (["--env", "ant", "--finetune-physics", "fast", "--finetune-steps", "10"], "--finetune-physics: unknown physics"),
    (["--env", "ant", "--critic-warmup-steps", "1000"], "needs --init-from"),
    (["--env", "ant", "--init-from", "ant", "--critic-warmup-steps", "0"], "must be >= 1"),
    (["--env", "ant", "--init-from", "ant", "--critic-warmup-learning-rate", "1e-3"], "goes with --critic-warmup-steps"),
    (["--env", "ant", "--init-from", "ant", "--critic-warmup-steps", "9", "--critic-warmup-learning-rate", "0"],
     "must be > 0"),
])
def test_bad_recipe_flags_are_refused(capsys, argv, message):
  from mjx_attack.cli import UsageError

  with pytest.raises(UsageError) as info:
    _recipe(*argv)
  assert message in str(info.value)
  assert train.main(list(argv)) == 2  # the CLI: one line, exit 2
  error = capsys.readouterr().err.strip()
  assert message in error and "\n" not in error


def test_frozen_policy_networks_train_only_the_value_function():
  """The critic warm-up's networks: PPO's loss reaches the value params, never the policy's."""
  import jax
  import jax.numpy as jnp
  from brax.training.acme import running_statistics, specs

  networks = train.frozen_policy_networks(5, 3, preprocess_observations_fn=running_statistics.normalize)
  normalizer = running_statistics.init_state(specs.Array((5,), jnp.float32))
  policy, value = networks.policy_network.init(jax.random.PRNGKey(0)), networks.value_network.init(jax.random.PRNGKey(1))
  obs = jnp.linspace(-1.0, 1.0, 10).reshape(2, 5)

  def loss(policy, value):
    return jnp.sum(networks.policy_network.apply(normalizer, policy, obs) ** 2) + jnp.sum(
        networks.value_network.apply(normalizer, value, obs) ** 2)

  policy_grad, value_grad = jax.grad(loss, argnums=(0, 1))(policy, value)
  assert all(not jnp.any(g) for g in jax.tree.leaves(policy_grad))
  assert any(jnp.any(g) for g in jax.tree.leaves(value_grad))
  # the forward pass is the plain network's
  from brax.training.agents.ppo import networks as ppo_networks
  reference = ppo_networks.make_ppo_networks(5, 3, preprocess_observations_fn=running_statistics.normalize)
  assert jnp.array_equal(networks.policy_network.apply(normalizer, policy, obs),
                         reference.policy_network.apply(normalizer, policy, obs))


@pytest.mark.slow
def test_tiny_training_with_relative_paths_saves_a_loadable_policy_and_its_candidates(tmp_path, monkeypatch):
  import jax
  import numpy as np

  from mjx_attack.envs import make_env
  from mjx_attack.policies import load_policy

  recipe = dataclasses.replace(train.default_recipe("ant"), ppo=TINY_PPO)
  (tmp_path / "metadata.json").write_text(json.dumps(recipe.to_json()))
  monkeypatch.chdir(tmp_path)  # orbax saves only to absolute paths: relative ones must be resolved first
  # from the shipped Ant, saved without its value net: PPO fine-tunes it with a fresh one
  assert train.main(["--from-metadata", "metadata.json", "--init-from", "ant", "--train-healthy-z", "0.2", "0.9",
                     "--critic-warmup-steps", "400", "--critic-warmup-learning-rate", "1e-3", "--out", "victim",
                     "--candidates-dir", "candidates", "--rollouts-per-batch", "4", "--fresh-batches", "1",
                     "--horizon", "20"]) == 0
  metadata = json.loads((tmp_path / "victim" / "metadata.json").read_text())
  quality = json.loads((tmp_path / "victim" / "quality.json").read_text())
  assert metadata["train_reward_overrides"]["healthy_z_range"] == [0.2, 0.9] and metadata["physics"] == "brax"
  assert metadata["init_from"] == "ant" and metadata["init_value_function"].startswith("fresh")
  warmup = metadata["critic_warmup"]
  assert warmup["steps"] >= 400 and warmup["policy"] == "frozen" and metadata["critic_warmup_steps"] == 400
  assert warmup["learning_rate"] == 1e-3 and metadata["ppo_config"]["learning_rate"] == TINY_PPO.learning_rate
  assert [e["phase"] for e in metadata["evaluations"]][:2] == ["critic-warmup"] * 2
  assert min(e["step"] for e in metadata["evaluations"] if e["phase"] == "brax") == warmup["steps"]
  # the warm-up left the policy as it came: the first candidate (that phase's output) has the shipped policy
  from brax.training.agents.ppo import checkpoint as ppo_checkpoint
  start = ppo_checkpoint.load(str(tmp_path / "candidates" / f"{warmup['steps']:012d}"))
  shipped = load_policy("ant", make_env("ant")).params
  assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(start[1]), jax.tree.leaves(shipped[1])))
  assert quality["selection"]["chosen_step"] in quality["selection"]["steps"]
  assert quality["training_physics"]["num_rollouts"] == 4 and quality["physics"] == "brax"
  assert len([p for p in (tmp_path / "candidates").iterdir() if p.is_dir()]) == len(quality["selection"]["steps"])
  # every evaluation also went to the candidates' JSON-lines log, the same records as the metadata's
  from mjx_attack.train.log import read_evaluations

  assert read_evaluations(tmp_path / "candidates" / "evaluations.jsonl", "ant", 0) == metadata["evaluations"]
  load_policy(tmp_path / "victim", make_env("ant"))
  assert not (tmp_path / "victim.partial").exists()


@pytest.mark.slow
def test_tiny_hopper_training_records_its_native_physics_and_its_bar(tmp_path):
  """A Brax robot end to end: trained and scored in its native solve, quality.json holds the bar's verdict."""
  from mjx_attack.envs import make_env
  from mjx_attack.policies import load_policy, policy_physics

  recipe = dataclasses.replace(train.default_recipe("hopper"), ppo=TINY_PPO)
  (tmp_path / "metadata.json").write_text(json.dumps(recipe.to_json()))
  assert train.main(["--from-metadata", str(tmp_path / "metadata.json"), "--out", str(tmp_path / "victim"),
                     "--rollouts-per-batch", "4", "--fresh-batches", "1", "--horizon", "20"]) == 0
  metadata = json.loads((tmp_path / "victim" / "metadata.json").read_text())
  quality = json.loads((tmp_path / "victim" / "quality.json").read_text())
  assert (metadata["physics"], metadata["policy_physics"], metadata["train_reward_overrides"]) == ("native", "native", {})
  assert policy_physics(tmp_path / "victim") == "native" and quality["physics"] == "native"
  bar = quality["bar"]
  assert (bar["reach_horizon"], bar["speed"], bar["mean_return"]) == (0.95, 1.38, 2382.86)
  fresh = quality["training_physics"]
  # 20-step episodes of an untrained hopper score far below the bar's return: the verdict says so
  assert bar["checks"]["mean_return"] == {"measured": fresh["mean_return"], "needed": 2382.86, "met": False}
  assert not bar["passed"]
  load_policy(tmp_path / "victim", make_env("hopper", physics="native"))


def test_a_stopped_run_is_finished_from_its_candidates_and_log(tmp_path):
  """``train --choose-from``: a run killed after saving its candidates is chosen, scored and saved later."""
  import jax

  from mjx_attack.envs import make_env
  from mjx_attack.policies import load_policy, save_random_checkpoint

  env = make_env("ant")
  for step, seed in ((1000, 1), (2000, 2)):  # two "candidates" of different params
    path = save_random_checkpoint(tmp_path / "candidates", jax.random.PRNGKey(seed), env, (32,) * 4)  # PPO's
    path.rename(tmp_path / "candidates" / f"{step:012d}")
  log = tmp_path / "evaluations.jsonl"
  records = [{"env": "ant", "seed": 0, "phase": "brax", "step": 0, "eval_episode_reward": -12.0, "elapsed_s": 38.1},
             {"env": "ant", "seed": 3, "phase": "brax", "step": 1000, "eval_episode_reward": 99.0,
              "elapsed_s": 40.0},  # another run's line
             {"env": "ant", "seed": 0, "phase": "brax", "step": 1000, "eval_episode_reward": 154.4, "elapsed_s": 87.5},
             {"env": "ant", "seed": 0, "phase": "brax", "step": 2000, "eval_episode_reward": 816.6, "elapsed_s": 123.3,
              "training_v_loss": 12.5}]
  log.write_text("".join(json.dumps(record) + "\n" for record in records))
  assert train.main(["--env", "ant", "--choose-from", str(tmp_path / "candidates"), "--train-log", str(log),
                     "--out", str(tmp_path / "victim"), "--rollouts-per-batch", "4", "--fresh-batches", "1",
                     "--selection-batches", "2",
                     "--horizon", "20", "--trained-on", "NVIDIA H100 80GB HBM3", "abc123"]) == 0
  metadata = json.loads((tmp_path / "victim" / "metadata.json").read_text())
  assert metadata["training_run"] == {"device_kind": "NVIDIA H100 80GB HBM3", "commit": "abc123"}
  quality = json.loads((tmp_path / "victim" / "quality.json").read_text())
  assert [e["step"] for e in metadata["evaluations"]] == [0, 1000, 2000]
  assert metadata["evaluations"][-1]["training_v_loss"] == 12.5 and "training_v_loss" not in metadata["evaluations"][0]
  assert metadata["train_wall_clock_s"] == 123.3 and "stopped" in metadata["train_wall_clock_note"]
  assert metadata["train_env_steps_per_s"] == pytest.approx(2000 / 123.3)  # the steps it reached, not the recipe's
  assert quality["selection"]["steps"] == [1000, 2000] and quality["training_physics"]["num_rollouts"] == 4
  assert [score["num_rollouts"] for score in quality["selection"]["scores"]] == [8, 8]  # 2 selection batches
  chosen = quality["selection"]["chosen_step"]
  assert [p.name for p in (tmp_path / "victim").iterdir() if p.is_dir()] == [f"{chosen:012d}"]
  load_policy(tmp_path / "victim", env)
  # a log without this run's lines is refused with one line, nothing is written
  assert train.main(["--env", "ant", "--seed", "5", "--choose-from", str(tmp_path / "candidates"), "--train-log",
                     str(log), "--out", str(tmp_path / "other")]) == 2
  assert not (tmp_path / "other").exists()
