"""Trains a victim policy with Brax PPO on the project's own MJX robots, and chooses its checkpoint honestly.

    python -m mjx_attack.train --env ant --seed 1 --out policies/ant/seed1
    python -m mjx_attack.train --from-metadata policies/ant/seed0/metadata.json --out /tmp/again

* :mod:`~mjx_attack.train.recipe`: what determines a policy (PPO settings, physics, training-only reward
  changes, seed, start, fine-tune), as its ``metadata.json`` stores it; each robot's default is its record's
  (:mod:`mjx_attack.robots`).
* :mod:`~mjx_attack.train.ppo`: the PPO phases of a recipe (critic warm-up, training, fine-tune), in MJX's
  JAX implementation, every evaluation's params kept as a candidate; a defense wrapped around them.
* :mod:`~mjx_attack.train.selection`: every candidate scored on the same selection rollouts, the highest
  reach-T fraction among those fast enough chosen, only the pick re-scored on fresh rollouts.
* :mod:`~mjx_attack.train.log`: the evaluations as JSON lines, which a stopped run is finished from.
* :mod:`~mjx_attack.train.cli`: the command line.

The folder gets the Brax PPO checkpoint, ``metadata.json`` (the whole recipe, the run's record, provenance)
and ``quality.json`` (the selection table, the fresh score and the robot's bar against it).
"""

from mjx_attack.train.cli import build_parser, main, recipe_from_args
from mjx_attack.train.ppo import Defense, frozen_policy_networks, train
from mjx_attack.train.recipe import TRAINING_IMPL, FineTune, PPOConfig, Recipe, default_recipe, robot_defaults
from mjx_attack.train.selection import ScoringConfig, choose_and_save, choose_from_candidates, steady_rate

__all__ = ["TRAINING_IMPL", "Defense", "FineTune", "PPOConfig", "Recipe", "ScoringConfig",
           "build_parser", "choose_and_save", "choose_from_candidates", "default_recipe", "frozen_policy_networks",
           "main", "recipe_from_args", "robot_defaults", "steady_rate", "train"]
