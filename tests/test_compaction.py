"""Compaction: the same results as the plain loop, with fallen rollouts' physics skipped.

The loop logic is tested on a toy step function that counts how often each
rollout is stepped (no MJX, compiles in a second); one MJX test checks that the
evaluator's results on the Ant are the plain loop's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_attack.compaction import Compaction, Rollout, prefix_sizes, run_compacted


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
  # Chunks of 4 over 9 rollouts (the padding path too), prefixes of 4, 2 and 1.
  compacted = evaluate(Compaction(segment=5, levels=2), 4)
  lengths = np.asarray(plain.lengths)
  assert lengths.min() < 10 and lengths.max() == 14, lengths  # robots fall in every segment, some stand
  np.testing.assert_array_equal(compacted.lengths, plain.lengths)
  # XLA's CPU code for a batch depends on its size and row order, so the physics of one rollout
  # differs in the last bits between layouts (the plain loop against itself in chunks of 4 does
  # too), and this falling Ant amplifies that: ~2e-5 after 7 steps, whole units after 40. Hence
  # a short horizon and a loose tolerance; the toy tests above check the bookkeeping exactly.
  np.testing.assert_allclose(compacted.returns, plain.returns, rtol=1e-3, atol=1e-3)
  np.testing.assert_allclose(compacted.mean_speed, plain.mean_speed, rtol=1e-3, atol=1e-3)
