"""The attacks a hardening run uses: the experiments' ε sweep on one policy, at a preset's attack sizes.

The search is :func:`mjx_attack.experiments.searches.sweep_search`, the one the reproduction's and the
audit's ε sweep runs: DE at K ε as lanes of one search (every lane's candidates in one batch, one compile),
checkpointed after every chunk and continued from there. The re-score is the experiments' too
(:func:`mjx_attack.experiments.units.score_deltas`): every δ on the same fresh rollouts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np

from mjx_attack import job
from mjx_attack.experiments.searches import SweepOutcome, sweep_search
from mjx_attack.experiments.units import score_deltas
from mjx_attack.presets import AttackSizes
from mjx_attack.search import Budget
from mjx_attack.spec import EvaluatorSpec, VictimSpec


def load_victim(env_name: str, policy: str | Path, physics: str, impl: str) -> job.Victim:
  """The policy ``policy`` (shipped name or checkpoint folder) on ``env_name`` in ``physics`` and ``impl``."""
  return job.load_victim(VictimSpec(env_name, str(policy), physics, impl))


def attack_sweep(key: jax.Array, victim: job.Victim, epsilons: Sequence[float], sizes: AttackSizes, *,
                 checkpoint_dir: Path | None = None, identity: dict | None = None, rollout_chunk: int | None = None,
                 should_stop: Callable[[], bool] | None = None) -> SweepOutcome:
  """DE against ``victim`` at every ε of ``epsilons`` (one lane each) for ``sizes.generations`` generations.

  Args:
    key: the search's PRNG key.
    sizes: NP (resolved), M, T, the generations and the generations per chunk.
    checkpoint_dir: if given, the search saves here after every chunk and, when a checkpoint is there,
      continues from it.
    identity: what else the attack belongs to (seed, round, ...), kept in the checkpoint beside the sizes,
      the ε and the victim's identity (policy, its sha256, physics, impl); a checkpoint of another identity
      raises ValueError.
    rollout_chunk: at most this many rollouts stepped at once (None: a whole generation).
    should_stop: polled after every chunk; True pauses the search (resumable).
  """
  if sizes.population is None:
    raise ValueError("attack_sweep needs a resolved population (AttackSizes.for_robot)")
  run_identity = {"attack": dataclasses.asdict(sizes), "rollout_chunk": rollout_chunk, "epsilons": list(epsilons),
                  **victim.identity(), **(identity or {})}
  return sweep_search(key, victim, epsilons, sizes.population,
                      EvaluatorSpec(sizes.rollouts, sizes.horizon, rollout_chunk),
                      Budget(max_generations=sizes.generations), sizes.chunk, checkpoint_dir, run_identity,
                      should_stop=should_stop)


def rescore(victim: job.Victim, deltas: np.ndarray, *, num_rollouts: int, horizon: int, key: jax.Array,
            rollout_chunk: int | None = None, keep_rollouts: bool = True) -> tuple[list[dict], dict]:
  """Each δ of ``deltas`` [C, N_a] on the same ``num_rollouts`` fresh rollouts of ``key``, in one batch
  (:func:`~mjx_attack.experiments.units.score_deltas`): its summary (without the δ itself;
  ``keep_rollouts=False`` drops the per-rollout returns and lengths too), and the timing (env steps, compile
  and scoring seconds)."""
  rows, timing = score_deltas(victim, np.asarray(deltas), num_rollouts=num_rollouts, horizon=horizon, key=key,
                              rollouts_per_piece=num_rollouts, chunk_size=rollout_chunk)
  dropped = {"delta"} if keep_rollouts else {"delta", "returns", "lengths"}
  return [{name: value for name, value in row.items() if name not in dropped} for row in rows], timing


def retained_fraction(attacked_return: float, unattacked_return: float) -> float | None:
  """attacked / unattacked mean return (None when the unattacked return is not positive)."""
  if not unattacked_return > 0 or not np.isfinite(attacked_return):
    return None
  return float(attacked_return / unattacked_return)
