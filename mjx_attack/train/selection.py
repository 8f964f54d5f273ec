"""Which checkpoint ships: each candidate scored on the same selection rollouts, the pick re-scored fresh.

The checkpoint with the highest reach-T fraction among those fast enough is chosen, and only the pick is
re-scored on fresh rollouts. The folder gets the Brax PPO checkpoint, ``metadata.json`` (the recipe, the
run's record, provenance) and ``quality.json`` (the selection table, the fresh score and the robot's bar against it).
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from pathlib import Path

from mjx_attack import provenance, quality
from mjx_attack.envs import make_env
from mjx_attack.train import log as evaluation_log
from mjx_attack.train.recipe import TRAINING_IMPL, Recipe, robot_defaults


@dataclasses.dataclass(frozen=True)
class ScoringConfig:
  """Sizes of the checkpoint selection and of the fresh re-score (rollouts = batches × M)."""

  rollouts_per_batch: int = 250
  selection_batches: int = 1
  fresh_batches: int = 4
  horizon: int = 1000


def choose_and_save(recipe: Recipe, out: Path, candidates: list, save: Callable, scoring: ScoringConfig, *,
                    evaluations: list[dict], run_record: dict, log=lambda line: None,
                    defense=None) -> dict:
  """Chooses among ``candidates`` ([(step, params)]), re-scores the pick on fresh rollouts and writes ``out``.

  ``save(folder, step, params)`` writes the pick's checkpoint; ``run_record`` (how the run went: timing, where
  it trained, how it started) goes into the metadata as is.
  Nothing is written to ``out`` until everything is done (a ``.partial`` folder is renamed).
  """
  from brax.training.acme import running_statistics
  from brax.training.agents.ppo import networks as ppo_networks

  from mjx_attack.policies import deterministic_policy, load_policy

  if not candidates:
    raise ValueError(f"no candidate checkpoints to choose from for {recipe.env} seed {recipe.seed}")
  # Score on the env's own reward and termination (no training overrides), in the policy's training physics.
  bar = robot_defaults(recipe.env).bar
  env = make_env(recipe.env, physics=recipe.policy_physics, impl=TRAINING_IMPL)
  # The network exactly as ppo.train builds it (default factory, normalized observations).
  network = ppo_networks.make_ppo_networks(env.observation_size, env.action_size,
                                           preprocess_observations_fn=running_statistics.normalize)
  scorer = quality.make_scorer(env, lambda params: deterministic_policy(network, params),
                               num_rollouts=scoring.rollouts_per_batch, horizon=scoring.horizon)
  selection = quality.select_checkpoint(
      scorer, [params for _, params in candidates], quality.stream_key(recipe.seed, quality.SELECTION_STREAM),
      speed_floor=bar.speed, repeats=scoring.selection_batches)
  step, params = candidates[selection.index]
  fresh = quality.score_policy(scorer, params, quality.stream_key(recipe.seed, quality.FRESH_STREAM),
                               repeats=scoring.fresh_batches)
  verdict = bar.check(fresh)
  log(f"[{recipe.env} seed {recipe.seed}] chose step {step:,}: fresh reach-T "
      f"{fresh['fraction_reaching_horizon']:.3f}, {fresh['mean_forward_speed_m_per_s']:.2f} m/s, return "
      f"{fresh['mean_return']:.1f}: bar {'met' if verdict['passed'] else 'missed'}")

  staging = out.with_name(out.name + ".partial")
  shutil.rmtree(staging, ignore_errors=True)
  staging.mkdir(parents=True)
  save(staging, step, params)
  load_policy(staging, env)  # the saved checkpoint loads and fits the env
  metadata = {
      **recipe.to_json(),
      "chosen_step": step,
      **run_record,
      "evaluations": evaluations,
      **({"defense": defense.description} if defense is not None else {}),
      **provenance.provenance(),
  }
  provenance.write_json(staging / "metadata.json", metadata)
  quality_json = {
      "physics": recipe.policy_physics,
      "impl": TRAINING_IMPL,  # the MJX implementation it was scored in (PPO's)
      "selection": {
          "rule": "highest reach-T fraction among checkpoints with mean forward speed >= "
                  f"{bar.speed} m/s (mean return breaks ties)",
          "key_stream": quality.SELECTION_STREAM,
          "steps": [s for s, _ in candidates],
          "scores": selection.scores,
          "chosen_step": step,
      },
      "training_physics": {**fresh, "key_stream": quality.FRESH_STREAM},
      "bar": {**bar.to_json(), **verdict},  # the robot's quality bar against the fresh score
      **provenance.provenance(),
  }
  provenance.write_json(staging / "quality.json", quality_json)
  if out.exists():
    shutil.rmtree(out)
  staging.rename(out)
  return {**metadata, "quality": quality_json}


def choose_from_candidates(recipe: Recipe, candidates_dir: Path, out: Path, scoring: ScoringConfig = ScoringConfig(),
                           *, evaluations_file: Path | None = None, trained_on: tuple[str, str] | None = None,
                           log=lambda line: None) -> dict:
  """Finishes a training run that was stopped after saving its candidates (``--candidates-dir``).

  Chooses and scores as :func:`~mjx_attack.train.train` does, among the checkpoints in
  ``candidates_dir`` (their step folders); the pick's folder is copied into ``out``
  unchanged. The evaluations come from the run's JSON-lines log (``evaluations_file``,
  default ``candidates_dir/evaluations.jsonl`` if it exists), and the wall-clock is then
  the time to the last evaluation. ``trained_on`` (device kind, commit) names where the
  run trained, as metadata's ``training_run``; the metadata's own ``device``/``commit``
  stay the writer's.
  """
  from mjx_attack.policies import load_policy

  env = make_env(recipe.env, physics=recipe.policy_physics, impl=TRAINING_IMPL)
  steps = sorted(folder for folder in Path(candidates_dir).iterdir() if folder.is_dir() and folder.name.isdigit())
  candidates = [(int(folder.name), load_policy(folder, env).params) for folder in steps]
  if evaluations_file is None and (Path(candidates_dir) / evaluation_log.FILE_NAME).is_file():
    evaluations_file = Path(candidates_dir) / evaluation_log.FILE_NAME
  evaluations = (evaluation_log.read_evaluations(evaluations_file, recipe.env, recipe.seed)
                 if evaluations_file is not None else [])
  if evaluations_file is not None and not evaluations:
    raise ValueError(f"{evaluations_file} has no evaluations of {recipe.env} seed {recipe.seed}")
  run_record = {**timing(recipe, evaluations, evaluations[-1]["elapsed_s"] if evaluations else None),
            "train_wall_clock_note": "the run was stopped after its last candidate was saved and before its scoring; "
                                     "wall-clock to its last evaluation, as its log printed it; the choice and the "
                                     "scores were made later by train --choose-from",
            **({"training_run": {"device_kind": trained_on[0], "commit": trained_on[1]}} if trained_on else {})}
  by_step = dict(zip((step for step, _ in candidates), steps))

  def copy(folder: Path, step: int, params) -> None:
    shutil.copytree(by_step[step], Path(folder) / by_step[step].name)

  return choose_and_save(recipe, out, candidates, copy, scoring, evaluations=evaluations, run_record=run_record, log=log)


def timing(recipe: Recipe, evaluations: list[dict], wall_clock: float | None) -> dict:
  """Metadata's training wall-clock and env-steps/s (overall, and steady over the first phase).

  The steps are those the last evaluation reached (PPO rounds the recipe's up, and a stopped run
  finished by ``--choose-from`` trained fewer); the recipe's total only without evaluations.
  """
  total_steps = evaluations[-1]["step"] if evaluations else (
      recipe.critic_warmup_steps + recipe.ppo.num_timesteps
      + (recipe.finetune.num_timesteps if recipe.finetune is not None else 0))
  return {"train_wall_clock_s": wall_clock,
          "train_env_steps_per_s": total_steps / wall_clock if wall_clock else None,
          "train_env_steps_per_s_after_first_eval": steady_rate([e for e in evaluations
                                                                 if e["phase"] == recipe.physics])}


def steady_rate(evaluations: list[dict]) -> float | None:
  """Env-steps/s between the second and the last evaluation (compilation and warm-up left out)."""
  if len(evaluations) < 3:
    return None
  first, last = evaluations[1], evaluations[-1]
  return (last["step"] - first["step"]) / max(last["elapsed_s"] - first["elapsed_s"], 1e-9)
