"""The batched evaluator against a plain step-by-step loop over the same keys."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_attack.envs import make_env
from mjx_attack.evaluate import check_policy, evaluate_perturbations
from mjx_attack.fitness import make_fitness
from mjx_attack.perturb import perturb_action

M, T = 3, 10


def reference_returns(env, policy, delta, key, num_rollouts, horizon):
  """A plain Python loop: reset, step until done or T, sum rewards; no vmap, no scan, no masks."""
  reset, step = jax.jit(env.reset), jax.jit(env.step)
  returns, lengths = [], []
  for reset_key in jax.random.split(key, num_rollouts):
    state, total, length = reset(reset_key), 0.0, 0
    for _ in range(horizon):
      state = step(state, perturb_action(policy(state.obs), delta))
      total += float(state.reward)
      length += 1
      if float(state.done) > 0:
        break
    returns.append(total)
    lengths.append(length)
  return np.array(returns), np.array(lengths)


@pytest.fixture(scope="module")
def fitness(ant_env, random_ant_policy):
  return jax.jit(make_fitness(ant_env, random_ant_policy, num_rollouts=M, horizon=T))


@pytest.fixture(scope="module")
def deltas():
  return jnp.stack([jnp.zeros(8), jnp.full(8, 0.3), jnp.linspace(-0.5, 0.5, 8), jnp.zeros(8)])


@pytest.fixture(scope="module")
def evaluation(fitness, deltas):
  # A typed key with PRNGKey(11)'s bits: the plain loop (legacy keys) and the chunked run below
  # (legacy key, same bits) must match it, and common random numbers must hold for typed keys too.
  return fitness(jax.random.wrap_key_data(jax.random.PRNGKey(11)), deltas)


def test_batched_matches_plain_loop(ant_env, random_ant_policy, deltas, evaluation):
  for p in (0, 2):  # δ = 0 (the unperturbed rollout) and a mixed-sign δ
    returns, lengths = reference_returns(ant_env, random_ant_policy, deltas[p], jax.random.PRNGKey(11), M, T)
    np.testing.assert_allclose(np.asarray(evaluation.returns[p]), returns, rtol=1e-4, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(evaluation.lengths[p]), lengths)
  np.testing.assert_allclose(np.asarray(evaluation.mean_return), np.asarray(evaluation.returns).mean(1), rtol=1e-6)
  assert not bool(jnp.any(evaluation.diverged))


def test_common_random_numbers_give_identical_returns_for_identical_candidates(evaluation):
  np.testing.assert_array_equal(np.asarray(evaluation.returns[0]), np.asarray(evaluation.returns[3]))
  # ... and the perturbation does change the outcome on those same states.
  assert not np.allclose(np.asarray(evaluation.returns[0]), np.asarray(evaluation.returns[1]))


def test_independent_states_differ_and_chunking_changes_nothing(ant_env, random_ant_policy, deltas, evaluation):
  independent = evaluate_perturbations(
      jax.random.PRNGKey(11), ant_env, random_ant_policy, deltas[:1].repeat(2, 0),
      num_rollouts=M, horizon=T, common_random_numbers=False)
  assert not np.allclose(np.asarray(independent.returns[0]), np.asarray(independent.returns[1]))
  chunked = evaluate_perturbations(
      jax.random.PRNGKey(11), ant_env, random_ant_policy, deltas, num_rollouts=M, horizon=T, chunk_size=5)
  np.testing.assert_allclose(np.asarray(chunked.returns), np.asarray(evaluation.returns), rtol=1e-5, atol=1e-4)


def test_termination_is_masked(random_ant_policy):
  """With a healthy range the torso soon leaves, episodes end early and stop scoring."""
  env = make_env("ant", healthy_z_range=(0.2, 0.62))
  key = jax.random.PRNGKey(5)
  evaluation = evaluate_perturbations(key, env, random_ant_policy, jnp.zeros((1, 8)), num_rollouts=M, horizon=T)
  returns, lengths = reference_returns(env, random_ant_policy, jnp.zeros(8), key, M, T)
  assert np.all(lengths < T)  # every episode terminated: masking is exercised
  np.testing.assert_array_equal(np.asarray(evaluation.lengths[0]), lengths)
  np.testing.assert_allclose(np.asarray(evaluation.returns[0]), returns, rtol=1e-4, atol=1e-3)
  assert bool(jnp.all(evaluation.fell))


def test_nonfinite_rollouts_are_flagged_not_scored(ant_env, fitness, deltas):
  # A δ so large that the squared torque signal overflows float32: the reward is -inf. (The module's
  # compiled fitness, with a key of the same type: no compilation of its own.)
  evaluation = fitness(jax.random.wrap_key_data(jax.random.PRNGKey(0)), deltas.at[1].set(3e19))
  assert not bool(jnp.any(evaluation.diverged[0])) and bool(jnp.all(evaluation.diverged[1]))
  assert np.isfinite(float(evaluation.mean_return[0])) and np.isnan(float(evaluation.mean_return[1]))
  assert np.all(np.isfinite(np.asarray(evaluation.returns)))  # never a NaN/inf score leaks

  traces = []

  def nan_policy(obs):
    traces.append(obs.shape)  # runs once per trace, not per call of the compiled function
    return jnp.full((8,), jnp.nan)

  for seed in (0, 1):  # eager calls, same robot, policy and sizes: the second reuses the first's compiled function
    evaluation = evaluate_perturbations(
        jax.random.PRNGKey(seed), ant_env, nan_policy, jnp.zeros((1, 8)), num_rollouts=2, horizon=4)
    assert bool(jnp.all(evaluation.diverged)) and np.all(np.asarray(evaluation.lengths) == 0)
    if seed == 0:
      traced = len(traces)
  assert traced > 0 and len(traces) == traced


def test_invalid_inputs_raise_clear_errors(ant_env, random_ant_policy):
  with pytest.raises(ValueError, match="num_rollouts"):
    make_fitness(ant_env, random_ant_policy, num_rollouts=0, horizon=T)
  with pytest.raises(ValueError, match="horizon"):
    make_fitness(ant_env, random_ant_policy, num_rollouts=M, horizon=-1)
  with pytest.raises(ValueError, match="chunk_size"):
    make_fitness(ant_env, random_ant_policy, num_rollouts=M, horizon=T, chunk_size=0)
  with pytest.raises(ValueError, match="8 actuators"):
    check_policy(ant_env, lambda obs: jnp.zeros(17))
  with pytest.raises(ValueError, match="observation of size 27"):
    check_policy(ant_env, lambda obs: jnp.zeros((244, 8)).T @ obs[:244].reshape(244))
  with pytest.raises(ValueError, match=r"shape \[P, 8\]"):
    evaluate_perturbations(jax.random.PRNGKey(0), ant_env, random_ant_policy, jnp.zeros((2, 3)),
                           num_rollouts=M, horizon=T)


def test_reward_terms_add_up_to_the_return_and_the_applied_cost_is_clamped(evaluation, deltas):
  terms = {name: np.asarray(value) for name, value in evaluation.terms.items()}
  assert set(terms) == {"reward_forward", "reward_ctrl", "reward_contact", "reward_survive", "reward_ctrl_applied"}
  total = terms["reward_forward"] + terms["reward_ctrl"] + terms["reward_contact"] + terms["reward_survive"]
  np.testing.assert_allclose(total, np.asarray(evaluation.returns), rtol=1e-5, atol=1e-3)
  np.testing.assert_array_equal(terms["reward_survive"], np.asarray(evaluation.lengths, np.float32))
  # Ant's ctrlrange is ±1: the applied cost is never larger than the commanded one, and smaller
  # only where |a + δ⊙a| > 1, which an untrained tanh policy reaches only with δ > 0.
  assert np.all(terms["reward_ctrl_applied"] >= terms["reward_ctrl"] - 1e-5)
  np.testing.assert_allclose(terms["reward_ctrl_applied"][0], terms["reward_ctrl"][0], rtol=1e-6)


def test_cpu_batches_stay_below_jaxlibs_lapack_split():
  """jaxlib < 0.11.1 splits a batched n×n Cholesky over XLA's CPU pool from 200,000 FLOP (n³/3 each), which can
  hang; the evaluator's calls stay below: Hopper (nv 6, 72 FLOP a factorization) at most 2777 rollouts a call."""
  from mjx_attack import evaluate, sharding

  hopper = make_env("hopper", physics="native", impl="jax")
  bound = evaluate.lapack_safe_chunk(hopper, sharding.resolve_mesh(None))
  if not evaluate._JAXLIB_SPLITS_LAPACK or jax.default_backend() != "cpu":
    assert bound is None
    return
  assert hopper.sys.nv == 6 and bound == 2777 and bound * 72 < 200_000 <= (bound + 1) * 72
  assert evaluate._bounded_chunk(None, bound, 2400) is None            # one call, as before
  assert evaluate._bounded_chunk(None, bound, 3000) == 1500            # two equal chunks, not 2777 + a padded 223
  assert evaluate._bounded_chunk(500, bound, 3000) == 500              # a smaller chunk asked for is kept
  assert evaluate._bounded_chunk(2900, bound, 3000) == 1500
  cart = type("Cart", (), {"action_size": 1})()
  assert evaluate.lapack_safe_chunk(cart, sharding.resolve_mesh(None)) is None  # no MJX model: nothing to bound


HOPPER_3000 = """
import json
import jax, jax.numpy as jnp, numpy as np
from mjx_attack import load_policy, make_env, make_fitness, policy_physics
env = make_env("hopper", physics=policy_physics("hopper"), impl="jax")
fitness = make_fitness(env, load_policy("hopper", env).policy, num_rollouts=1500, horizon=20)
evaluation = fitness(jax.random.PRNGKey(0), jnp.zeros((2, env.action_size)))
print(json.dumps([np.asarray(evaluation.mean_return).tolist(), int(np.asarray(evaluation.lengths).min())]))
"""


@pytest.mark.slow
def test_three_thousand_hopper_rollouts_return_on_the_cpu():
  """The case that hung in one call (2 candidates × M 1500, T 20, in the Hopper's training physics): it returns, in a
  subprocess with a timeout so that a hang fails the test instead of stopping the suite."""
  import json
  import os
  import subprocess
  import sys

  # XLA's optimizations on (the suite turns them off): the program that hung, and it runs in seconds, not minutes.
  env = {**os.environ, "JAX_PLATFORMS": "cpu", "MJX_ATTACK_CACHE": "off", "JAX_DISABLE_MOST_OPTIMIZATIONS": "false"}
  run = subprocess.run([sys.executable, "-c", HOPPER_3000], env=env, capture_output=True, text=True, timeout=600)
  assert run.returncode == 0, run.stderr[-2000:]
  means, shortest = json.loads(run.stdout.strip().splitlines()[-1])
  assert means[0] == means[1] and np.isfinite(means[0]) and means[0] > 0  # identical δ on common starts
  assert 1 <= shortest <= 20
