"""evosax's strategies as search methods: every one offered, on an analytic objective, through the driver;
the box rule; options; a checkpointed search interrupted and resumed equals the uninterrupted one."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from search_checks import assert_resumes_identically

from mjx_attack.search import Budget, build_method, make_method, method_config, run_search
from mjx_attack.search.evosax_method import EXCLUDED, _surrogate, build_strategy, strategy_names

TARGET = jnp.array([0.3, -0.5, 0.5, 0.1])  # two coordinates on the box's faces (ε = 0.5)
QUICK = ("CMA_ES", "SNES", "xNES", "Open_ES", "DifferentialEvolution", "PSO")


def shifted_quadratic(key, x):
  del key
  return jnp.sum((x - TARGET) ** 2, axis=1)


def _strategies():
  return [pytest.param(name, marks=() if name in QUICK else pytest.mark.slow) for name in strategy_names()]


def test_every_evosax_strategy_is_offered_or_excluded_with_a_reason():
  from evosax.algorithms import algorithms

  assert set(strategy_names()) | set(EXCLUDED) == set(algorithms)
  assert set(QUICK) <= set(strategy_names())
  for name, reason in EXCLUDED.items():
    assert name not in strategy_names() and reason
    with pytest.raises(ValueError, match=f"evosax:{name} is not offered"):
      method_config(f"evosax:{name}", 0.5, 8)


@pytest.mark.parametrize("name", _strategies())
def test_strategy_improves_on_the_unattacked_point_and_stays_in_the_box(name):
  seen = []

  def objective(key, x):  # every candidate scored is recorded (host callback) and checked against the box
    jax.debug.callback(lambda batch: seen.append(np.asarray(batch)), x)
    return shifted_quadratic(key, x)

  method = make_method(f"evosax:{name}", 4, 0.5, population_size=16)
  result = run_search(method, objective, jax.random.PRNGKey(0), Budget(max_generations=20), generations_per_chunk=10)
  scored = np.concatenate(seen)
  assert scored.shape == (20 * 16, 4) and np.max(np.abs(scored)) <= 0.5
  start = float(jnp.sum(TARGET ** 2))  # δ = 0
  assert result.best_fitness < start
  # The best is one that was scored, with the fitness an independent computation gives it.
  np.testing.assert_allclose(result.best_fitness, float(np.sum((result.best_params - TARGET) ** 2)), rtol=1e-5)
  assert any(np.array_equal(row, result.best_params) for row in scored)
  assert result.best_fitness == pytest.approx(float(np.min(np.sum((scored - np.asarray(TARGET)) ** 2, axis=1))),
                                              rel=1e-5)


@pytest.mark.parametrize("name", ["CMA_ES", "SNES", "DifferentialEvolution"])
def test_strong_strategies_reach_the_box_face_optimum(name):
  method = make_method(f"evosax:{name}", 4, 0.5, population_size=16)
  result = run_search(method, shifted_quadratic, jax.random.PRNGKey(1), Budget(max_generations=60),
                      generations_per_chunk=30)
  np.testing.assert_allclose(result.best_params, TARGET, atol=0.03)


def test_the_strategy_is_told_its_own_sample_and_the_box_is_a_clip():
  method = make_method("evosax:CMA_ES", 3, 0.2, population_size=8, options={"std_init": 5.0})
  state = method.init(jax.random.PRNGKey(0))
  candidates, state = method.ask(jax.random.PRNGKey(1), state)
  np.testing.assert_array_equal(candidates, 0.2 * np.clip(np.asarray(state.pending), -1, 1))
  assert np.max(np.abs(state.pending)) > 1  # a wide search: samples outside the box, scored at its faces
  told = method.tell(state, candidates, jnp.arange(8.0).at[0].set(jnp.nan))  # candidate 0 diverged
  assert float(told.best.fitness) == 1.0
  np.testing.assert_array_equal(told.best.params, candidates[1])
  # What the strategy is told for a non-finite fitness: the generation's worst finite one.
  np.testing.assert_array_equal(_surrogate(jnp.array([1.0, jnp.nan, jnp.inf, 3.0])), [1.0, 3.0, 3.0, 3.0])
  np.testing.assert_array_equal(_surrogate(jnp.array([jnp.nan, jnp.inf])), [0.0, 0.0])


def test_options_reach_the_strategy_and_bad_ones_are_one_line_errors():
  config = method_config("evosax:CMA_ES", 0.5, 8, {"std_init": 0.25})
  strategy, params = build_strategy(config, 3)
  assert float(params.std_init) == 0.25
  config = method_config("evosax:Open_ES", 0.5, 8, {"std": 0.3, "optimizer": "adam", "learning_rate": 0.1,
                                                    "use_antithetic_sampling": False})
  strategy, _ = build_strategy(config, 3)
  assert strategy.use_antithetic_sampling is False and float(strategy.std_schedule(0)) == pytest.approx(0.3)
  for options, message in [({"stdinit": 1.0}, "'stdinit' unknown; its options: "),
                           ({"weights": 1.0}, "'weights' is not a scalar"),
                           ({"std_init": "wide"}, "'std_init' must be a finite number"),
                           ({"learning_rate": 0.1}, "'optimizer' and 'learning_rate' go together"),
                           ({"fitness_shaping": "cubic"}, "'fitness_shaping' must be one of")]:
    with pytest.raises(ValueError, match=message) as error:
      method_config("evosax:CMA_ES" if "optimizer" not in message else "evosax:Open_ES", 0.5, 8, options)
    assert "\n" not in str(error.value)
  with pytest.raises(ValueError, match="unknown evosax strategy 'CMAES'; choose one of ARS"):
    method_config("evosax:CMAES", 0.5, 8)
  with pytest.raises(ValueError, match="refuses population 7"):  # Open_ES's antithetic pairs
    build_method(method_config("evosax:Open_ES", 0.5, 7), 3)


@pytest.mark.parametrize("name", ["CMA_ES", "Open_ES", "DifferentialEvolution"])
def test_a_checkpointed_evosax_search_resumes_identically(name, tmp_path):
  assert_resumes_identically(make_method(f"evosax:{name}", 4, 0.5, population_size=8), shifted_quadratic,
                             jax.random.PRNGKey(4), tmp_path, generations=9, chunk=3)
