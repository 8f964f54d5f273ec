"""Racing DE (``de-race``): Alg. 2's generation, with each trial–target comparison stopped once it is decided.

Alg. 2 scores each trial and its target on M fresh common rollouts every
generation (2·NP·M rollouts). Many comparisons are clear long before M. Here a
generation's pairs are rolled out in stages: by the end of stage k a pair has
n_k = round(s_k · M) common rollouts (``stages`` s = (0.1, 0.3, 1.0): 10, 30
and 100 of M = 100), each stage on fresh rollouts shared by trial and target
(common random numbers). After every stage but the last a paired t-test on the
pair's n_k per-rollout differences (trial − target return) stops the pairs it
decides; undecided ones go on, up to M. The selection is DE's (trial ≤ target on
their means over the same rollouts), unchanged.

The sequential test and its error rate. Pair i stops after stage k < K when
|t_k| > t_{n_k − 1}(1 − α / (2(K − 1))): a two-sided test at level α / (K − 1) at
each of the K − 1 interim looks (Bonferroni; α = ``error_rate``, default 0.05).
For normal paired differences, whatever a pair's true mean difference μ, the
probability that it stops early with the sign opposite to μ is at most α / 2, and
at μ = 0 (the case where a comparison is hardest) the probability that it stops
early at all is at most α. A race's decision can differ from the one full-M DE
makes on the same rollouts only for a pair stopped early; tests/test_de_race.py
measures that disagreement on a synthetic objective of known noise, at μ = 0
and over a spread of μ, and checks that it stays within α. A pair one of whose
members diverged is decided at once (that member loses, as in DE).

Fixed shapes, no pair cut short. A stage after the first rolls out the smallest
of a few fixed pair counts, its tiers (``tiers`` × NP, default 25 % and 100 %),
that holds every pair still running, chosen by ``lax.switch``: each tier is a
program of fixed shape, compiled once, and only the chosen one runs. So the
generation is one jitted program whatever the decisions, every undecided pair
goes on to M, and a generation steps 2 · Σ_k tier_k · (n_k − n_{k−1}) rollouts,
which the evaluation reports and the driver's history records. The price is
compilation: one evaluator for the first stage and one per tier for each later
stage.

The best so far. It is kept only over candidates rolled out all M times, as in
Alg. 2, so a lucky short estimate is never reported as the best. At every look,
the running pair holding the lowest running mean is kept running (not stopped)
while that mean beats the best so far, so a possible new best is confirmed on M
rollouts.

The objective must give per-rollout returns (``returns`` [B, m], as
:class:`mjx_attack.evaluate.Evaluation` does) and be resizable to m rollouts (a
dataclass with a ``num_rollouts`` field, as :class:`mjx_attack.fitness.Fitness`
is, or an object with ``with_rollouts(m)``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from mjx_attack.search.base import SearchMethod, sanitize_fitness
from mjx_attack.search.de import DEConfig, DEState, make_de
from mjx_attack.search.objective import objective_sizes


@dataclasses.dataclass(frozen=True)
class DERaceConfig(DEConfig):
  """DE (Alg. 2's constants) with racing: ``stages`` (cumulative shares of M, increasing, the last 1.0),
  ``tiers`` (the shares of the NP pairs a later stage may roll out; 1.0 is always one) and ``error_rate`` α of
  the test."""

  stages: tuple[float, ...] = (0.1, 0.3, 1.0)
  tiers: tuple[float, ...] = (0.25, 1.0)
  error_rate: float = 0.05

  def __post_init__(self):
    super().__post_init__()
    if not self.rescore_targets:
      raise ValueError("de-race compares each trial with its target on common rollouts: rescore_targets must be True")
    stages, tiers = tuple(self.stages), tuple(self.tiers)
    if not stages or any(not 0 < s <= 1 for s in stages) or any(b <= a for a, b in zip(stages, stages[1:])) \
        or stages[-1] != 1.0:
      raise ValueError(f"de-race stages must increase in (0, 1] and end at 1.0 (shares of M), got {list(stages)}")
    if not tiers or any(not 0 < t <= 1 for t in tiers) or 1.0 not in tiers:
      raise ValueError(f"de-race tiers must be shares of NP in (0, 1], 1.0 among them, got {list(tiers)}")
    if not (isinstance(self.error_rate, (int, float)) and 0 < self.error_rate < 1):
      raise ValueError(f"de-race error_rate α must be in (0, 1), got {self.error_rate!r}")


class StagePlan(NamedTuple):
  """A race's static sizes at M rollouts: per stage the cumulative rollouts n_k and the new ones, (all but the
  last) the |t| above which a pair is decided, and the pair counts a later stage may roll out (ascending, NP
  last)."""

  counts: tuple[int, ...]
  new: tuple[int, ...]
  critical: tuple[float, ...]
  tiers: tuple[int, ...]

  def stepped_rollouts(self, running: tuple[int, ...]) -> int:
    """Rollouts a generation steps when ``running`` [k] pairs are left for each stage (the first: NP)."""
    return 2 * sum(self.tier_of(r) * m for r, m in zip(running, self.new))

  def tier_of(self, running: int) -> int:
    """The smallest tier holding ``running`` pairs (0 for none)."""
    return 0 if running == 0 else min(t for t in self.tiers if t >= running)


def stage_plan(config: DERaceConfig, num_rollouts: int) -> StagePlan:
  """The stages at M = ``num_rollouts``: n_k = max(2, round(s_k · M)); a stage that would add no rollout is
  dropped, so at small M there are fewer looks (M ≤ 2: none, plain Alg. 2)."""
  from scipy.stats import t as student_t

  counts = []
  for share in config.stages:
    n = num_rollouts if share == 1.0 else max(2, round(share * num_rollouts))
    if n <= (counts[-1] if counts else 0) or n > num_rollouts:
      continue
    counts.append(n)
  looks = len(counts) - 1
  critical = tuple(float(student_t.ppf(1 - config.error_rate / (2 * looks), n - 1)) for n in counts[:-1])
  new = tuple(b - a for a, b in zip([0, *counts[:-1]], counts))
  tiers = tuple(sorted({max(1, math.ceil(t * config.population_size)) for t in config.tiers}))
  return StagePlan(tuple(counts), new, critical, tiers)


@struct.dataclass
class RaceCounters:
  """Cumulative over generations."""

  stopped: jax.Array  # [K] pairs stopped by the test after each stage (the last: none)
  needed_rollouts: jax.Array  # [] rollouts of running pairs (of the stepped ones, those of use)


@struct.dataclass
class DERaceState:
  de: DEState
  full: jax.Array  # [2·NP] the last evaluation's candidates that got all M rollouts
  counters: RaceCounters

  @property
  def best(self):
    return self.de.best

  @property
  def population(self) -> jax.Array:
    return self.de.population


@struct.dataclass
class RaceScore:
  """A generation's scores as the driver reads them."""

  mean_return: jax.Array  # [2·NP] mean over the rollouts each got; NaN where one diverged
  diverged: jax.Array  # [2·NP] diverged rollouts
  rollouts: jax.Array  # [] rollouts stepped (running pairs and the tiers' padding)
  living_fraction: jax.Array  # [2·NP]


@struct.dataclass
class _Tally:
  """Per pair (trial row 0, target row 1) what the stages so far gave."""

  returns: jax.Array  # [2, NP] summed returns
  squares: jax.Array  # [NP] summed squared differences trial − target
  differences: jax.Array  # [NP] summed differences
  diverged: jax.Array  # [2, NP] diverged rollouts
  living: jax.Array  # [2, NP] summed living fraction × rollouts
  count: jax.Array  # [NP] rollouts


def _resized(objective, num_rollouts: int):
  if hasattr(objective, "with_rollouts"):
    return objective.with_rollouts(num_rollouts)
  if dataclasses.is_dataclass(objective) and "num_rollouts" in {f.name for f in dataclasses.fields(objective)}:
    return dataclasses.replace(objective, num_rollouts=num_rollouts)
  raise ValueError("de-race needs an objective it can resize (a dataclass with a num_rollouts field, such as "
                   "mjx_attack.fitness.Fitness, or one with with_rollouts(m))")


def _score_stage(objective, key, deltas: jax.Array, num_rollouts: int):
  """([B, m] returns, [B] diverged rollouts, [B] living fraction) of ``deltas`` on m fresh common rollouts."""
  scored = _resized(objective, num_rollouts)(key, deltas)
  returns = getattr(scored, "returns", None)
  if returns is None:
    raise ValueError("de-race needs per-rollout returns from its objective (an Evaluation's returns [B, M])")
  returns = jnp.asarray(returns, jnp.float32).reshape(deltas.shape[0], num_rollouts)
  diverged = getattr(scored, "diverged", None)
  diverged = (jnp.zeros(deltas.shape[0], jnp.int32) if diverged is None
              else jnp.sum(jnp.asarray(diverged).reshape(deltas.shape[0], -1), axis=1, dtype=jnp.int32))
  living = getattr(scored, "living_fraction", None)
  living = jnp.full(deltas.shape[0], jnp.nan) if living is None else jnp.asarray(living, jnp.float32)
  return returns, diverged, living


def _add(tally: _Tally, index: jax.Array, selected: jax.Array, returns, diverged, living) -> _Tally:
  """``tally`` with a stage's results of the pairs ``index`` [c] added where ``selected`` [c]."""
  size = index.shape[0]
  returns = returns.reshape(2, size, -1)  # trials, then targets
  difference = returns[0] - returns[1]  # [c, m]
  keep = selected.astype(jnp.float32)
  add = lambda total, value: total.at[..., index].add(value * keep)
  return _Tally(
      returns=add(tally.returns, returns.sum(axis=-1)), squares=add(tally.squares, (difference ** 2).sum(axis=-1)),
      differences=add(tally.differences, difference.sum(axis=-1)),
      diverged=tally.diverged.at[:, index].add(diverged.reshape(2, size) * selected.astype(jnp.int32)),
      living=add(tally.living, living.reshape(2, size) * returns.shape[-1]),
      count=tally.count.at[index].add(returns.shape[-1] * selected.astype(jnp.int32)))


def _t_statistic(tally: _Tally) -> jax.Array:
  """[NP] |t| of the paired differences so far (inf: a nonzero mean without spread; NaN: no difference)."""
  n = jnp.maximum(tally.count, 2).astype(jnp.float32)
  mean = tally.differences / n
  variance = jnp.maximum(tally.squares - n * mean ** 2, 0.0) / (n - 1)
  return jnp.abs(mean) / jnp.sqrt(variance / n)


def _running_means(tally: _Tally) -> jax.Array:
  """[2, NP] mean return of each member over its rollouts so far (+inf where it diverged)."""
  means = tally.returns / jnp.maximum(tally.count, 1)
  return jnp.where(tally.diverged > 0, jnp.inf, means)


def _look(tally: _Tally, running: jax.Array, critical: float, best_fitness: jax.Array):
  """After a stage: (pairs that stay running [NP], pairs the test stopped [NP])."""
  decided = (_t_statistic(tally) > critical) | jnp.any(tally.diverged > 0, axis=0)
  means = jnp.where(running[None, :], _running_means(tally), jnp.inf)
  leader = jnp.argmin(jnp.min(means, axis=0))
  promoted = (jnp.arange(running.shape[0]) == leader) & (jnp.min(means) < best_fitness)
  stays = running & (~decided | promoted)
  return stays, running & ~stays


def _stage(objective, key: jax.Array, trials: jax.Array, targets: jax.Array, tally: _Tally, running: jax.Array,
           pairs: int, new: int) -> tuple[_Tally, jax.Array]:
  """``tally`` with ``new`` more rollouts of the running pairs, ``pairs`` ≥ their count rolled out (running ones
  first, the rest padding); and the rollouts stepped."""
  if pairs == 0:
    return tally, jnp.int32(0)
  index = jnp.argsort(~running, stable=True)[:pairs] if pairs < running.shape[0] else jnp.arange(running.shape[0])
  deltas = jnp.concatenate([trials[index], targets[index]])
  return _add(tally, index, running[index], *_score_stage(objective, key, deltas, new)), jnp.int32(2 * pairs * new)


def race_pairs(objective, key: jax.Array, trials: jax.Array, targets: jax.Array, plan: StagePlan,
               best_fitness: jax.Array):
  """Rolls out the pairs (trials [NP, D], targets [NP, D]) in ``plan``'s stages.

  Returns:
    (RaceScore of the 2·NP candidates, trials first; full [2·NP]: rolled out M times; stopped [K] pairs the test
    stopped after each stage; rollouts of running pairs []).
  """
  size = trials.shape[0]
  zeros = jnp.zeros((2, size), jnp.float32)
  tally = _Tally(zeros, zeros[0], zeros[0], jnp.zeros((2, size), jnp.int32), zeros, jnp.zeros(size, jnp.int32))
  running = jnp.ones(size, bool)
  stopped, stepped, needed = [], jnp.int32(0), jnp.int32(0)
  tiers = (0, *plan.tiers)
  for k, new in enumerate(plan.new):
    stage_key = jax.random.fold_in(key, k)
    needed += 2 * new * jnp.sum(running, dtype=jnp.int32)
    if k == 0:
      tally, rollouts = _stage(objective, stage_key, trials, targets, tally, running, size, new)
    else:  # the smallest tier that holds every running pair
      tier = jnp.searchsorted(jnp.asarray(tiers), jnp.sum(running, dtype=jnp.int32))
      branches = [lambda t, r, pairs=pairs, key=stage_key, new=new: _stage(objective, key, trials, targets, t, r, pairs, new)
                  for pairs in tiers]
      tally, rollouts = jax.lax.switch(tier, branches, tally, running)
    stepped += rollouts
    if k < len(plan.critical):
      running, stopped_now = _look(tally, running, plan.critical[k], best_fitness)
      stopped.append(jnp.sum(stopped_now, dtype=jnp.int32))
  stopped.append(jnp.int32(0))
  count = jnp.maximum(tally.count, 1)
  means = jnp.where(tally.diverged > 0, jnp.nan, tally.returns / count)
  score = RaceScore(means.reshape(-1), tally.diverged.reshape(-1), stepped, (tally.living / count).reshape(-1))
  full = jnp.tile(tally.count == plan.counts[-1], 2)
  return score, full, jnp.stack(stopped), needed


def make_de_race(dimension: int, config: DERaceConfig) -> SearchMethod:
  """``de-race``: DE's ask and selection (:func:`~mjx_attack.search.make_de`), the race as its evaluation."""
  de = make_de(dimension, config)
  size = config.population_size
  stages = len(config.stages)

  def init(key: jax.Array) -> DERaceState:
    counters = RaceCounters(jnp.zeros(stages, jnp.int32), jnp.int32(0))
    return DERaceState(de.init(key), jnp.zeros(2 * size, bool), counters)

  def ask(key: jax.Array, state: DERaceState):
    candidates, inner = de.ask(key, state.de)
    return candidates, state.replace(de=inner)

  def evaluate(key: jax.Array, state: DERaceState, candidates: jax.Array, objective) -> tuple[RaceScore, Any]:
    plan = stage_plan(config, objective_sizes(objective)[0])
    score, full, stopped, needed = race_pairs(objective, key, candidates[:size], candidates[size:], plan,
                                              state.de.best.fitness)
    stopped = jnp.zeros(stages, jnp.int32).at[:stopped.shape[0]].set(stopped)
    c = state.counters
    return score, state.replace(full=full, counters=RaceCounters(c.stopped + stopped,
                                                                 c.needed_rollouts + needed))

  def tell(state: DERaceState, candidates: jax.Array, fitness: jax.Array) -> DERaceState:
    inner = de.tell(state.de, candidates, fitness)
    # The best only over candidates rolled out M times (the module docstring).
    best = state.de.best.update(candidates, jnp.where(state.full, sanitize_fitness(fitness), jnp.inf))
    return state.replace(de=inner.replace(best=best))

  return SearchMethod("de-race", init, ask, tell, 2 * size, dimension, evaluate=evaluate)


__all__ = ["DERaceConfig", "DERaceState", "RaceCounters", "RaceScore", "StagePlan", "make_de_race", "race_pairs",
           "stage_plan"]
