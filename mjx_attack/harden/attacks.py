"""The attacks a hardening run uses: DE on one policy at K attack strengths, resumable, and its re-score.

One DE per ε, stacked as lanes of :func:`~mjx_attack.search.make_sweep` (every
lane's candidates in one batch, one compile), scored by
:func:`~mjx_attack.evaluate.make_fitness`, run by
:func:`~mjx_attack.search.run_search`; with a checkpoint folder it saves after
every chunk (:mod:`mjx_attack.checkpoint`) and continues from there. Re-scoring
puts every δ of interest on the same fresh rollouts in one call.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np
from brax.envs.base import Env

from mjx_attack.evaluate import Policy, make_fitness
from mjx_attack.experiments.units import HISTORY_FIELDS
from mjx_attack.job import checkpointed_search
from mjx_attack.job import rescore as job_rescore
from mjx_attack.presets import AttackSizes
from mjx_attack.search import Budget, DEConfig, make_de, make_sweep


@dataclasses.dataclass(frozen=True)
class AttackConfig:
  """Sizes of one DE attack and of its re-score.

  Attributes:
    population: DE's NP.
    rollouts: M, rollouts per candidate in the search.
    horizon: T, steps per rollout (search and re-score).
    generations: DE generations (the budget).
    rescore_rollouts: fresh rollouts per δ in the re-score.
    chunk: generations per jitted call: how often a checkpoint is saved and the
      piece's time is checked.
    chunk_size: if set, at most this many rollouts are stepped at once (bounds
      device memory; see :func:`~mjx_attack.evaluate.evaluate_perturbations`).
  """

  population: int
  rollouts: int
  horizon: int
  generations: int
  rescore_rollouts: int
  chunk: int = 2
  chunk_size: int | None = None

  def __post_init__(self):
    for name in ("rollouts", "horizon", "generations", "rescore_rollouts", "chunk"):
      value = getattr(self, name)
      if not isinstance(value, int) or value < 1:
        raise ValueError(f"AttackConfig.{name} must be an integer >= 1, got {value!r}")
    if not isinstance(self.population, int) or self.population < 3:
      raise ValueError(f"AttackConfig.population (DE's NP) must be an integer >= 3, got {self.population!r}")
    if self.chunk_size is not None and (not isinstance(self.chunk_size, int) or self.chunk_size < 1):
      raise ValueError(f"AttackConfig.chunk_size must be an integer >= 1 or None, got {self.chunk_size!r}")

  @classmethod
  def from_sizes(cls, sizes: AttackSizes) -> AttackConfig:
    """The attack of a preset's sizes (:mod:`mjx_attack.presets`), their population resolved."""
    return cls(population=sizes.population, rollouts=sizes.rollouts, horizon=sizes.horizon,
               generations=sizes.generations, rescore_rollouts=sizes.rescore_rollouts, chunk=sizes.chunk)


@dataclasses.dataclass(frozen=True)
class AttackOutcome:
  """A (possibly unfinished) DE sweep.

  Attributes:
    complete: whether the generation budget was spent (False: paused, resumable).
    best_delta: [K, N_a] the best δ of each ε lane.
    in_search_fitness: [K] its mean return inside the search.
    final_population: [K, NP, N_a] each lane's last population, in δ units.
    history: per-generation arrays ([G] or [G, K]), see :func:`run_search`.
    compile_s / search_s: this process's compile time; search seconds of all pieces.
  """

  complete: bool
  best_delta: np.ndarray
  in_search_fitness: np.ndarray
  final_population: np.ndarray
  history: dict
  compile_s: float
  search_s: float

  def to_json(self) -> dict:
    return {"complete": self.complete, "best_delta": self.best_delta, "in_search_fitness": self.in_search_fitness,
            "history": self.history, "compile_s": self.compile_s, "search_s": self.search_s}


def attack_sweep(key: jax.Array, env: Env, policy: Policy, epsilons: Sequence[float], config: AttackConfig, *,
                 checkpoint_dir: Path | None = None, identity: dict | None = None,
                 should_stop: Callable[[], bool] | None = None) -> AttackOutcome:
  """DE against ``policy`` at every ε of ``epsilons`` (one lane each), for ``config.generations``.

  Args:
    key: the search's PRNG key (generation g draws from ``fold_in``; see run_search).
    env / policy: the robot and the deterministic victim.
    epsilons: the K attack strengths.
    config: the sizes.
    checkpoint_dir: if given, the search saves here after every chunk and, when
      a checkpoint is there, continues from it.
    identity: JSON-able description of this attack (policy, seed, ...) kept in
      the checkpoint; a checkpoint of another identity raises ValueError.
    should_stop: polled before every chunk; True pauses the search (resumable).
  """
  dimension = env.action_size
  sweep = make_sweep(lambda eps: make_de(dimension, DEConfig(eps, config.population)), epsilons)
  fitness = make_fitness(env, policy, num_rollouts=config.rollouts, horizon=config.horizon,
                         chunk_size=config.chunk_size)
  run_config = {"attack": dataclasses.asdict(config), "epsilons": list(epsilons), **(identity or {})}
  result = checkpointed_search(sweep, fitness, key, Budget(max_generations=config.generations), chunk=config.chunk,
                               folder=checkpoint_dir, identity=run_config, resume=True, should_stop=should_stop)
  state = jax.device_get(result.state)
  final_population = np.asarray(state.lanes.population) * np.asarray(state.epsilon)[:, None, None]
  return AttackOutcome(
      complete=result.stopped_by != "interrupted",
      best_delta=np.asarray(result.best_params), in_search_fitness=np.asarray(result.best_fitness, np.float64),
      final_population=final_population, history={name: result.history[name] for name in HISTORY_FIELDS},
      compile_s=result.compile_seconds, search_s=result.search_seconds)


def rescore(key: jax.Array, env: Env, policy: Policy, deltas: np.ndarray, *, num_rollouts: int, horizon: int,
            keep_rollouts: bool = True, chunk_size: int | None = None) -> list[dict]:
  """Each δ of ``deltas`` [C, N_a] on the same ``num_rollouts`` rollouts of ``key``, summarized
  (:func:`mjx_attack.job.rescore`). ``keep_rollouts=False`` drops the per-rollout returns and lengths."""
  summaries = job_rescore(env, policy, deltas, num_rollouts=num_rollouts, horizon=horizon, key=key,
                          chunk_size=chunk_size)
  if not keep_rollouts:
    summaries = [{k: v for k, v in s.items() if k not in ("returns", "lengths")} for s in summaries]
  return summaries


def retained_fraction(attacked_return: float, unattacked_return: float) -> float | None:
  """attacked / unattacked mean return (None when the unattacked return is not positive)."""
  if not unattacked_return > 0 or not np.isfinite(attacked_return):
    return None
  return float(attacked_return / unattacked_return)
