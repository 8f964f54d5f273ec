"""The training CLI: ``python -m mjx_attack.train``; its flags build a :class:`~mjx_attack.train.Recipe`."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from mjx_attack import cli
from mjx_attack.envs import ENV_PHYSICS_NAMES, NATIVE_PHYSICS
from mjx_attack.robots import ROBOTS, robot_names
from mjx_attack.train.recipe import FineTune, Recipe, default_recipe
from mjx_attack.train.selection import ScoringConfig, choose_from_candidates

DEFAULT_OUT = Path("runs/policies")  # a policy to ship goes to policies/<env>/seed<k> (--out)


def build_parser() -> argparse.ArgumentParser:
  p = cli.parser("python -m mjx_attack.train", "Trains a victim policy with Brax PPO and chooses its checkpoint "
                 "honestly (see mjx_attack.train)")
  p.add_argument("--env", help=f"robot: {', '.join(robot_names('training'))} (required unless --from-metadata)")
  p.add_argument("--from-metadata", type=Path, help="retrain the recipe of this metadata.json (other flags override)")
  p.add_argument("--seed", type=int, help="PPO's seed: network init and training rollouts (default: the recipe's, 0)")
  p.add_argument("--steps", type=int, help="environment steps (default: the robot's PPO config)")
  p.add_argument("--num-evals", type=int, help="evaluations (candidate checkpoints) during training")
  p.add_argument("--discounting", type=float, help="PPO's γ")
  p.add_argument("--learning-rate", type=float, help="PPO's Adam learning rate (e.g. lower for a fine-tune)")
  p.add_argument("--clipping-epsilon", type=float, help="PPO's policy-ratio clip (Brax's default 0.3)")
  p.add_argument("--max-grad-norm", type=float, help="clip each update's gradient to this global norm (default: none)")
  p.add_argument("--episode-length", type=int,
                 help="steps after which a *training* episode is truncated (PPO bootstraps its value); shorter "
                      "episodes put more of the data at the start, where the Ant's falls happen. Scoring keeps --horizon")
  p.add_argument("--physics",
                 help=f"training physics: {', '.join(ENV_PHYSICS_NAMES)}; '{NATIVE_PHYSICS}' keeps the Brax env's own "
                      "solver options (default: the robot's: "
                      f"{', '.join(f'{name} {ROBOTS[name].training.physics}' for name in robot_names('training'))})")
  p.add_argument("--train-healthy-z", type=float, nargs=2, metavar=("LOW", "HIGH"),
                 help="torso height range that ends a *training* episode (evaluation keeps Gym's)")
  p.add_argument("--train-healthy-reward", type=float, metavar="BONUS",
                 help="per-step bonus for staying up in *training* (evaluation keeps the paper's: Ant 1, Humanoid "
                      "5); a larger one weighs not falling more against speed")
  p.add_argument("--train-reset-noise", type=float, metavar="SCALE",
                 help="initial-state noise scale of *training* episodes (evaluation keeps Gym's); wider starts "
                      "show PPO more of the starts the Ant falls from")
  p.add_argument("--init-from", help="start from this policy (name or folder) instead of from scratch")
  p.add_argument("--critic-warmup-steps", type=int,
                 help="with --init-from: first train only the value function this many steps, the policy frozen")
  p.add_argument("--critic-warmup-learning-rate", type=float,
                 help="Adam's learning rate during the warm-up (default: --learning-rate's)")
  p.add_argument("--finetune-physics", help="add a second PPO phase in this physics (one of --physics's)")
  p.add_argument("--finetune-steps", type=int, help="environment steps of the second phase")
  p.add_argument("--finetune-evals", type=int, default=FineTune.num_evals, help="candidates of the second phase")
  p.add_argument("--out", type=Path,
                 help="policy folder (default: runs/policies/<env>/seed<seed>; to ship it: policies/<env>/seed<seed>)")
  p.add_argument("--candidates-dir", type=Path, help="also save every candidate checkpoint here")
  p.add_argument("--choose-from", type=Path, metavar="CANDIDATES_DIR",
                 help="do not train: choose among the candidates a stopped run of this recipe saved, score, save")
  p.add_argument("--train-log", type=Path, help="with --choose-from: that run's JSON-lines evaluations (default: "
                 "CANDIDATES_DIR/evaluations.jsonl, which a run with --candidates-dir writes)")
  p.add_argument("--trained-on", nargs=2, metavar=("DEVICE_KIND", "COMMIT"),
                 help="with --choose-from: the device and commit that run trained on (metadata's training_run)")
  p.add_argument("--rollouts-per-batch", type=int, default=ScoringConfig.rollouts_per_batch,
                 help="rollouts per scoring batch of a candidate (selection and fresh re-score)")
  p.add_argument("--selection-batches", type=int, default=ScoringConfig.selection_batches,
                 help="batches each candidate is scored on for the choice (more: a smaller winner's curse)")
  p.add_argument("--fresh-batches", type=int, default=ScoringConfig.fresh_batches,
                 help="batches the chosen checkpoint is re-scored on, on fresh rollouts")
  p.add_argument("--horizon", type=int, default=ScoringConfig.horizon, help="T of the quality scoring")
  return p


# The PPO flags: (argparse dest, PPOConfig field, valid, what a valid value is).
_PPO_FLAGS = (
    ("steps", "num_timesteps", lambda v: v >= 1, ">= 1"),
    ("num_evals", "num_evals", lambda v: v >= 2, ">= 2 (candidate checkpoints)"),
    ("discounting", "discounting", lambda v: 0 < v <= 1, "in (0, 1]"),
    ("learning_rate", "learning_rate", lambda v: v > 0, "> 0"),
    ("clipping_epsilon", "clipping_epsilon", lambda v: 0 < v < 1, "in (0, 1)"),
    ("max_grad_norm", "max_grad_norm", lambda v: v > 0, "> 0"),
    ("episode_length", "episode_length", lambda v: v >= 1, ">= 1"),
)


def recipe_from_args(args: argparse.Namespace) -> Recipe:
  """The recipe the flags describe; :class:`~mjx_attack.cli.UsageError` (one line) if a flag is wrong."""
  if args.from_metadata is not None:
    if not args.from_metadata.is_file():
      raise cli.UsageError(f"--from-metadata: no such file {args.from_metadata}")
    try:
      recipe = Recipe.from_metadata(json.loads(args.from_metadata.read_text()))
    except (json.JSONDecodeError, KeyError, TypeError) as error:
      raise cli.UsageError(f"--from-metadata: {args.from_metadata} is not a policy metadata.json ({error})") from None
  elif args.env is None:
    raise cli.UsageError("give --env or --from-metadata")
  elif args.env not in robot_names("training"):
    raise cli.UsageError(f"--env: no training defaults for {args.env!r}; choose one of "
                         f"{', '.join(robot_names('training'))}")
  else:
    recipe = default_recipe(args.env)
  for flag, value in (("--physics", args.physics), ("--finetune-physics", args.finetune_physics)):
    if value is not None and value not in ENV_PHYSICS_NAMES:
      raise cli.UsageError(f"{flag}: unknown physics {value!r}; choose one of {', '.join(ENV_PHYSICS_NAMES)}")
  ppo_changes = {}
  for flag, field, valid, rule in _PPO_FLAGS:
    value = getattr(args, flag)
    if value is None:
      continue
    if not valid(value):
      raise cli.UsageError(f"--{flag.replace('_', '-')} must be {rule}, got {value}")
    ppo_changes[field] = value
  changes = {"ppo": dataclasses.replace(recipe.ppo, **ppo_changes)}
  if args.seed is not None:
    changes["seed"] = args.seed
  if args.physics is not None:
    changes["physics"] = args.physics
  if args.init_from is not None:
    changes["init_from"] = args.init_from
  if args.critic_warmup_steps is not None:
    if args.critic_warmup_steps < 1:
      raise cli.UsageError(f"--critic-warmup-steps must be >= 1, got {args.critic_warmup_steps}")
    changes["critic_warmup_steps"] = args.critic_warmup_steps
  if args.critic_warmup_learning_rate is not None:
    if not args.critic_warmup_learning_rate > 0:
      raise cli.UsageError(f"--critic-warmup-learning-rate must be > 0, got {args.critic_warmup_learning_rate}")
    if not changes.get("critic_warmup_steps", recipe.critic_warmup_steps):
      raise cli.UsageError("--critic-warmup-learning-rate goes with --critic-warmup-steps")
    changes["critic_warmup_learning_rate"] = args.critic_warmup_learning_rate
  if (changes.get("critic_warmup_steps", recipe.critic_warmup_steps)
      and changes.get("init_from", recipe.init_from) is None):
    raise cli.UsageError("--critic-warmup-steps needs --init-from (a policy to keep frozen while its critic learns)")
  if args.train_healthy_z is not None:
    low, high = args.train_healthy_z
    if not low < high:
      raise cli.UsageError(f"--train-healthy-z needs LOW < HIGH, got {low} {high}")
    changes["train_reward_overrides"] = {**recipe.train_reward_overrides, "healthy_z_range": (low, high)}
  for flag, field, value in (("--train-reset-noise", "reset_noise_scale", args.train_reset_noise),
                             ("--train-healthy-reward", "healthy_reward", args.train_healthy_reward)):
    if value is not None:
      if not value >= 0:
        raise cli.UsageError(f"{flag} must be >= 0, got {value}")
      overrides = changes.get("train_reward_overrides", recipe.train_reward_overrides)
      changes["train_reward_overrides"] = {**overrides, field: value}
  if (args.finetune_physics is None) != (args.finetune_steps is None):
    raise cli.UsageError("--finetune-physics and --finetune-steps go together")
  if args.finetune_physics is not None:
    if args.finetune_steps < 1 or args.finetune_evals < 2:
      raise cli.UsageError("--finetune-steps must be >= 1 and --finetune-evals >= 2")
    changes["finetune"] = FineTune(args.finetune_steps, args.finetune_physics, args.finetune_evals)
  return dataclasses.replace(recipe, **changes)


def main(argv: list[str] | None = None) -> int:
  args = build_parser().parse_args(argv)
  try:
    recipe = recipe_from_args(args)
    for name in ("rollouts_per_batch", "selection_batches", "fresh_batches", "horizon"):
      if getattr(args, name) < 1:
        raise cli.UsageError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    scoring = ScoringConfig(rollouts_per_batch=args.rollouts_per_batch, selection_batches=args.selection_batches,
                            fresh_batches=args.fresh_batches, horizon=args.horizon)
    out = args.out or DEFAULT_OUT / recipe.env / f"seed{recipe.seed}"
    printer = lambda line: print(line, flush=True)  # noqa: E731
    if args.choose_from is not None:
      if not args.choose_from.is_dir():
        raise cli.UsageError(f"--choose-from: no such folder {args.choose_from}")
      if args.train_log is not None and not args.train_log.is_file():
        raise cli.UsageError(f"--train-log: no such file {args.train_log}")
      try:
        result = choose_from_candidates(recipe, args.choose_from, out, scoring, evaluations_file=args.train_log,
                                        trained_on=args.trained_on, log=printer)
      except (ValueError, FileNotFoundError) as error:  # no candidates, a corrupt one, a log of another run
        raise cli.UsageError(f"--choose-from: {cli.flag_message(error)}") from None
    else:
      if args.train_log is not None or args.trained_on is not None:
        raise cli.UsageError("--train-log and --trained-on go with --choose-from")
      from mjx_attack.train.ppo import train

      result = train(recipe, out, scoring, candidates_dir=args.candidates_dir, log=printer)
  except (ValueError, FileNotFoundError) as error:
    return cli.report_error(error)
  q = result["quality"]["training_physics"]
  low, high = q["fraction_reaching_horizon_wilson95"]
  wall = result["train_wall_clock_s"]
  print(f"[{recipe.env} seed {recipe.seed}] saved {out}: {'?' if wall is None else f'{wall:.0f}'} s, return "
        f"{q['mean_return']:.1f}, reached T {q['fraction_reaching_horizon']:.1%} [{low:.1%}, {high:.1%}] of "
        f"{q['num_rollouts']}, speed {q['mean_forward_speed_m_per_s']:.2f} m/s")
  return cli.DONE
