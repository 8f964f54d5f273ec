"""How an experiment unit searches: checkpointed, with a deadline and a stop rule; and the ε sweep's core.

* :func:`unit_search`: :func:`mjx_attack.job.checkpointed_search`, resumed from its folder, stopped by a
  wall-clock deadline, a stop rule or a signal.
* :func:`sweep_search`: DE at K attack strengths as lanes of one :func:`~mjx_attack.search.make_sweep`
  (every ε's generation in one batch, one compile). The reproduction's and the audit's ε sweep
  (:func:`mjx_attack.experiments.units.sweep`) and the hardening's attacks (:mod:`mjx_attack.harden`) are
  this one search at their own sizes, keys and stop rules.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np

from mjx_attack import job
from mjx_attack.search import Budget, DEConfig, make_de, make_sweep
from mjx_attack.spec import EvaluatorSpec

HISTORY_FIELDS = ("generation", "best_fitness", "generation_best", "num_diverged", "rollouts", "env_steps",
                  "elapsed_s")  # what every search unit records of its history


def history_fields(history: dict) -> dict:
  """The :data:`HISTORY_FIELDS` of a search's history (:func:`~mjx_attack.search.run_search`)."""
  return {name: history[name] for name in HISTORY_FIELDS}


class Stalled:
  """Host-side stop rule: every lane's best improved by < ``tolerance`` over ``window`` generations."""

  def __init__(self, window: int, tolerance: float):
    self.window, self.tolerance, self.stalled = window, tolerance, False

  def __call__(self, best_fitness: list) -> bool:
    best = np.asarray(best_fitness, np.float64)  # [G] or [G, K]
    if best.shape[0] <= self.window:
      return False
    gain = best[-self.window - 1] - best[-1]  # lower is better: how much the last window improved
    self.stalled = bool(np.all(gain < self.tolerance))
    return self.stalled


def unit_search(method, fitness, key: jax.Array, budget: Budget, chunk: int, folder: Path | None, identity: dict,
                deadline: float | None = None, stop_rule: Callable[[dict], bool] | None = None,
                should_stop: Callable[[], bool] | None = None, on_chunk: Callable[[int], None] | None = None):
  """:func:`mjx_attack.job.checkpointed_search` (resumed from ``folder``, ``chunk`` generations a jitted call)
  with a wall-clock ``deadline`` (``time.time()`` seconds), an optional ``stop_rule`` (of the snapshot), and
  ``should_stop`` (a signal, polled after every chunk); ``on_chunk`` gets the generations done.

  Returns:
    (SearchResult, finished): finished is False when the deadline or ``should_stop`` stopped it (resumable);
    a search the rule ended is finished, ``stopped_by`` 'stalled'.
  """
  flags = {"deadline": False, "rule": False}

  def check(snapshot):
    flags["rule"] = flags["rule"] or (stop_rule is not None and stop_rule(snapshot))
    flags["deadline"] = flags["deadline"] or (deadline is not None and time.time() > deadline)
    if on_chunk is not None:
      on_chunk(int(snapshot["generation"]))

  stopped = should_stop or (lambda: False)
  result = job.checkpointed_search(method, fitness, key, budget, chunk=chunk, folder=folder, identity=identity,
                                   resume=True, on_chunk=check,
                                   should_stop=lambda: flags["deadline"] or flags["rule"] or stopped())
  if flags["rule"] and not flags["deadline"]:
    result.stopped_by = "stalled"
  return result, result.stopped_by != "interrupted"


@dataclasses.dataclass(frozen=True)
class SweepOutcome:
  """A (possibly unfinished) DE search at K attack strengths.

  Attributes:
    finished: False if a deadline or a signal paused it (called again, it resumes).
    stopped_by: why it ended ('generations', 'stalled', 'interrupted', ...).
    best_delta: [K, N_a] the best δ of each ε lane.
    in_search_fitness: [K] its mean return inside the search.
    final_population: [K, NP, N_a] each lane's last population, in δ units.
    history: :data:`HISTORY_FIELDS`, per generation ([G] or [G, K]).
    compile_s / search_s: this process's compile seconds; search seconds of all pieces.
  """

  finished: bool
  stopped_by: str
  best_delta: np.ndarray
  in_search_fitness: np.ndarray
  final_population: np.ndarray
  history: dict
  compile_s: float
  search_s: float


def sweep_search(key: jax.Array, victim: job.Victim, epsilons: Sequence[float], population: int,
                 evaluator: EvaluatorSpec, budget: Budget, chunk: int, folder: Path | None, identity: dict, *,
                 stop_rule: Callable[[dict], bool] | None = None, deadline: float | None = None,
                 should_stop: Callable[[], bool] | None = None,
                 on_chunk: Callable[[int], None] | None = None) -> SweepOutcome:
  """DE with NP ``population`` against ``victim`` at every ε of ``epsilons`` (one lane each, one batch a
  generation), scored on ``evaluator``'s M rollouts of T steps, for ``budget``.

  Args:
    key: the search's PRNG key.
    chunk: generations per jitted call (a checkpoint in ``folder``, if given, after each).
    identity: JSON-able description of the search kept with the checkpoint (:func:`unit_search`); a
      checkpoint of another identity is refused.
    stop_rule, deadline, should_stop, on_chunk: as :func:`unit_search`.
  """
  method = make_sweep(lambda eps: make_de(victim.env.action_size, DEConfig(eps, population)), epsilons)
  fitness = job.build_fitness(victim, evaluator)
  result, finished = unit_search(method, fitness, key, budget, chunk, folder, identity, deadline, stop_rule,
                                 should_stop, on_chunk)
  population_units = np.asarray(jax.device_get(result.state).lanes.population)  # [K, NP, N_a] in units of ε
  return SweepOutcome(
      finished=finished, stopped_by=result.stopped_by, best_delta=result.best_params,
      in_search_fitness=result.best_fitness,
      final_population=population_units * np.asarray(epsilons)[:, None, None],
      history=history_fields(result.history), compile_s=result.compile_seconds, search_s=result.search_seconds)
