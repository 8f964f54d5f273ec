"""Compaction: the same results as the plain loop, with fallen rollouts' physics skipped; when to switch it on.

The loop logic is tested on a toy step function that counts how often each
rollout is stepped (no MJX, compiles in a second); one MJX test checks that the
evaluator's results on the Ant are the plain loop's. The automatic switch is
tested on search histories (no compile) and against the benchmark it cites.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_attack.compaction import (COMPACTED, MEASURED_CROSSOVER, PLAIN, Compaction, CompactionPolicy, Rollout,
                                   measured_crossover, prefix_sizes, run_compacted)

ROOT = Path(__file__).resolve().parents[1]


def toy_step(rollout: Rollout, delta: jax.Array) -> Rollout:
  """A rollout that earns delta[0] per step and falls after ``die_at`` steps; ``calls`` counts physics steps."""
  state = rollout.state
  counted = rollout.alive
  length = rollout.length + counted.astype(jnp.int32)
  return Rollout(
      state={"calls": state["calls"] + 1, "die_at": state["die_at"]},
      alive=counted & (length < state["die_at"]),
      total=rollout.total + jnp.where(counted, delta[0], 0.0),
      length=length,
      diverged=rollout.diverged,
      speed=rollout.speed,
      fell=rollout.fell | (counted & (length >= state["die_at"])),
  )


def toy_start(die_at) -> Rollout:
  count = len(die_at)
  return Rollout({"calls": jnp.zeros(count, jnp.int32), "die_at": jnp.asarray(die_at, jnp.int32)},
                 jnp.ones(count, bool), jnp.zeros(count), jnp.zeros(count, jnp.int32), jnp.zeros(count, bool),
                 jnp.zeros(count), jnp.zeros(count, bool))


def run_toy(die_at, horizon, config):
  deltas = jnp.arange(1.0, len(die_at) + 1.0)[:, None]
  return jax.jit(lambda init, d: run_compacted(toy_step, init, d, horizon, config))(toy_start(die_at), deltas)


def test_prefix_sizes():
  assert prefix_sizes(8, 3) == (8, 4, 2, 1)
  assert prefix_sizes(10, 3) == (10, 5, 3, 2)
  assert prefix_sizes(4, 5) == (4, 2, 1)
  assert prefix_sizes(1, 3) == (1,)
  assert prefix_sizes(7, 0) == (7,)


def test_results_match_the_plain_loop_and_fallen_rollouts_are_not_stepped():
  # Seven robots fall at step 5, one never does; T is not a multiple of the segment.
  die_at = [5, 5, 1000, 5, 5, 5, 5, 5]
  out = run_toy(die_at, horizon=95, config=Compaction(segment=10, levels=3))
  lengths = np.minimum(die_at, 95)
  np.testing.assert_array_equal(out.length, lengths)
  np.testing.assert_allclose(out.total, lengths * np.arange(1, 9))  # results in the original order
  calls = np.asarray(out.state["calls"])
  # Segment 1 steps all 8; then only the survivor, moved to the front, in a prefix of 1,
  # for the 9 remaining segments (the last runs 5 steps past T, counted for nobody).
  np.testing.assert_array_equal(calls, [10, 10, 100, 10, 10, 10, 10, 10])


def test_halving_follows_the_number_alive():
  # Five of eight alive after segment 1: more than half, so the full batch is stepped throughout.
  out = run_toy([5, 5, 5, 1000, 1000, 1000, 1000, 1000], horizon=40, config=Compaction(segment=10, levels=3))
  np.testing.assert_array_equal(out.state["calls"], [40] * 8)
  # Three alive: a prefix of 4 (one fallen robot rides along, its results frozen).
  out = run_toy([5, 5, 5, 5, 5, 1000, 1000, 1000], horizon=40, config=Compaction(segment=10, levels=3))
  calls = np.asarray(out.state["calls"])
  assert calls[5:].tolist() == [40, 40, 40] and sorted(calls[:5].tolist()) == [10, 10, 10, 10, 40]
  np.testing.assert_array_equal(out.length, [5] * 5 + [40] * 3)


def test_segments_with_nobody_alive_are_skipped():
  out = run_toy([3, 7, 2, 9], horizon=1000, config=Compaction(segment=10, levels=0))
  np.testing.assert_array_equal(out.state["calls"], [10, 10, 10, 10])
  np.testing.assert_array_equal(out.length, [3, 7, 2, 9])


@pytest.mark.parametrize("bad", [{"segment": 0}, {"segment": 2.5}, {"levels": -1}])
def test_bad_config_is_a_clear_error(bad):
  with pytest.raises(ValueError, match="compaction"):
    Compaction(**bad)


def jumpy_policy(obs: jax.Array) -> jax.Array:
  """Bang-bang feedback on the joint velocities: the Ant falls within a few steps, at different steps."""
  return jnp.tanh(5.0 * obs[-8:])


def test_evaluator_agrees_with_the_plain_loop(ant_env):
  from mjx_attack.evaluate import evaluate_perturbations

  deltas = jnp.array([[0.0] * 8, [0.5] * 8, [-0.5] * 8])
  key = jax.random.PRNGKey(3)

  def evaluate(compaction, chunk_size):
    return jax.jit(lambda k, d: evaluate_perturbations(k, ant_env, jumpy_policy, d, num_rollouts=3, horizon=14,
                                                       compaction=compaction, chunk_size=chunk_size))(key, deltas)

  plain = evaluate(None, None)
  # Chunks of 4 over 9 rollouts (the padding path too), prefixes of 4 and 2 (one halving keeps the
  # compile small; the toy tests above cover deeper halving).
  compacted = evaluate(Compaction(segment=5, levels=1), 4)
  lengths = np.asarray(plain.lengths)
  assert lengths.min() < 10 and lengths.max() == 14, lengths  # robots fall in every segment, some stand
  np.testing.assert_array_equal(compacted.lengths, plain.lengths)
  np.testing.assert_allclose(plain.living_fraction, lengths.sum(axis=1) / (3 * 14), rtol=1e-6)
  # XLA's CPU code for a batch depends on its size and row order, so the physics of one rollout
  # differs in the last bits between layouts (the plain loop against itself in chunks of 4 does
  # too), and this falling Ant amplifies that: ~2e-5 after 7 steps, whole units after 40. Hence
  # a short horizon and a loose tolerance; the toy tests above check the bookkeeping exactly.
  np.testing.assert_allclose(compacted.returns, plain.returns, rtol=1e-3, atol=1e-3)
  np.testing.assert_allclose(compacted.mean_speed, plain.mean_speed, rtol=1e-3, atol=1e-3)


def history(*living) -> dict:
  return {"living_fraction": np.asarray(living, np.float64)}


def test_policy_compacts_at_or_below_the_threshold_and_waits_for_a_measurement():
  policy = CompactionPolicy(Compaction(segment=10, levels=1), threshold=0.6)
  assert policy.choose(history()) == PLAIN  # nothing measured yet: plain, unless compaction wins everywhere
  assert policy.choose(history(0.9, 0.7)) == PLAIN
  assert policy.choose(history(0.9, 0.6)) == COMPACTED  # the last generation decides, at the threshold too
  assert policy.choose(history(0.3, 0.8)) == PLAIN  # and back: both stay compiled
  assert policy.choose(history(0.5, np.nan)) == PLAIN  # an objective that reports none
  assert policy.choose({}) == PLAIN
  assert policy.choose(history([0.9, 0.7], [0.7, 0.4])) == COMPACTED  # a sweep: its lanes' batch, 0.55
  always = CompactionPolicy(threshold=1.0)
  assert always.choose(history()) == COMPACTED and always.choose(history(1.0)) == COMPACTED
  assert CompactionPolicy(threshold=0.0).choose(history(0.01)) == PLAIN


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), "0.5"])
def test_bad_threshold_is_a_clear_error(bad):
  with pytest.raises(ValueError, match="compaction threshold must be a living fraction in \\[0, 1\\], got"):
    CompactionPolicy(threshold=bad)


def test_default_threshold_is_the_crossover_measured_in_the_benchmark_it_cites():
  assert CompactionPolicy().threshold == measured_crossover().living_fraction
  assert measured_crossover("no-such-backend") == MEASURED_CROSSOVER["cpu"]  # unmeasured: the CPU's
  for backend, crossover in MEASURED_CROSSOVER.items():
    measured = json.loads((ROOT / crossover.source).read_text())
    assert measured["benchmark"] == "compaction" and measured["device"]["backend"] == backend
    found = measured["crossover"]["living_fraction"]  # None: no crossover, so never switched on by itself
    assert crossover.living_fraction == pytest.approx(0.0 if found is None else found, abs=0.005)
    assert (measured["compaction"]["segment"], measured["compaction"]["levels"]) == (50, 3)


def test_benchmark_crossover_interpolates_the_first_crossing_from_the_alive_end():
  from benchmarks.compaction import break_even_generations, crossover

  # Speedups 0.8 at 100 % living, 1.2 at 60 %: speedup 1 halfway, at 80 %.
  found = crossover([(0.6, 1.2), (1.0, 0.8), (0.3, 2.0)], required_speedup=1.0)
  assert found["living_fraction"] == pytest.approx(0.8) and not found["faster_at_every_set"]
  # A gain within the noise does not count: 1.05× at 90 % is not yet faster, 1.3× at 40 % is.
  assert crossover([(0.9, 1.05), (0.4, 1.3)], required_speedup=1.1)["living_fraction"] == pytest.approx(0.8)
  assert crossover([(0.9, 1.1), (0.4, 2.0)], required_speedup=1.1) == {
      "living_fraction": 0.9, "required_speedup": 1.1, "faster_at_every_set": True, "faster_at_no_set": False}
  assert crossover([(0.9, 0.7), (0.4, 0.9)])["living_fraction"] is None
  assert break_even_generations(3.0, 1.0, 10.0) == 5.0 and break_even_generations(1.0, 1.5, 10.0) is None


def _victim(env):
  from mjx_attack.job import Victim
  from mjx_attack.policies import load_policy
  from mjx_attack.spec import VictimSpec

  return Victim(VictimSpec("ant", "function", "brax"), env, load_policy(jumpy_policy, env))


def test_attack_picks_off_on_or_automatic_compaction_from_its_spec(ant_env):
  from mjx_attack.job import build_objective
  from mjx_attack.search import ObjectiveChoice
  from mjx_attack.spec import EvaluatorSpec

  assert EvaluatorSpec(3, 14).compaction_setting is None
  on = EvaluatorSpec(3, 14, compaction=Compaction(5, 1))
  assert on.compaction_setting == Compaction(5, 1)
  assert not isinstance(build_objective(_victim(ant_env), on), ObjectiveChoice)
  auto = EvaluatorSpec(3, 14, compaction=Compaction(5, 1), compaction_threshold=0.4)
  assert auto.compaction_setting == CompactionPolicy(Compaction(5, 1), 0.4)
  objective = build_objective(_victim(ant_env), auto)
  assert objective.names == (PLAIN, COMPACTED) and objective.choose(history(0.3)) == COMPACTED
  assert all(o.num_rollouts == 3 and o.horizon == 14 for o in objective.objectives.values())
  with pytest.raises(ValueError, match="compaction_threshold applies with compaction only"):
    EvaluatorSpec(3, 14, compaction_threshold=0.4)


@pytest.mark.slow
def test_automatic_compaction_switches_evaluators_inside_a_search(ant_env):
  from mjx_attack.job import build_objective
  from mjx_attack.search import Budget, make_method, run_search
  from mjx_attack.spec import EvaluatorSpec

  # The jumpy Ant falls within a few steps (~90 % of 14 steps standing): the first chunk (nothing measured)
  # runs plain, the rest compacted.
  evaluator = EvaluatorSpec(3, 14, compaction=Compaction(5, 1), compaction_threshold=0.95)
  objective = build_objective(_victim(ant_env), evaluator)
  result = run_search(make_method("random", 8, 0.5, batch_size=2), objective, jax.random.PRNGKey(0),
                      Budget(max_generations=3), generations_per_chunk=1)
  np.testing.assert_array_equal(result.history["objective"], [0, 1, 1])
  assert set(result.compile_seconds_by_objective) == {PLAIN, COMPACTED}
  living = result.history["living_fraction"]
  assert np.all((0 < living) & (living < 0.95)), living
  np.testing.assert_array_equal(result.history["env_steps"], np.arange(1, 4) * 2 * 3 * 14)
