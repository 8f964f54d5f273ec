"""The experiments' units of work, each a pure function of a victim, sizes and a seed -> a JSON-able dict.

* :func:`sweep`: DE at ε = 0.1 … 0.5 as one :func:`~mjx_attack.search.make_sweep`
  (every ε's generation in one batch), until every lane's best has stalled.
* :func:`compare`: random search, DE or FD at ε = 0.5 under an env-step budget;
  :func:`compare_lanes`: several such searches (other search seeds, other policy seeds of the robot) as
  lanes of one batch (:func:`~mjx_attack.search.make_lanes`), each the search it would be alone.
* :func:`rescore`: δ = 0 and many δ on fresh rollouts with common random numbers,
  each split into its reward terms.
* :func:`attribution`: a δ's actuators one at a time (alone at ±ε, and left out).
* :func:`transfer`: other victims' best δ on a victim's re-score rollouts; :func:`transfer_lanes`: every
  victim's transfer of a robot in one batch.

Scoring units record their compile and scoring seconds and env steps beside their wall time.

Searches checkpoint after every chunk and stop at a deadline; called again with
the same arguments they resume, so a unit may span several GPU calls.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from mjx_attack import job
from mjx_attack.evaluate import PolicyLanes, summarize
from mjx_attack.fitness import make_fitness
from mjx_attack.policies import load_policy, training_physics
from mjx_attack.experiments.searches import Stalled, history_fields, sweep_search, unit_search
from mjx_attack.experiments.sizes import COMPARE_EPSILON, COMPARE_METHODS, EPSILONS, RobotScale
from mjx_attack.search import Budget, lane_history, make_lanes, make_method
from mjx_attack.spec import EvaluatorSpec, VictimSpec

STREAMS = {"sweep": 1, "compare": 2, "rescore": 3, "attribution": 4}  # folded into keys: disjoint rollouts
MAX_BATCH = 51_200  # rollouts stepped at once when scoring many δ (a paper-sized Humanoid generation)


@dataclasses.dataclass(frozen=True)
class Victim(job.Victim):
  """A policy under attack in the physics it was trained in, with its seed among the robot's policies
  (which keys its re-scores' rollouts)."""

  policy_seed: int = 0

  @property
  def env_name(self) -> str:
    return self.spec.env

  @property
  def policy(self) -> str:
    return self.spec.policy

  @property
  def physics(self) -> str:
    return self.spec.physics


def load_victim(env_name: str, policy_seed: int, policy: str | Path | None = None, impl: str | None = None) -> Victim:
  """The victim ``policy`` (default: the shipped '<env>/seed<k>') in its metadata's training physics."""
  policy = str(policy) if policy is not None else f"{env_name}/seed{policy_seed}"
  loaded = job.load_victim(VictimSpec(env_name, policy, training_physics(load_policy(policy).metadata),
                                      _impl(impl)))
  return Victim(loaded.spec, loaded.env, loaded.loaded, policy_seed)


def _impl(impl: str | None) -> str:
  from mjx_attack.physics import resolve_impl

  return resolve_impl(impl)


def _unattacked_in_search(victim: Victim, scale: RobotScale, key: jax.Array) -> float:
  zero = np.zeros((1, victim.env.action_size))
  return job.rescore(victim.env, victim.loaded.policy, zero, num_rollouts=scale.rollouts, horizon=scale.horizon,
                     key=key)[0]["mean_return"]


def sweep(victim: Victim, scale: RobotScale, search_seed: int, folder: Path | None = None,
          deadline: float | None = None, should_stop: Callable[[], bool] | None = None,
          on_chunk: Callable[[int], None] | None = None) -> dict | None:
  """DE at every ε of :data:`EPSILONS` as lanes of one search (:func:`sweep_search`) until every lane's best
  stalls; None if the deadline or ``should_stop`` (polled after every chunk) stopped it; ``on_chunk`` gets the
  generations done."""
  key = jax.random.fold_in(jax.random.PRNGKey(search_seed), STREAMS["sweep"])
  baseline = _unattacked_in_search(victim, scale, jax.random.fold_in(key, 0))
  rule = Stalled(scale.stall_window, scale.stall_tolerance * abs(baseline))
  identity = {"unit": "sweep", **victim.identity(), "search_seed": search_seed, **dataclasses.asdict(scale)}
  started = time.perf_counter()
  outcome = sweep_search(key, victim, EPSILONS, scale.population, EvaluatorSpec(scale.rollouts, scale.horizon),
                         Budget(max_generations=scale.sweep_max_generations), scale.chunk_generations, folder,
                         identity, stop_rule=lambda s: rule(s["logs"]["best_fitness"]), deadline=deadline,
                         should_stop=should_stop, on_chunk=on_chunk)
  if not outcome.finished:
    return None
  return {
      "unit": "sweep", "policy_seed": victim.policy_seed, "search_seed": search_seed, "epsilons": list(EPSILONS),
      "best_delta": outcome.best_delta, "in_search_fitness": outcome.in_search_fitness,
      "unattacked_in_search": baseline,
      "stop_rule": f"every lane's best improved by < {scale.stall_tolerance:.0%} of |unattacked in-search return| "
                   f"({rule.tolerance:.1f}) over {scale.stall_window} generations, or "
                   f"{scale.sweep_max_generations} generations",
      "stopped_by": outcome.stopped_by,
      "final_population": outcome.final_population,  # [K, NP, D]
      "compile_s": outcome.compile_s, "search_s": outcome.search_s,
      "wall_s": time.perf_counter() - started, "history": outcome.history,
  }


def _compare_key(search_seed: int, method_name: str) -> jax.Array:
  return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(search_seed), STREAMS["compare"]),
                            COMPARE_METHODS.index(method_name))


def _compare_method(victim: Victim, scale: RobotScale, method_name: str):
  return make_method(method_name, victim.env.action_size, COMPARE_EPSILON, population_size=scale.population)


def _compare_chunk(scale: RobotScale, batch_size: int) -> int:
  """Generations per chunk: FD scores D + 1 candidates a generation, so proportionally more of them."""
  return max(1, scale.chunk_generations * (2 * scale.population) // batch_size)


def _compare_result(victim: Victim, scale: RobotScale, search_seed: int, method_name: str, batch_size: int,
                    best_delta, best_fitness, history: dict) -> dict:
  return {
      "unit": "compare", "method": method_name, "policy_seed": victim.policy_seed, "search_seed": search_seed,
      "epsilon": COMPARE_EPSILON, "best_delta": best_delta, "in_search_fitness": best_fitness,
      "candidates_per_generation": batch_size, "generations": int(history["generation"][-1]),
      "env_steps": int(history["env_steps"][-1]), "env_step_budget": scale.compare_env_steps,
      "history": history_fields(history),
  }


def compare(victim: Victim, scale: RobotScale, search_seed: int, method_name: str, folder: Path | None = None,
            deadline: float | None = None, should_stop: Callable[[], bool] | None = None) -> dict | None:
  """One method at :data:`COMPARE_EPSILON` with ``scale.compare_env_steps``; None if stopped by the deadline
  or ``should_stop``."""
  fitness = job.build_fitness(victim, EvaluatorSpec(scale.rollouts, scale.horizon))
  method = _compare_method(victim, scale, method_name)
  identity = {"unit": f"compare-{method_name}", **victim.identity(), "search_seed": search_seed,
              **dataclasses.asdict(scale)}
  started = time.perf_counter()
  result, finished = unit_search(method, fitness, _compare_key(search_seed, method_name),
                                 Budget(max_env_steps=scale.compare_env_steps),
                                 _compare_chunk(scale, method.batch_size), folder, identity, deadline,
                                 should_stop=should_stop)
  if not finished:
    return None
  return {**_compare_result(victim, scale, search_seed, method_name, method.batch_size, result.best_params,
                            result.best_fitness, result.history),
          "compile_s": result.compile_seconds, "search_s": result.search_seconds,
          "wall_s": time.perf_counter() - started}


def compare_lanes(lanes: list[tuple[Victim, int]], scale: RobotScale, method_name: str, folder: Path | None = None,
                  deadline: float | None = None, should_stop: Callable[[], bool] | None = None) -> list[dict] | None:
  """:func:`compare` of every (victim, search seed) of ``lanes`` as lanes of one search: one batch a
  generation for all (the victims: policies of one robot in one physics and implementation). Lane l is the
  search ``compare(*lanes[l])`` runs alone, on the same episodes, up to the batch layout's floating-point
  noise. Returns each lane's unit, as :func:`compare` writes it, or None if the deadline or ``should_stop``
  stopped them.

  A lane's ``search_s`` is its share of the batch's search seconds, in proportion to its env steps (so its
  env steps over its ``search_s`` is the batch's rate); ``lanes`` records the batch: its units, env steps,
  compile and search seconds.
  """
  victims = []  # each victim once, by identity: its policy's index in the batch
  for victim, _ in lanes:
    if not any(victim is seen for seen in victims):
      victims.append(victim)
  first = victims[0]
  fitness = make_fitness(first.env, _lanes_policy(victims),
                         num_rollouts=scale.rollouts, horizon=scale.horizon,
                         lane_policies=tuple(next(i for i, seen in enumerate(victims) if seen is victim)
                                             for victim, _ in lanes))
  unit = _compare_method(first, scale, method_name)
  method = make_lanes(unit, len(lanes))
  keys = jax.numpy.stack([_compare_key(seed, method_name) for _, seed in lanes])
  identity = {"unit": f"compare-{method_name}-lanes", **dataclasses.asdict(scale),
              "lanes": [{**victim.identity(), "search_seed": seed} for victim, seed in lanes]}
  started = time.perf_counter()
  result, finished = unit_search(method, fitness, keys, Budget(max_env_steps=scale.compare_env_steps),
                                 _compare_chunk(scale, unit.batch_size), folder, identity, deadline,
                                 should_stop=should_stop)
  if not finished:
    return None
  histories = [lane_history(result, lane) for lane in range(len(lanes))]
  batch_steps = sum(int(history["env_steps"][-1]) for history in histories)
  names = [f"compare-{method_name}-p{victim.policy_seed}-s{seed}" for victim, seed in lanes]
  batch = {"units": names, "env_steps": batch_steps, "compile_s": result.compile_seconds,
           "search_s": result.search_seconds, "wall_s": time.perf_counter() - started}
  out = []
  for lane, ((victim, seed), history) in enumerate(zip(lanes, histories)):
    share = int(history["env_steps"][-1]) / batch_steps
    out.append({**_compare_result(victim, scale, seed, method_name, unit.batch_size, result.best_params[lane],
                                  float(result.best_fitness[lane]), history),
                "compile_s": result.compile_seconds * share, "search_s": result.search_seconds * share,
                "wall_s": batch["wall_s"] * share, "lanes": batch})
  return out


def _lanes_policy(victims: list[Victim]) -> PolicyLanes:
  """The victims' policies as one :class:`~mjx_attack.evaluate.PolicyLanes` (index i: victim i), once they
  are checked to share one robot, physics and implementation."""
  first = victims[0]
  for victim in victims[1:]:
    if (victim.env_name, victim.physics, victim.spec.impl) != (first.env_name, first.physics, first.spec.impl):
      raise ValueError("lanes share one robot, physics and implementation; got "
                       f"{(victim.env_name, victim.physics, victim.spec.impl)} beside "
                       f"{(first.env_name, first.physics, first.spec.impl)}")
  return PolicyLanes(tuple(victim.loaded.policy for victim in victims))


def sweep_labels(search_seeds) -> dict[str, tuple[int, int]]:
  """Rescore label -> (search seed, ε index) of every sweep's best δ."""
  return {f"de_eps_{eps}_s{s}": (s, k) for s in search_seeds for k, eps in enumerate(EPSILONS)}


def best_at_compare_epsilon(rescored: dict, search_seeds) -> str:
  """The label of the ε = 0.5 sweep δ with the lowest fresh mean return over the search seeds."""
  labels = [f"de_eps_{COMPARE_EPSILON}_s{s}" for s in search_seeds]
  return min(labels, key=lambda label: rescored["scores"][label]["mean_return"])


def score_deltas(victim: job.Victim, deltas: np.ndarray, *, num_rollouts: int, horizon: int, key: jax.Array,
                 rollouts_per_piece: int, chunk_size: int | None = None, should_stop: Callable[[], bool] | None = None,
                 policy_index: np.ndarray | None = None) -> tuple[list[dict], dict] | None:
  """Every row of ``deltas`` [C, N_a] on the same ``num_rollouts`` fresh rollouts of ``key`` (common random
  numbers; or row c on those of ``key[c]``, acting with policy ``policy_index[c]`` of the victim's lanes), in
  pieces of ``rollouts_per_piece`` rollouts a row (:func:`mjx_attack.job.rescore_in_chunks`), ``should_stop``
  polled before each (True: None); ``chunk_size`` bounds the rollouts stepped at once.

  Returns:
    (rows, timing): each row's δ and :func:`~mjx_attack.evaluate.summarize` (with reward terms and
    ``mean_return_applied_ctrl``, the return with the control cost of the applied torque), and the timing
    (``env_steps``, ``compile_s``, ``score_s``, ``wall_s``).
  """
  started = time.perf_counter()
  compile_s = []
  evaluation = job.rescore_in_chunks(victim, deltas, num_rollouts=num_rollouts, horizon=horizon, key=key,
                                     rollouts_per_chunk=rollouts_per_piece, chunk_size=chunk_size,
                                     should_stop=should_stop, on_compile=compile_s.append, policy_index=policy_index)
  if evaluation is None:
    return None
  rows = []
  for delta, row in zip(deltas, (summarize(evaluation, i) for i in range(deltas.shape[0]))):
    terms = row["reward_terms"]
    row["mean_return_applied_ctrl"] = (row["mean_return"] - terms.get("reward_ctrl", 0.0)
                                       + terms.get("reward_ctrl_applied", 0.0))
    rows.append({"delta": delta, **row})
  wall = time.perf_counter() - started
  timing = {"env_steps": int(deltas.shape[0]) * num_rollouts * horizon, "compile_s": sum(compile_s),
            "score_s": wall - sum(compile_s), "wall_s": wall}
  return rows, timing


def _score(victim: Victim, deltas: np.ndarray, scale: RobotScale, rollouts: int, key: jax.Array,
           should_stop: Callable[[], bool] | None = None,
           policy_index: np.ndarray | None = None) -> tuple[list[dict], dict] | None:
  """:func:`score_deltas` at ``scale``'s horizon, in pieces of about one sweep generation's env rollouts, at most
  :data:`MAX_BATCH` rollouts stepped at once."""
  chunk = MAX_BATCH if deltas.shape[0] * rollouts > MAX_BATCH else None
  per_piece = max(1, scale.population * scale.rollouts * len(EPSILONS) // deltas.shape[0])
  return score_deltas(victim, deltas, num_rollouts=rollouts, horizon=scale.horizon, key=key,
                      rollouts_per_piece=per_piece, chunk_size=chunk, should_stop=should_stop,
                      policy_index=policy_index)


def _rescore_key(policy_seed: int) -> jax.Array:
  return jax.random.fold_in(jax.random.PRNGKey(policy_seed), STREAMS["rescore"])


def _rescore_rows(victim: Victim, deltas: dict[str, np.ndarray]) -> tuple[list[str], np.ndarray]:
  labels = ["none", *deltas]
  return labels, np.stack([np.zeros(victim.env.action_size), *[np.asarray(d, np.float64) for d in deltas.values()]])


def _rescored(unit: str, victim: Victim, scale: RobotScale, labels: list[str], rows: list[dict], timing: dict) -> dict:
  return {"unit": unit, "policy_seed": victim.policy_seed, "policy": victim.policy, "physics": victim.physics,
          "rollouts": scale.rescore_rollouts, "scores": dict(zip(labels, rows)), **timing}


def rescore(victim: Victim, scale: RobotScale, deltas: dict[str, np.ndarray],
            should_stop: Callable[[], bool] | None = None) -> dict | None:
  """δ = 0 ('none') and every labelled δ on ``scale.rescore_rollouts`` fresh rollouts (CRN); None if
  ``should_stop`` ended it."""
  labels, matrix = _rescore_rows(victim, deltas)
  scored = _score(victim, matrix, scale, scale.rescore_rollouts, _rescore_key(victim.policy_seed), should_stop)
  return None if scored is None else _rescored("rescore", victim, scale, labels, *scored)


def transfer(victim: Victim, scale: RobotScale, deltas: dict[str, np.ndarray],
             should_stop: Callable[[], bool] | None = None) -> dict | None:
  """Other victims' best δ (labelled) scored on ``victim``, beside δ = 0, on its re-score's rollouts (so each
  pairs with :func:`rescore`'s rows); None if ``should_stop`` ended it."""
  result = transfer_lanes([(victim, deltas)], scale, should_stop)
  return None if result is None else result[0]


def transfer_lanes(lanes: list[tuple[Victim, dict[str, np.ndarray]]], scale: RobotScale,
                   should_stop: Callable[[], bool] | None = None) -> list[dict] | None:
  """:func:`transfer` of every (victim, labelled δ) of ``lanes`` in one batch (victims of one robot, physics
  and implementation, as a :class:`~mjx_attack.evaluate.PolicyLanes`): each victim's rows on its own
  re-score rollouts, so each result is the one it would be alone, up to the batch layout's floating-point
  noise. A result's timing is its share of the batch's, by rows; ``lanes`` records the batch's."""
  victims = [victim for victim, _ in lanes]
  rows_of = [_rescore_rows(victim, deltas) for victim, deltas in lanes]
  matrix = np.concatenate([rows for _, rows in rows_of])
  index = np.concatenate([np.full(len(rows), lane) for lane, (_, rows) in enumerate(rows_of)])
  keys = jax.numpy.stack([_rescore_key(victim.policy_seed) for victim in victims])[index]
  batch_victim = dataclasses.replace(victims[0], loaded=dataclasses.replace(victims[0].loaded,
                                                                          policy=_lanes_policy(victims)))
  scored = _score(batch_victim, matrix, scale, scale.rescore_rollouts, keys, should_stop, index)
  if scored is None:
    return None
  rows, timing = scored
  batch = {"units": [f"transfer-p{victim.policy_seed}" for victim in victims], **timing}
  out, first = [], 0
  for victim, (labels, own) in zip(victims, rows_of):
    share = len(own) / len(matrix)
    own_timing = {name: value * share for name, value in timing.items()}
    own_timing["env_steps"] = len(own) * scale.rescore_rollouts * scale.horizon
    result = _rescored("transfer", victim, scale, labels, rows[first:first + len(own)], own_timing)
    out.append({**result, "lanes": batch} if len(lanes) > 1 else result)
    first += len(own)
  return out


def attribution_candidates(delta: np.ndarray, epsilon: float) -> dict[str, np.ndarray]:
  """The best δ itself, each actuator alone at ±ε ('only_i+', 'only_i-'), and δ with actuator i left out."""
  delta = np.asarray(delta, np.float64)
  candidates = {"best": delta}
  for i in range(delta.size):
    for sign, name in ((1.0, "+"), (-1.0, "-")):
      alone = np.zeros_like(delta)
      alone[i] = sign * epsilon
      candidates[f"only_{i}{name}"] = alone
    without = delta.copy()
    without[i] = 0.0
    candidates[f"without_{i}"] = without
  return candidates


def attribution(victim: Victim, scale: RobotScale, delta: np.ndarray, epsilon: float = COMPARE_EPSILON,
                extra: dict[str, np.ndarray] | None = None, should_stop: Callable[[], bool] | None = None) -> dict | None:
  """The joint attribution of ``delta`` on fresh rollouts; ``extra`` δ (e.g. other seeds' best, for
  transfer) are scored on the same rollouts. None if ``should_stop`` ended it."""
  candidates = {"none": np.zeros(victim.env.action_size), **attribution_candidates(delta, epsilon), **(extra or {})}
  key = jax.random.fold_in(jax.random.PRNGKey(victim.policy_seed), STREAMS["attribution"])
  scored = _score(victim, np.stack(list(candidates.values())), scale, scale.attribution_rollouts, key, should_stop)
  if scored is None:
    return None
  rows, timing = scored
  return {"unit": "attribution", "policy_seed": victim.policy_seed, "epsilon": epsilon, "actuators": victim.actuators,
          "rollouts": scale.attribution_rollouts, "scores": dict(zip(candidates, rows)), **timing}
