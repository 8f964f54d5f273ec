"""The SB3 victims' training (``mjx_attack.train.sb3``): each recipe trains, checkpoints what its algorithm needs,
and ships a policy the attack loads as SB3's own ``predict`` would act."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("gymnasium")

from mjx_attack.external_policies import load_external  # noqa: E402
from mjx_attack.train import sb3  # noqa: E402


def test_unknown_env_is_one_line():
  with pytest.raises(SystemExit, match=r"no training recipe for 'Walker2d-v5'; known: Hopper-v5, HalfCheetah-v5"):
    sb3.recipe_for("Walker2d-v5")


def test_recipes_name_their_algorithm_and_published_score():
  for env_id, recipe in sb3.RECIPES.items():
    assert recipe.algorithm in sb3._ALGORITHM_KEYS, env_id
    assert set(recipe.hyperparameters) - {"normalize", "n_envs", "policy", "n_timesteps", "policy_kwargs"} \
        <= set(sb3._ALGORITHM_KEYS[recipe.algorithm]), env_id
    assert recipe.published["mean_reward"] > 0 and recipe.published["eval_timesteps"] == 150_000


@pytest.mark.parametrize("env_id, files", [("HalfCheetah-v5", {"model.zip", "training.json"}),
                                           ("Hopper-v5", {"model.zip", "training.json", "vecnormalize.pkl"})])
def test_a_short_run_ships_a_loadable_victim(tmp_path, env_id, files):
  """512 steps: PPO's first update (n_steps 512), SAC's random warm-up; the checkpoint holds exactly what the
  recipe's algorithm needs and loads as the attack loads it."""
  from stable_baselines3 import PPO, SAC

  sb3.train(env_id, 512, tmp_path, seed=0, checkpoint_every=10**9)
  assert {p.name for p in tmp_path.iterdir()} == files
  training = json.loads((tmp_path / "training.json").read_text())
  recipe = sb3.RECIPES[env_id]
  assert (training["algorithm"], training["timesteps_reached"], training["finished"]) == (recipe.algorithm, 512, True)
  loaded = load_external(f"sb3:{tmp_path / 'model.zip'}")
  model = {"PPO": PPO, "SAC": SAC}[recipe.algorithm].load(tmp_path / "model.zip", device="cpu")
  obs = np.random.default_rng(0).normal(size=(16, loaded.observation_size)).astype(np.float32)
  if recipe.hyperparameters["normalize"]:
    from mjx_attack.policy_sb3 import read_normalization

    normalization = read_normalization(tmp_path / "vecnormalize.pkl")
    expected = model.predict(np.asarray(normalization.apply(obs)), deterministic=True)[0]
  else:
    expected = model.predict(obs, deterministic=True)[0]
  np.testing.assert_allclose(np.stack([loaded.policy(o) for o in obs]), expected, atol=1e-5)
