"""How good a victim policy is unattacked (δ = 0): reach-T fraction with its interval, speed, return.

Used to choose a training checkpoint honestly (score every candidate on the same
selection rollouts, pick, then re-score only the pick on fresh rollouts) and to
write each shipped policy's ``quality.json``. Params are a traced argument of one
compiled scorer, so scoring ten checkpoints compiles once.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env

from mjx_attack.evaluate import Evaluation, evaluate_perturbations

# Keys of the two scorings, fixed and apart from any training seed's own stream.
SELECTION_STREAM = 0x5E1EC7
FRESH_STREAM = 0xF2E54


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
  """The Wilson score interval of a binomial proportion (95 % by default)."""
  if trials < 1:
    raise ValueError(f"a proportion needs at least one trial, got {trials}")
  p = successes / trials
  centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
  half = z / (1 + z * z / trials) * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
  return max(0.0, centre - half), min(1.0, centre + half)


def summarize_unattacked(lengths: np.ndarray, returns: np.ndarray, speeds: np.ndarray, diverged: np.ndarray,
                         horizon: int) -> dict:
  """Quality numbers of a set of unattacked episodes (arrays [n])."""
  lengths, returns, speeds, diverged = map(np.asarray, (lengths, returns, speeds, diverged))
  reached = int(np.sum(lengths == horizon))
  fell = (lengths < horizon) & ~diverged
  low, high = wilson_interval(reached, lengths.size)
  return {
      "num_rollouts": int(lengths.size),
      "horizon": horizon,
      "mean_return": float(np.mean(returns)),
      "std_return": float(np.std(returns)),
      "fraction_reaching_horizon": reached / lengths.size,
      "fraction_reaching_horizon_wilson95": [low, high],
      "fall_rate": float(np.mean(fell)),
      "mean_time_to_fall_steps": float(np.mean(lengths[fell])) if fell.any() else None,
      "mean_episode_length": float(np.mean(lengths)),
      "mean_forward_speed_m_per_s": float(np.mean(speeds)),
      "num_diverged": int(np.sum(diverged)),
  }


def make_scorer(env: Env, make_policy: Callable[[Any], Callable], *, num_rollouts: int,
                horizon: int) -> Callable[[Any, jax.Array], Evaluation]:
  """A jitted ``score(params, key) -> Evaluation`` of one unattacked candidate over M rollouts.

  ``make_policy(params)`` builds the ``obs -> action`` function inside the trace.
  """

  def score(params, key):
    zero = jnp.zeros((1, env.action_size))
    return evaluate_perturbations(key, env, make_policy(params), zero, num_rollouts=num_rollouts, horizon=horizon)

  return jax.jit(score)


def score_policy(scorer: Callable, params: Any, key: jax.Array, repeats: int = 1) -> dict:
  """``repeats`` batches of the scorer's M rollouts (keys split from ``key``), summarized together."""
  parts = [scorer(params, k) for k in jax.random.split(key, repeats)]
  take = lambda field: np.concatenate([np.asarray(getattr(e, field))[0] for e in parts])
  return summarize_unattacked(take("lengths"), take("returns"), take("mean_speed"), take("diverged"),
                              parts[0].horizon)


@dataclasses.dataclass(frozen=True)
class Selection:
  """The checkpoint chosen among candidates, and every candidate's selection score."""

  index: int
  scores: list[dict]


def select_checkpoint(scorer: Callable, candidates: Sequence[Any], key: jax.Array, *, speed_floor: float,
                      repeats: int = 1) -> Selection:
  """Scores every candidate on the same rollouts (``key``) and picks the highest reach-T fraction
  among those at least ``speed_floor`` m/s fast (mean return breaks ties); if none is that fast,
  the fastest."""
  scores = [score_policy(scorer, params, key, repeats) for params in candidates]
  fast = [i for i, s in enumerate(scores) if s["mean_forward_speed_m_per_s"] >= speed_floor]
  if fast:
    index = max(fast, key=lambda i: (scores[i]["fraction_reaching_horizon"], scores[i]["mean_return"]))
  else:
    index = max(range(len(scores)), key=lambda i: scores[i]["mean_forward_speed_m_per_s"])
  return Selection(index, scores)


def stream_key(seed: int, stream: int) -> jax.Array:
  """The key of one scoring stream for a training seed (selection or fresh)."""
  return jax.random.fold_in(jax.random.PRNGKey(stream), seed)
