"""The one job skeleton every workflow runs: load the victim, search with checkpoints, re-score, video.

* :func:`load_victim`: the robot in its physics and the policy on it.
* :func:`checkpointed_search`: :func:`~mjx_attack.search.run_search` that saves after every chunk into a
  folder and, resumed, continues from it (generation g's randomness is ``fold_in(key, g)``, so a resumed
  or extended search is the one an uninterrupted run would have made).
* :func:`rescore`: δ's on the same fresh rollouts (common random numbers), summarized;
  :func:`rescore_in_chunks`: the same in pieces that a stop may end and a second call continues;
  :func:`paired_summary`: the best δ against δ = 0 on them, with the paired test.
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
from mjx_attack.evaluate import Evaluation, evaluate_from_starts, join_evaluations, key_batch_shape, summarize
from mjx_attack.fitness import Fitness, make_fitness
from mjx_attack.policies import LoadedPolicy, load_policy
from mjx_attack.search import (Budget, ObjectiveChoice, SearchMethod, SearchResult, build_method, initial_state,
                               run_search)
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

  def identity(self) -> dict:
    """The policy's name and weights, its physics and implementation: part of every search's checkpoint identity."""
    return {"policy": self.spec.policy, "policy_sha256": self.loaded.fingerprint, "physics": self.spec.physics,
            "impl": self.spec.impl}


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
                        on_chunk: Callable[[dict], None] | None = None,
                        on_start: Callable[[], None] | None = None) -> SearchResult:
  """:func:`~mjx_attack.search.run_search` with a checkpoint in ``folder`` after every chunk.

  Args:
    method, objective, key, budget, chunk: as ``run_search`` (``chunk``: generations per jitted call).
    folder: where the checkpoint goes (None: no checkpoint).
    identity: JSON-able description of the search (robot, policy, method, sizes, seed, …) kept with the
      checkpoint; a resume from a checkpoint of another identity is refused.
    resume: continue from ``folder``'s checkpoint if it has one.
    should_stop: polled after every chunk; True stops the search ('interrupted', resumable).
    on_chunk: called with the snapshot after each chunk's checkpoint (progress).
    on_start: called once the checkpoint (if any) is read and checked, before the search compiles.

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

  if on_start is not None:
    on_start()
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


def make_video(path: Path, victim: Victim, delta: np.ndarray, video: VideoSpec,
               should_stop: Callable[[], bool] | None = None) -> dict:
  """Writes ``path`` (MP4, else GIF) of δ = 0 beside ``delta`` from one start; its description, or
  {'skipped' | 'error': why} (no MuJoCo model, no OpenGL, no disk space, or :data:`VIDEO_INTERRUPTED` when
  ``should_stop`` turned True before its last frame: the job's result stands, and no video file is left)."""
  from mjx_attack.video import VideoStopped, render_model, write_attack_video

  if render_model(victim.env) is None:
    return {"skipped": f"{victim.spec.env} has no MuJoCo model (sys.mj_model) to render"}
  try:
    return write_attack_video(path, victim.env, victim.loaded, np.asarray(delta), env_name=victim.spec.env,
                              seed=video.seed, horizon=video.horizon, should_stop=should_stop)
  except VideoStopped:
    return {"skipped": VIDEO_INTERRUPTED}
  except Exception as error:  # noqa: BLE001 (any failure of rendering or writing is reported, not raised)
    return {"error": f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"}


VIDEO_INTERRUPTED = "the run was interrupted; resume it to make the video"
RESCORE_FILE = "rescore.npz"  # in a run's checkpoint folder: the re-score's rollouts done so far


def rescore_rollouts_per_chunk(method: SearchMethod, evaluator: EvaluatorSpec, candidates: int = 2) -> int:
  """Fresh rollouts per candidate in one piece of a re-score: as many env rollouts as one search generation
  steps, so that a stop acts about as soon in the re-score as in the search."""
  return max(1, method.batch_size * evaluator.rollouts // candidates)


def _save_rescore(path: Path, identity: dict, evaluation: Evaluation) -> None:
  arrays = {name: np.asarray(getattr(evaluation, name))
            for name in ("returns", "lengths", "diverged", "mean_speed", "fell")}
  arrays.update({f"terms/{name}": np.asarray(value) for name, value in evaluation.terms.items()})
  temp = path.with_name(f".{path.name}.tmp.npz")
  np.savez(temp, identity=np.asarray(json.dumps(provenance.to_jsonable(identity), sort_keys=True)), **arrays)
  temp.replace(path)


def _load_rescore(path: Path, identity: dict, horizon: int) -> Evaluation | None:
  """The rollouts a stopped re-score of the same ``identity`` saved, or None (none, another's, unreadable)."""
  try:
    with np.load(path, allow_pickle=False) as saved:
      if str(saved["identity"]) != json.dumps(provenance.to_jsonable(identity), sort_keys=True):
        return None
      fields = {name: saved[name] for name in ("returns", "lengths", "diverged", "mean_speed", "fell")}
      terms = {name.removeprefix("terms/"): saved[name] for name in saved.files if name.startswith("terms/")}
  except (OSError, KeyError, ValueError):
    return None
  return Evaluation(mean_return=None, terms=terms, horizon=horizon, **fields)


def rescore_in_chunks(victim: Victim, deltas: np.ndarray, *, num_rollouts: int, horizon: int, key: jax.Array,
                      rollouts_per_chunk: int, chunk_size: int | None = None, compaction: Compaction | None = None,
                      folder: Path | None = None, identity: dict | None = None,
                      should_stop: Callable[[], bool] | None = None,
                      on_chunk: Callable[[int], None] | None = None,
                      on_compile: Callable[[float], None] | None = None,
                      policy_index: np.ndarray | None = None) -> Evaluation | None:
  """Every row of ``deltas`` [C, N_a] on the same ``num_rollouts`` fresh rollouts of ``key`` (the rollouts of
  ``split(key, num_rollouts)``), ``rollouts_per_chunk`` at a time through one compiled function.

  ``key`` may also be [C] keys, one a row: row c on the rollouts of ``split(key[c], num_rollouts)``, acting
  with policy ``policy_index[c]`` of the victim's :class:`~mjx_attack.evaluate.PolicyLanes` (several
  victims' re-scores in one batch, each on the rollouts it would have alone).

  After every piece the rollouts done so far are saved in ``folder/rescore.npz`` with ``identity``, and
  ``should_stop`` is polled: True returns None, and a call with the same arguments continues where it
  stopped (the result is the same as that of a call never stopped). ``on_chunk`` gets the rollouts done,
  ``on_compile`` the seconds spent compiling (once, before the first piece).
  """
  per_row = key_batch_shape(key) == (len(deltas),)
  keys = jax.vmap(lambda k: jax.random.split(k, num_rollouts))(key) if per_row else jax.random.split(key, num_rollouts)
  per_chunk = min(rollouts_per_chunk, num_rollouts)
  path = folder / RESCORE_FILE if folder is not None else None
  identity = {**(identity or {}), "deltas": np.asarray(deltas, np.float64).tolist(), "num_rollouts": num_rollouts,
              "horizon": horizon, "rollouts_per_chunk": per_chunk, "key": _key_digits(key)}
  if policy_index is not None:
    identity["policy_index"] = np.asarray(policy_index).tolist()
  done_so_far = _load_rescore(path, identity, horizon) if path is not None else None
  parts = [done_so_far] if done_so_far is not None else []
  done = 0 if done_so_far is None else int(done_so_far.returns.shape[1])
  index = None if policy_index is None else jnp.asarray(policy_index, jnp.int32)
  score = jax.jit(lambda d, k: evaluate_from_starts(victim.env, victim.loaded.policy, d, k, horizon=horizon,
                                                   chunk_size=chunk_size, compaction=compaction,
                                                   policy_index=index))
  deltas = jnp.asarray(deltas, jnp.float32)
  compiled = None
  while done < num_rollouts:
    if should_stop is not None and should_stop():
      return None
    count = min(per_chunk, num_rollouts - done)
    chunk_keys = _rollout_slice(keys, done, count, per_chunk, per_row)
    if compiled is None:
      started = time.perf_counter()
      compiled = score.lower(deltas, chunk_keys).compile()
      if on_compile is not None:
        on_compile(time.perf_counter() - started)
    part = jax.device_get(compiled(deltas, chunk_keys))
    parts.append(jax.tree.map(lambda x, count=count: x[:, :count] if np.ndim(x) == 2 else x, part))
    done += count
    if path is not None and sharding.is_main_process():
      _save_rescore(path, identity, join_evaluations(parts))
    if on_chunk is not None:
      on_chunk(done)
  return join_evaluations(parts)


def _rollout_slice(keys: jax.Array, start: int, count: int, size: int, per_row: bool) -> jax.Array:
  """Rollouts ``start … start + count`` of ``keys`` ([M], or [C, M] per row), padded to ``size`` with keys
  whose results are dropped (the last piece keeps the compiled size)."""
  axis = 1 if per_row else 0
  piece = jax.lax.slice_in_dim(keys, start, start + count, axis=axis)
  if count < size:
    piece = jnp.concatenate([piece, jax.lax.slice_in_dim(keys, 0, size - count, axis=axis)], axis=axis)
  return piece


def _key_digits(key: jax.Array) -> list:
  typed = jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
  return np.asarray(jax.random.key_data(key) if typed else key).tolist()


def paired_summary(attacked_and_baseline: Evaluation) -> dict:
  """``attacked``, ``baseline`` (summaries of candidates 0 and 1) and ``paired_test`` (the drop R0 − Rδ)."""
  attacked, baseline = (summarize(attacked_and_baseline, i) for i in range(2))
  return {"num_rollouts": int(np.shape(attacked["returns"])[0]), "attacked": attacked, "baseline": baseline,
          "paired_test": paired_t_test(baseline["returns"], attacked["returns"])}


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
               on_progress: Callable[[dict], None] | None = None, victim: Victim | None = None,
               log: Callable[[str], None] | None = None) -> dict:
  """The attack job of ``spec`` into ``out``: search (checkpointed in ``out/checkpoint``), re-score against
  δ = 0 on fresh rollouts (in pieces, kept in ``out/checkpoint/rescore.npz``), ``result.json``,
  ``history.png`` and, with ``spec.video``, the video.

  ``should_stop`` is polled after every piece of every phase: the search's chunks, the re-score's pieces and
  the video's frames. Once it is True the job stops there, keeps what it did and writes a partial
  ``result.json`` (status 'interrupted'; the re-score null if it did not finish); ``resume`` finishes it. A
  resumed run never writes less than the folder had: an existing video stays recorded unless the resumed
  run makes a new one.

  Args:
    spec: the job.
    out: its folder (must exist).
    resume: continue from ``out/checkpoint`` (also a finished run, with a larger budget).
    should_stop: polled after every piece of work.
    on_progress: called with each search chunk's snapshot.
    victim: the victim already loaded (:func:`load_victim` of ``spec.victim``), if the caller checked it.
    log: called with a short line as each phase starts (progress for a person; library code never prints).

  Returns:
    The ``result.json`` dict.
  """
  log = log or (lambda line: None)
  stop = should_stop or (lambda: False)
  started = time.perf_counter()
  victim = victim if victim is not None else load_victim(spec.victim)
  method = build_method(spec.search, victim.env.action_size)
  key = jax.random.PRNGKey(spec.seed)
  earlier = _earlier_timing(out) if resume else {"total_s": 0.0, "generation": 0}
  compiling = (f"compiling the search ({spec.method}, {method.batch_size} candidates × M = "
               f"{spec.evaluator.rollouts} rollouts × T = {spec.evaluator.horizon} steps a generation)…")
  result = checkpointed_search(method, build_objective(victim, spec.evaluator), key,
                               Budget(max_generations=spec.generations, max_seconds=spec.seconds),
                               chunk=spec.chunk, folder=out / "checkpoint", identity=attack_identity(spec, victim),
                               resume=resume, should_stop=stop, on_chunk=on_progress,
                               on_start=lambda: log(compiling))
  history = {name: values for name, values in result.history.items() if name != "objective"}
  result = dataclasses.replace(result, history={**history, "compacted": compacted_generations(spec.evaluator, result)})
  rescored = None if result.stopped_by == "interrupted" else _rescore_best(spec, victim, method, out, result, stop, log)
  video = None
  if spec.video is not None and sharding.is_main_process():
    if rescored is None:
      video = {"skipped": VIDEO_INTERRUPTED}
    else:
      log(f"rendering the video ({spec.video.horizon} steps, δ = 0 beside the best δ)…")
      video = make_video(out / "attack.mp4", victim, result.best_params, spec.video, should_stop=stop)
  complete = rescored is not None and (video or {}).get("skipped") != VIDEO_INTERRUPTED
  this_run = time.perf_counter() - started
  before = earlier["generation"] and float(result.history["elapsed_s"][earlier["generation"] - 1])
  timing = {"compile_s": result.compile_seconds, "search_s": result.search_seconds,
            "total_s": max(earlier["total_s"], before) + this_run, "this_run_s": this_run}
  payload = results.attack_result(spec, victim, result, rescored, timing, complete=complete)
  if not sharding.is_main_process():  # every process holds the same result; one writes it
    return provenance.to_jsonable(payload)
  payload["video"] = _kept_video(out, video)
  provenance.write_json(out / "result.json", payload)
  baseline = rescored["baseline"]["mean_return"] if rescored is not None else None
  results.plot_history(out / "history.png", result.history, baseline, spec)
  return provenance.to_jsonable(payload)


def _rescore_best(spec: AttackSpec, victim: Victim, method: SearchMethod, out: Path, search: SearchResult,
                  stop: Callable[[], bool], log: Callable[[str], None]) -> dict | None:
  """The best δ against δ = 0 on ``spec.rescore_rollouts`` fresh rollouts (:func:`paired_summary`), in
  pieces kept under ``out/checkpoint``; None if ``stop`` ended it first."""
  setting = spec.evaluator.compaction_setting  # the re-score's evaluator: compacted only when always on
  count = spec.rescore_rollouts
  log(f"re-scoring the best δ and δ = 0 on {count} fresh rollouts…")
  delta = np.asarray(search.best_params, np.float64)
  evaluation = rescore_in_chunks(
      victim, np.stack([delta, np.zeros_like(delta)]), num_rollouts=count, horizon=spec.evaluator.horizon,
      key=jax.random.fold_in(jax.random.PRNGKey(spec.seed), RESCORE_STREAM),
      rollouts_per_chunk=rescore_rollouts_per_chunk(method, spec.evaluator), chunk_size=spec.evaluator.rollout_chunk,
      compaction=setting if isinstance(setting, Compaction) else None, folder=out / "checkpoint",
      identity=attack_identity(spec, victim), should_stop=stop,
      on_chunk=lambda done: log(f"  re-scored {done}/{count} rollouts") if done < count else None)
  return None if evaluation is None else paired_summary(evaluation)


def _earlier_timing(out: Path) -> dict:
  """What a resumed run continues: the earlier runs' wall time (``result.json``'s ``timing.total_s``) and
  the generation its checkpoint holds."""
  try:
    total = float(json.loads((out / "result.json").read_text())["timing"]["total_s"])
  except (OSError, ValueError, KeyError, TypeError):
    total = 0.0
  try:
    generation = int(json.loads((out / "checkpoint" / checkpoint.INDEX).read_text())["generation"])
  except (OSError, ValueError, KeyError, TypeError):
    generation = 0
  return {"total_s": total, "generation": generation}


def _kept_video(out: Path, video: dict | None) -> dict | None:
  """``video``, or the video the folder already holds when this run made none (a resume writes no less),
  marked ``from_earlier_run``."""
  if video is not None and "path" in video:
    return video
  try:
    previous = json.loads((out / "result.json").read_text()).get("video")
  except (OSError, ValueError):
    return video
  if isinstance(previous, dict) and "path" in previous and Path(previous["path"]).is_file():
    return {**previous, "from_earlier_run": True}
  return video
