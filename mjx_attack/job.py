"""The one job skeleton every workflow runs: load the victim, search with checkpoints, re-score, video.

* :func:`load_victim`: the robot in its physics and the policy on it.
* :func:`checkpointed_search`: :func:`~mjx_attack.search.run_search` that saves after every chunk into a
  folder and, resumed, continues from it (generation g's randomness is ``fold_in(key, g)``, so a resumed
  or extended search is the one an uninterrupted run would have made).
* :func:`rescore`: δ's on the same fresh rollouts (common random numbers), summarized;
  :func:`paired_rescore`: the best δ against δ = 0 on them, with the paired test.
* :func:`make_video`: the video of δ = 0 beside an attack, or why there is none.
* :func:`run_attack`: the attack job of an :class:`~mjx_attack.spec.AttackSpec`, end to end, into
  ``result.json`` (:mod:`mjx_attack.results`).

Several processes (``jax.distributed``): every process builds the robot inside
:func:`mjx_attack.sharding.local_models` and runs the same search; only process 0 writes.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_attack import checkpoint, provenance, results, sharding
from mjx_attack.compaction import COMPACTED, PLAIN, Compaction, CompactionPolicy
from mjx_attack.envs import actuator_names, make_env
from mjx_attack.evaluate import Fitness, make_fitness, summarize
from mjx_attack.policies import LoadedPolicy, load_policy
from mjx_attack.search import Budget, SearchMethod, SearchResult, build_method, run_search
from mjx_attack.search.driver import ObjectiveChoice, initial_state
from mjx_attack.spec import AttackSpec, EvaluatorSpec, VictimSpec, VideoSpec
from mjx_attack.stats import paired_t_test

RESCORE_STREAM = 2**31 - 1  # folded into the seed: rollouts the search never sees


@dataclasses.dataclass(frozen=True)
class Victim:
  """A policy under attack, on its robot in its physics.

  Attributes:
    spec: what was asked for (the physics as a setting name).
    env: the robot (:func:`~mjx_attack.envs.make_env`).
    loaded: the policy (:class:`~mjx_attack.policies.LoadedPolicy`).
  """

  spec: VictimSpec
  env: object
  loaded: LoadedPolicy

  @property
  def actuators(self) -> list[str]:
    return list(actuator_names(self.env))


def load_victim(spec: VictimSpec, policy=None) -> Victim:
  """The robot of ``spec`` in its physics and implementation, and the policy loaded onto it.

  ``policy``, if given, is loaded instead of ``spec.policy`` (a JAX ``obs -> action`` function, say, which
  the spec only names).

  Raises:
    ValueError / FileNotFoundError: an unknown robot or physics, a missing or mismatched policy.
  """
  with sharding.local_models():
    env = make_env(spec.env, physics=spec.physics, impl=spec.impl)
    loaded = load_policy(spec.policy if policy is None else policy, env)
  return Victim(spec, env, loaded)


def build_fitness(victim: Victim, evaluator: EvaluatorSpec, num_rollouts: int | None = None,
                  compaction: Compaction | None = None) -> Fitness:
  """The evaluator of ``victim`` at ``evaluator``'s horizon and rollout chunk, ``num_rollouts`` (default M)
  per candidate."""
  return make_fitness(victim.env, victim.loaded.policy, num_rollouts=num_rollouts or evaluator.rollouts,
                      horizon=evaluator.horizon, chunk_size=evaluator.rollout_chunk, compaction=compaction)


def build_objective(victim: Victim, evaluator: EvaluatorSpec) -> Fitness | ObjectiveChoice:
  """The search's objective: the evaluator asked for, or with automatic compaction the plain and the
  compacted one, picked per chunk by the living-step fraction."""
  setting = evaluator.compaction_setting
  if not isinstance(setting, CompactionPolicy):
    return build_fitness(victim, evaluator, compaction=setting)
  return ObjectiveChoice({PLAIN: build_fitness(victim, evaluator),
                          COMPACTED: build_fitness(victim, evaluator, compaction=setting.compaction)},
                         setting.choose)


def checkpointed_search(method: SearchMethod, objective, key: jax.Array, budget: Budget, *, chunk: int,
                        folder: Path | None, identity: dict, resume: bool = False,
                        should_stop: Callable[[], bool] | None = None,
                        on_chunk: Callable[[dict], None] | None = None) -> SearchResult:
  """:func:`~mjx_attack.search.run_search` with a checkpoint in ``folder`` after every chunk.

  Args:
    method, objective, key, budget, chunk: as ``run_search`` (``chunk``: generations per jitted call).
    folder: where the checkpoint goes (None: no checkpoint).
    identity: JSON-able description of the search (robot, policy, method, sizes, seed, …) kept with the
      checkpoint; a resume from a checkpoint of another identity is refused.
    resume: continue from ``folder``'s checkpoint if it has one.
    should_stop: polled after every chunk; True stops the search ('interrupted', resumable).
    on_chunk: called with the snapshot after each chunk's checkpoint (progress).

  Raises:
    ValueError: the checkpoint is corrupt, of another identity, or ahead of the generation budget.
  """
  initial = None
  if resume and folder is not None and (folder / "search.json").is_file():
    initial = checkpoint.load(folder, initial_state(method, key), identity)
    done = int(initial["generation"])
    if budget.max_generations is not None and budget.max_generations < done:
      raise ValueError(f"the generation budget {budget.max_generations} is below the {done} generations the "
                       f"checkpoint in {folder} already ran; give {done} or more (more extends the search)")

  def save_and_report(snapshot):
    if folder is not None:
      checkpoint.save(folder, snapshot, identity)
    if on_chunk is not None:
      on_chunk(snapshot)

  return run_search(method, objective, key, budget, generations_per_chunk=chunk, initial=initial,
                    on_chunk=save_and_report, should_stop=should_stop)


def rescore(env, policy, deltas: np.ndarray, *, num_rollouts: int, horizon: int, key: jax.Array,
            chunk_size: int | None = None, compaction: Compaction | None = None) -> list[dict]:
  """Every row of ``deltas`` [C, N_a] on the same ``num_rollouts`` fresh rollouts of ``key`` (the robot ``env``,
  the deterministic ``policy``): :func:`~mjx_attack.evaluate.summarize` of each (returns, lengths, falls,
  speed, reward terms)."""
  fitness = jax.jit(make_fitness(env, policy, num_rollouts=num_rollouts, horizon=horizon, chunk_size=chunk_size,
                                 compaction=compaction))
  evaluation = jax.block_until_ready(fitness(key, jnp.asarray(deltas, jnp.float32)))
  return [summarize(evaluation, i) for i in range(np.shape(deltas)[0])]


def paired_rescore(victim: Victim, delta: np.ndarray, *, num_rollouts: int, horizon: int, key: jax.Array,
                   chunk_size: int | None = None, compaction: Compaction | None = None) -> dict:
  """``delta`` and δ = 0 on the same fresh rollouts: ``attacked``, ``baseline`` (summaries) and
  ``paired_test`` (:func:`mjx_attack.stats.paired_t_test`, the drop R0 − Rδ and its sign)."""
  delta = np.asarray(delta, np.float64)
  attacked, baseline = rescore(victim.env, victim.loaded.policy, np.stack([delta, np.zeros_like(delta)]),
                               num_rollouts=num_rollouts, horizon=horizon, key=key, chunk_size=chunk_size,
                               compaction=compaction)
  return {"num_rollouts": num_rollouts, "attacked": attacked, "baseline": baseline,
          "paired_test": paired_t_test(baseline["returns"], attacked["returns"])}


def make_video(path: Path, victim: Victim, delta: np.ndarray, video: VideoSpec) -> dict:
  """Writes ``path`` (MP4, else GIF) of δ = 0 beside ``delta`` from one start; its description, or
  {'skipped' | 'error': why} (no MuJoCo model, no OpenGL, no disk space: the job's result stands)."""
  from mjx_attack.video import render_model, write_attack_video

  if render_model(victim.env) is None:
    return {"skipped": f"{victim.spec.env} has no MuJoCo model (sys.mj_model) to render"}
  try:
    return write_attack_video(path, victim.env, victim.loaded, np.asarray(delta), env_name=victim.spec.env,
                              seed=video.seed, horizon=video.horizon)
  except Exception as error:  # noqa: BLE001 (any failure of rendering or writing is reported, not raised)
    return {"error": f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"}


def compacted_generations(evaluator: EvaluatorSpec, search: SearchResult) -> list[bool]:
  """Per generation of ``search``, whether the compacted evaluator scored it."""
  setting = evaluator.compaction_setting
  count = len(search.history["generation"])
  if not isinstance(setting, CompactionPolicy):
    return [setting is not None] * count
  return (search.history["objective"] == search.objective_names.index(COMPACTED)).tolist()


def attack_identity(spec: AttackSpec, victim: Victim) -> dict:
  """What :func:`run_attack`'s checkpoint belongs to: the spec's search identity and the victim's weights
  (:attr:`~mjx_attack.policies.LoadedPolicy.fingerprint`), so that a policy retrained under the same name
  refuses the old search's checkpoint instead of resuming it."""
  return {**spec.search_identity(), "policy_sha256": victim.loaded.fingerprint}


def run_attack(spec: AttackSpec, out: Path, *, resume: bool = False, should_stop: Callable[[], bool] | None = None,
               on_progress: Callable[[dict], None] | None = None, victim: Victim | None = None) -> dict:
  """The attack job of ``spec`` into ``out``: search (checkpointed in ``out/checkpoint``), re-score against
  δ = 0 on fresh rollouts, ``result.json``, ``history.png`` and, with ``spec.video``, the video.

  After an interruption (``should_stop``) a partial ``result.json`` (status 'interrupted') is written and no
  video. A resumed run never writes less than the folder had: an existing video stays recorded unless the
  resumed run makes a new one.

  Args:
    spec: the job.
    out: its folder (must exist).
    resume: continue from ``out/checkpoint`` (also a finished run, with a larger budget).
    should_stop: polled after every chunk.
    on_progress: called with each chunk's snapshot.
    victim: the victim already loaded (:func:`load_victim` of ``spec.victim``), if the caller checked it.

  Returns:
    The ``result.json`` dict.
  """
  victim = victim if victim is not None else load_victim(spec.victim)
  method = build_method(spec.search, victim.env.action_size)
  objective = build_objective(victim, spec.evaluator)
  key = jax.random.PRNGKey(spec.seed)
  started = time.perf_counter()
  result = checkpointed_search(method, objective, key, Budget(max_generations=spec.generations,
                                                               max_seconds=spec.seconds),
                               chunk=spec.chunk, folder=out / "checkpoint",
                               identity=attack_identity(spec, victim),
                               resume=resume, should_stop=should_stop, on_chunk=on_progress)
  history = {name: values for name, values in result.history.items() if name != "objective"}
  result = dataclasses.replace(result, history={**history, "compacted": compacted_generations(spec.evaluator, result)})
  # The re-score's evaluator: compacted only when compaction is always on.
  setting = spec.evaluator.compaction_setting
  rescored = paired_rescore(victim, np.asarray(result.best_params), num_rollouts=spec.rescore_rollouts,
                            horizon=spec.evaluator.horizon, key=jax.random.fold_in(key, RESCORE_STREAM),
                            chunk_size=spec.evaluator.rollout_chunk,
                            compaction=setting if isinstance(setting, Compaction) else None)
  payload = results.attack_result(spec, victim, result, rescored, time.perf_counter() - started)
  if not sharding.is_main_process():  # every process holds the same result; one writes it
    return provenance.to_jsonable(payload)
  if spec.video is not None and result.stopped_by != "interrupted":
    payload["video"] = make_video(out / "attack.mp4", victim, result.best_params, spec.video)
  elif spec.video is not None:
    payload["video"] = {"skipped": "the search was interrupted; resume it to get the video"}
  payload["video"] = _kept_video(out, payload["video"])
  provenance.write_json(out / "result.json", payload)
  results.plot_history(out / "history.png", result.history, rescored["baseline"]["mean_return"], spec)
  return provenance.to_jsonable(payload)


def _kept_video(out: Path, video: dict | None) -> dict | None:
  """``video``, or the video the folder already holds when this run made none (a resume writes no less)."""
  if video is not None and "path" in video:
    return video
  try:
    previous = json.loads((out / "result.json").read_text()).get("video")
  except (OSError, ValueError):
    return video
  if isinstance(previous, dict) and "path" in previous and Path(previous["path"]).is_file():
    return previous
  return video
