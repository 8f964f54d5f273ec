"""An ε sweep (K stacked lanes) behaves, lane by lane, like K separate searches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_attack.search import Budget, DEConfig, make_de, make_sweep, run_search

TARGET = jnp.array([0.3, -0.2, 0.1, 0.45])
EPSILONS = [0.1, 0.25, 0.5]


def shifted_quadratic(key, x):
  del key
  return jnp.sum((x - TARGET) ** 2, axis=1)


def test_each_lane_is_the_search_run_directly_on_its_box():
  generations, key = 12, jax.random.PRNGKey(3)
  sweep = make_sweep(lambda eps: make_de(4, DEConfig(eps, 8)), EPSILONS)
  result = run_search(sweep, shifted_quadratic, key, Budget(max_generations=generations), generations_per_chunk=5)
  assert result.best_params.shape == (3, 4) and result.best_fitness.shape == (3,)
  assert result.history["best_fitness"].shape == (generations, 3)

  # The same search by hand on [−ε_k, ε_k], with the keys the sweep gives lane k.
  init_key, run_key = jax.random.split(key)
  for k, eps in enumerate(EPSILONS):
    de = make_de(4, DEConfig(eps, 8))
    state = de.init(jax.random.split(init_key, 3)[k])
    for g in range(generations):
      ask_key, _ = jax.random.split(jax.random.fold_in(run_key, g))
      candidates, state = de.ask(jax.random.split(ask_key, 3)[k], state)
      state = de.tell(state, candidates, shifted_quadratic(None, candidates))
    np.testing.assert_allclose(result.best_params[k], state.best.params, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(result.best_fitness[k], state.best.fitness, rtol=1e-4)
    assert np.max(np.abs(result.best_params[k])) <= eps * (1 + 1e-6)


def test_a_larger_box_finds_a_better_attack():
  sweep = make_sweep(lambda eps: make_de(4, DEConfig(eps, 10)), EPSILONS)
  result = run_search(sweep, shifted_quadratic, jax.random.PRNGKey(0), Budget(max_generations=60),
                      generations_per_chunk=30)
  # The optimum clipped to each box is known: |TARGET| clipped to ε, per coordinate.
  expected = [float(jnp.sum((jnp.clip(TARGET, -e, e) - TARGET) ** 2)) for e in EPSILONS]
  np.testing.assert_allclose(result.best_fitness, expected, atol=1e-4)
  assert np.all(np.diff(result.best_fitness) < 0)


def test_bad_sweeps_are_refused():
  with pytest.raises(ValueError, match="at least one epsilon"):
    make_sweep(lambda eps: make_de(4, DEConfig(eps, 8)), [])
  with pytest.raises(ValueError, match="epsilon must be a finite number >= 0"):
    make_sweep(lambda eps: make_de(4, DEConfig(eps, 8)), [0.1, -0.2])
