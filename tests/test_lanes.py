"""Lanes: L independent searches in one batch, each the search it would be alone."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_attack.search import (Budget, DEConfig, FDConfig, lane_history, make_de, make_fd, make_lanes, make_sweep,
                               run_search)

TARGET = jnp.array([0.3, -0.2, 0.1, 0.45])


def noisy_quadratic(key, x):
  """Depends on the key and on each row's place, so a lane scored with another lane's key would differ."""
  noise = 0.01 * jax.random.normal(key, (x.shape[0],))
  return jnp.sum((x - TARGET) ** 2, axis=1) + noise


def _keys(seeds):
  return jnp.stack([jax.random.PRNGKey(s) for s in seeds])


@pytest.mark.parametrize("make_method, budgets", [
    (lambda: make_fd(4, FDConfig(0.5, 0.05, 0.05)), [Budget(max_generations=7), Budget(max_generations=11),
                                                     Budget(max_generations=9)]),
    (lambda: make_de(4, DEConfig(0.5, 6)), [Budget(max_env_steps=12 * 5)] * 3),
])
def test_each_lane_is_its_search_run_alone(make_method, budgets):
  seeds = (4, 0, 9)
  lanes = run_search(make_lanes(make_method(), 3), noisy_quadratic, _keys(seeds), budgets, generations_per_chunk=4)
  assert lanes.best_params.shape == (3, 4) and lanes.best_fitness.shape == (3,)
  for lane, (seed, budget) in enumerate(zip(seeds, budgets)):
    alone = run_search(make_method(), noisy_quadratic, jax.random.PRNGKey(seed), budget, generations_per_chunk=4)
    np.testing.assert_allclose(lanes.best_params[lane], alone.best_params, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(lanes.best_fitness[lane], alone.best_fitness, rtol=1e-6)
    history = lane_history(lanes, lane)
    assert len(history["generation"]) == len(alone.history["generation"])
    for name in ("best_fitness", "generation_best", "env_steps", "evaluations"):
      np.testing.assert_allclose(history[name], alone.history[name], rtol=1e-6)


def test_lanes_of_sweeps_and_one_budget_for_all():
  sweep = lambda: make_sweep(lambda eps: make_de(4, DEConfig(eps, 6)), [0.1, 0.5])  # noqa: E731
  lanes = run_search(make_lanes(sweep(), 2), noisy_quadratic, _keys((1, 2)), Budget(max_generations=5),
                     generations_per_chunk=5)
  assert lanes.best_params.shape == (2, 2, 4) and lanes.history["best_fitness"].shape == (5, 2, 2)
  alone = run_search(sweep(), noisy_quadratic, jax.random.PRNGKey(2), Budget(max_generations=5))
  np.testing.assert_allclose(lanes.best_fitness[1], alone.best_fitness, rtol=1e-6)


def test_a_lanes_search_resumes_as_if_never_stopped(tmp_path):
  from mjx_attack import job

  method = make_lanes(make_fd(4, FDConfig(0.5, 0.05, 0.05)), 2)
  keys, budget, identity = _keys((3, 5)), Budget(max_generations=8), {"unit": "lanes-test"}
  whole = job.checkpointed_search(method, noisy_quadratic, keys, budget, chunk=2, folder=None, identity=identity)
  calls = {"n": 0}

  def stop_after_two_chunks():
    calls["n"] += 1
    return calls["n"] > 2

  job.checkpointed_search(method, noisy_quadratic, keys, budget, chunk=2, folder=tmp_path, identity=identity,
                          should_stop=stop_after_two_chunks)
  resumed = job.checkpointed_search(method, noisy_quadratic, keys, budget, chunk=2, folder=tmp_path,
                                    identity=identity, resume=True)
  np.testing.assert_array_equal(resumed.best_params, whole.best_params)
  np.testing.assert_array_equal(resumed.history["best_fitness"], whole.history["best_fitness"])


def test_bad_lanes_are_refused():
  fd = make_fd(4, FDConfig(0.5))
  with pytest.raises(ValueError, match="count >= 1"):
    make_lanes(fd, 0)
  with pytest.raises(ValueError, match="lanes of lanes"):
    make_lanes(make_lanes(fd, 2), 2)
  with pytest.raises(ValueError, match="one Budget per lane"):
    run_search(make_lanes(fd, 2), noisy_quadratic, _keys((0, 1)), [Budget(max_generations=2)] * 3)


def test_lanes_of_policies_score_each_lane_as_its_policy_alone(ant_env, random_ant_policy):
  """One batch, two victims: each lane's episodes score as the plain evaluator scores them for its policy."""
  from mjx_attack.evaluate import PolicyLanes
  from mjx_attack.fitness import make_fitness
  from mjx_attack.policies import init_random_policy

  other = init_random_policy(jax.random.PRNGKey(8), ant_env)
  sizes = dict(num_rollouts=2, horizon=6)
  lanes = make_fitness(ant_env, PolicyLanes((random_ant_policy, other)), lane_policies=(1, 0, 1), **sizes)
  deltas = jax.random.uniform(jax.random.PRNGKey(1), (3 * 2, ant_env.action_size), minval=-0.5, maxval=0.5)
  keys = _keys((10, 11, 12))
  scored = jax.jit(lanes.score_lanes)(keys, deltas)
  alone = {0: jax.jit(make_fitness(ant_env, random_ant_policy, **sizes)), 1: jax.jit(make_fitness(ant_env, other, **sizes))}
  for lane, policy in enumerate((1, 0, 1)):
    rows = slice(2 * lane, 2 * lane + 2)
    reference = alone[policy](keys[lane], deltas[rows])
    np.testing.assert_allclose(scored.returns[rows], reference.returns, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(scored.lengths[rows], reference.lengths)
  with pytest.raises(ValueError, match="lane_policies must name policies 0 … 1"):
    make_fitness(ant_env, PolicyLanes((random_ant_policy, other)), lane_policies=(0, 2), **sizes)
