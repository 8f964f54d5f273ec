"""The three searches on analytic objectives (no physics): optimum, scipy, gradients, box, keys;
the driver's history (living fraction) and its choice of objective per chunk."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from mjx_attack.search import (BestSoFar, Budget, DEConfig, FDConfig, ObjectiveChoice, RandomSearchConfig, make_de, make_fd,
                               make_method, make_random_search, make_sweep, run_search)
from mjx_attack.search.de import BASES

TARGET = jnp.array([0.3, -0.2, 0.1, 0.45])


def shifted_quadratic(key, x):
  del key
  return jnp.sum((x - TARGET) ** 2, axis=1)


def noisy_sphere(key, x):
  """Sphere plus N(0, 0.5²) per candidate: a lucky draw is a stale best."""
  return jnp.sum(x**2, axis=1) + 0.5 * jax.random.normal(key, (x.shape[0],))


def rastrigin(x):
  return 10 * x.shape[-1] + jnp.sum(x**2 - 10 * jnp.cos(2 * jnp.pi * x), axis=-1)


def rosenbrock(x):
  return jnp.sum(100 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (1 - x[..., :-1]) ** 2, axis=-1)


def sphere(x):
  return jnp.sum(x**2, axis=-1)


def test_de_finds_the_minimum_of_a_shifted_quadratic():
  result = run_search(make_de(4, DEConfig(0.5, 20)), shifted_quadratic, jax.random.PRNGKey(0),
                      Budget(max_generations=150), generations_per_chunk=50)
  np.testing.assert_allclose(result.best_params, TARGET, atol=1e-3)
  assert result.best_fitness < 1e-6


def test_random_search_gets_close_to_the_minimum():
  result = run_search(make_random_search(4, RandomSearchConfig(0.5, 256)), shifted_quadratic,
                      jax.random.PRNGKey(0), Budget(max_generations=100), generations_per_chunk=50)
  np.testing.assert_allclose(result.best_params, TARGET, atol=0.08)
  assert result.best_fitness < 0.01


@pytest.mark.parametrize("name,function,bound", [("sphere", sphere, 5.12), ("rastrigin", rastrigin, 5.12),
                                                 ("rosenbrock", rosenbrock, 2.0)])
def test_de_is_no_worse_than_scipy_at_equal_evaluations(name, function, bound):
  dimension, population, generations = 4, 20, 60
  ours, theirs = [], []
  for seed in range(4):
    # These objectives are deterministic, so targets need no re-scoring (scipy's DE).
    method = make_de(dimension, DEConfig(bound, population, rescore_targets=False))
    result = run_search(method, lambda k, x: function(x),
                        jax.random.PRNGKey(seed), Budget(max_generations=generations), generations_per_chunk=60)
    ours.append(result.best_fitness)
    # scipy scores NP at init and NP per generation: the same evaluation count.
    scipy_generations = generations - 1
    reference = scipy.optimize.differential_evolution(
        lambda x: float(function(jnp.asarray(x))), [(-bound, bound)] * dimension, strategy="best1bin",
        mutation=(0.5, 1), recombination=0.7, popsize=population // dimension, maxiter=scipy_generations,
        tol=0, polish=False, seed=seed, init="random",
        updating="deferred")  # the whole population per generation, as a batched engine must
    theirs.append(reference.fun)
  # "No worse": the median over seeds, with float32 slack (we search in float32).
  assert np.median(ours) <= np.median(theirs) * 1.5 + 1e-4, (name, ours, theirs)


def test_fd_step_follows_the_analytic_gradient():
  weights = jnp.array([1.0, -2.0, 0.5, 3.0])
  objective = lambda key, x: jnp.sum(weights * x + 0.5 * x**2, axis=1)
  method = make_fd(4, FDConfig(epsilon=0.5, step=1e-3, learning_rate=0.1))
  state = method.init(jax.random.PRNGKey(0))
  candidates, state = method.ask(jax.random.PRNGKey(1), state)
  state = method.tell(state, candidates, objective(None, candidates))
  analytic = weights / jnp.max(jnp.abs(weights))  # the gradient at δ = 0, L∞-normalized
  np.testing.assert_allclose(state.gradient, analytic, atol=2e-3)
  np.testing.assert_allclose(state.params, -0.1 * analytic, atol=2e-4)


@pytest.mark.parametrize("name", ["random", "de", "fd"])
def test_every_candidate_ever_evaluated_is_inside_the_box(name):
  epsilon = 0.2
  seen = []

  def objective(key, x):
    seen.append(None)  # trace-time marker; the check itself runs on device below
    return -jnp.sum(x, axis=1) + jnp.where(jnp.max(jnp.abs(x)) > epsilon + 1e-7, jnp.nan, 0.0)

  method = make_method(name, 6, epsilon, population_size=10)
  result = run_search(method, objective, jax.random.PRNGKey(3), Budget(max_generations=40), generations_per_chunk=20)
  # Any out-of-box candidate would have made its whole batch NaN and so +inf everywhere.
  assert np.all(np.isfinite(result.history["generation_best"]))
  assert float(np.max(np.abs(result.best_params))) <= epsilon + 1e-7
  assert result.best_fitness < -6 * epsilon * 0.5  # it pushes toward the +ε corner


@pytest.mark.parametrize("name", ["random", "de", "fd", "evosax:CMA_ES", "evosax:DifferentialEvolution"])
def test_same_key_same_result_and_chunking_does_not_matter(name):
  method = make_method(name, 4, 0.5, population_size=8)
  runs = [run_search(method, shifted_quadratic, jax.random.PRNGKey(9), Budget(max_generations=12),
                     generations_per_chunk=chunk) for chunk in (12, 12, 5)]
  for other in runs[1:]:
    np.testing.assert_array_equal(runs[0].best_params, other.best_params)
    np.testing.assert_array_equal(runs[0].history["best_fitness"], other.history["best_fitness"])
  different = run_search(method, shifted_quadratic, jax.random.PRNGKey(10), Budget(max_generations=12))
  if name != "fd":  # FD is deterministic from δ0 = 0
    assert not np.array_equal(runs[0].best_params, different.best_params)


def test_nan_fitness_is_never_selected():
  # Candidates in the positive half are "diverged" (NaN) although they score lowest otherwise.
  objective = lambda key, x: jnp.where(x[:, 0] > 0, jnp.nan, -jnp.sum(x, axis=1))
  result = run_search(make_de(3, DEConfig(1.0, 12)), objective, jax.random.PRNGKey(0), Budget(max_generations=30))
  assert result.best_params[0] <= 0 and np.isfinite(result.best_fitness)


def test_budgets_and_history():
  method = make_de(2, DEConfig(0.5, 5))

  def objective(key, x):
    return jnp.sum(x**2, 1)

  objective.num_rollouts, objective.horizon = 30, 50  # the sizes an evaluator (fitness.Fitness) carries
  result = run_search(method, objective, jax.random.PRNGKey(0), Budget(max_rollouts=10 * 30 * 7),
                      generations_per_chunk=4)
  assert len(result.history["generation"]) == 7  # 10 candidates × 30 rollouts per generation
  np.testing.assert_array_equal(result.history["rollouts"], np.arange(1, 8) * 300)
  np.testing.assert_array_equal(result.history["env_steps"], np.arange(1, 8) * 300 * 50)
  assert np.all(np.diff(result.history["best_fitness"]) <= 0)  # best-so-far never rises
  assert np.all(np.diff(result.history["elapsed_s"]) >= 0)
  with pytest.raises(ValueError, match="at least one limit"):
    Budget()
  with pytest.raises(ValueError, match="max_seconds"):
    Budget(max_seconds=-1)
  with pytest.raises(ValueError, match="population too small"):
    DEConfig(0.5, 2)
  with pytest.raises(ValueError, match="unknown method"):
    make_method("cma", 2, 0.5)


@pytest.mark.parametrize("epsilon,step,params", [
    (0.2, 0.3, [0.2, 0.0, -0.2, 0.1]),  # ε < h: δ₁ = 0 can step only ε = 2h/3 either way
    (0.1, 0.3, [-0.1, 0.1, 0.0, 0.05]),  # h > 2ε: from δ₀ = −ε a −h probe would not move at all
])
def test_fd_divides_by_the_step_actually_taken_at_the_box_edge(epsilon, step, params):
  weights = jnp.array([1.0, -2.0, 0.5, 3.0])
  linear = lambda x: x @ weights  # a forward difference is exact on it for any step
  method = make_fd(4, FDConfig(epsilon, step=step, learning_rate=0.01))
  state = method.init(jax.random.PRNGKey(0)).replace(params=jnp.array(params))
  candidates, state = method.ask(jax.random.PRNGKey(1), state)
  assert float(jnp.max(jnp.abs(candidates))) <= epsilon + 1e-7
  assert np.all(np.abs(np.diagonal(candidates[1:] - candidates[0])) >= min(epsilon, step) - 1e-7)
  state = method.tell(state, candidates, linear(candidates))
  np.testing.assert_allclose(state.gradient, weights / 3.0, atol=1e-5)


def test_fd_in_a_zero_width_box_has_no_nan():
  method = make_fd(3, FDConfig(0.0, step=0.05))
  state = method.init(jax.random.PRNGKey(0))
  candidates, state = method.ask(jax.random.PRNGKey(1), state)
  state = method.tell(state, candidates, jnp.sum(candidates, axis=1))
  np.testing.assert_array_equal(state.gradient, np.zeros(3))
  np.testing.assert_array_equal(state.params, np.zeros(3))


def test_de_default_base_reproduces_the_trajectory_recorded_before_the_option():
  assert DEConfig(0.5).base == "best_ever"
  result = run_search(make_de(3, DEConfig(0.5, 6)), noisy_sphere, jax.random.PRNGKey(4),
                      Budget(max_generations=8), generations_per_chunk=8)
  np.testing.assert_allclose(result.best_params, [0.11970841, 0.20501912, 0.15232573], rtol=1e-6)
  np.testing.assert_allclose(result.history["best_fitness"],
                             [-0.05762393, -0.23724888, -0.72273636, -0.72273636, -0.77575499, -0.77575499,
                              -0.77575499, -1.41552341], rtol=1e-6)


@pytest.mark.parametrize("base", BASES)
def test_de_base_vector_is_the_best_ever_or_the_population_best(base):
  # CR = 1 and F <= 1e-6: every trial is the base vector itself (to 4e-6).
  method = make_de(2, DEConfig(1.0, 4, crossover_rate=1.0, f_low=0.0, f_high=1e-6, base=base))
  population = jnp.array([[0.1, 0.1], [-0.3, 0.2], [0.4, -0.4], [0.0, 0.5]])
  state = method.init(jax.random.PRNGKey(0)).replace(
      population=population, fitness=jnp.array([3.0, 1.0, 2.0, 4.0]),  # member 1 leads by its latest score
      best=BestSoFar(jnp.array([-0.9, -0.9]), jnp.array(-5.0)))  # a lucky draw, no longer in the population
  trials = method.ask(jax.random.PRNGKey(1), state)[0][:4]
  expected = [-0.9, -0.9] if base == "best_ever" else population[1]
  np.testing.assert_allclose(trials, np.broadcast_to(expected, (4, 2)), atol=1e-5)


def test_de_bases_coincide_without_noise_and_differ_under_noise():
  def run(objective, base):
    return run_search(make_de(3, DEConfig(0.5, 6, base=base)), objective, jax.random.PRNGKey(4),
                      Budget(max_generations=8), generations_per_chunk=8)

  # Deterministic: the best ever stays in the population with its score, so both pick it.
  exact = [run(lambda key, x: jnp.sum((x - 0.1) ** 2, axis=1), base) for base in BASES]
  np.testing.assert_array_equal(exact[0].state.population, exact[1].state.population)
  noisy = [run(noisy_sphere, base) for base in BASES]
  assert not np.array_equal(noisy[0].state.population, noisy[1].state.population)
  with pytest.raises(ValueError, match="DE base must be one of 'best_ever', 'population_best', got 'mean'"):
    DEConfig(0.5, base="mean")


@pytest.mark.parametrize("name", ["de", "random-sweep"])
def test_typed_keys_give_the_same_search_as_legacy_keys_with_the_same_bits(name):
  if name == "de":
    method = make_de(3, DEConfig(0.5, 5))
  else:
    method = make_sweep(lambda eps: make_random_search(3, RandomSearchConfig(eps, 4)), [0.1, 0.3])
  typed_key = jax.random.key(0)
  np.testing.assert_array_equal(jax.random.key_data(typed_key), jax.random.PRNGKey(0))

  def run(key):
    typed = []

    def objective(key, x):
      typed.append(jnp.issubdtype(key.dtype, jax.dtypes.prng_key))
      return noisy_sphere(key, x)

    result = run_search(method, objective, key, Budget(max_generations=3))
    return result, set(typed)

  (typed, typed_kinds), (legacy, legacy_kinds) = run(typed_key), run(jax.random.PRNGKey(0))
  assert typed_kinds == {True} and legacy_kinds == {False}  # the driver passes the key type on
  np.testing.assert_array_equal(typed.best_params, legacy.best_params)
  np.testing.assert_array_equal(typed.history["best_fitness"], legacy.history["best_fitness"])


class Scores(NamedTuple):
  """An objective's output with a living fraction, as the evaluator's Evaluation has."""

  mean_return: jax.Array
  living_fraction: jax.Array


def living_sphere(key, x):
  """Sphere; the "robot" stands a share 1 − |x₀| of its steps, so stronger candidates fall sooner."""
  del key
  return Scores(jnp.sum(x**2, axis=1), 1.0 - jnp.abs(x[:, 0]))


def test_history_records_the_living_fraction_of_every_generation():
  # The reference: the driver's generation loop in plain Python (keys fold_in(run key, g)).
  method = make_sweep(lambda eps: make_random_search(3, RandomSearchConfig(eps, 4)), [0.2, 0.8])
  key = jax.random.PRNGKey(5)
  result = run_search(method, living_sphere, key, Budget(max_generations=5), generations_per_chunk=2)
  init_key, run_key = jax.random.split(key)
  state, expected = method.init(init_key), []
  for g in range(5):
    ask_key, eval_key = jax.random.split(jax.random.fold_in(run_key, g))
    candidates, state = method.ask(ask_key, state)
    scores = living_sphere(eval_key, candidates)
    state = method.tell(state, candidates, scores.mean_return)
    expected.append(np.mean(np.reshape(scores.living_fraction, (2, -1)), axis=1))  # lane-major batch
  np.testing.assert_allclose(result.history["living_fraction"], expected, rtol=1e-6)
  assert np.all(result.history["living_fraction"][:, 1] < result.history["living_fraction"][:, 0])  # ε 0.8 < 0.2
  # An objective that reports no living fraction: NaN, not a made-up number.
  plain = run_search(make_de(2, DEConfig(0.5, 4)), shifted_quadratic_2d, key, Budget(max_generations=2))
  assert plain.history["living_fraction"].shape == (2,) and np.all(np.isnan(plain.history["living_fraction"]))


def shifted_quadratic_2d(key, x):
  del key
  return jnp.sum((x - 0.1) ** 2, axis=1)


def test_objective_choice_picks_per_chunk_compiles_lazily_and_keeps_the_keys():
  traced = []

  def objective(name):
    def scored(key, x):
      traced.append(name)  # trace time: once per compile
      return living_sphere(key, x)

    scored.num_rollouts, scored.horizon = 3, 10
    return scored

  def choose(history):
    assert set(history) >= {"living_fraction", "objective", "best_fitness"}
    return "slow" if len(history["generation"]) < 4 else "fast"

  choice = ObjectiveChoice({"slow": objective("slow"), "fast": objective("fast"), "unused": objective("unused")},
                           choose)
  method = make_de(3, DEConfig(0.5, 4))
  key = jax.random.PRNGKey(2)
  result = run_search(method, choice, key, Budget(max_generations=9), generations_per_chunk=2)
  # Chunks start at generations 0, 2, 4, 6, 8; from 4 on the rule picks "fast".
  np.testing.assert_array_equal(result.history["objective"], [0] * 4 + [1] * 5)
  assert result.objective_names == ("slow", "fast", "unused") and traced == ["slow", "fast"]
  assert set(result.compile_seconds_by_objective) == {"slow", "fast"}
  assert result.compile_seconds == pytest.approx(sum(result.compile_seconds_by_objective.values()))
  np.testing.assert_array_equal(result.history["env_steps"], np.arange(1, 10) * 8 * 3 * 10)  # the objectives' sizes
  # The same objective under either name: the run is the one-objective run, key for key.
  alone = run_search(method, living_sphere, key, Budget(max_generations=9), generations_per_chunk=3)
  np.testing.assert_array_equal(result.best_params, alone.best_params)
  np.testing.assert_array_equal(result.history["best_fitness"], alone.history["best_fitness"])
  np.testing.assert_array_equal(result.history["living_fraction"], alone.history["living_fraction"])
  assert "objective" not in alone.history and alone.objective_names == ()


def test_objective_choice_errors_are_one_line():
  method = make_de(2, DEConfig(0.5, 4))
  wrong = ObjectiveChoice({"a": shifted_quadratic_2d}, lambda history: "b")
  with pytest.raises(ValueError, match="the objective choice picked 'b'; pick one of 'a'"):
    run_search(method, wrong, jax.random.PRNGKey(0), Budget(max_generations=1))
  sized = lambda key, x: shifted_quadratic_2d(key, x)
  sized.num_rollouts = 4
  mixed = ObjectiveChoice({"a": shifted_quadratic_2d, "b": sized}, lambda history: "a")
  with pytest.raises(ValueError, match=r"objective 'b' has \(M, T\) = \(4, 1\), objective 'a' \(1, 1\)"):
    run_search(method, mixed, jax.random.PRNGKey(0), Budget(max_generations=1))
  with pytest.raises(ValueError, match="at least one objective"):
    ObjectiveChoice({}, lambda history: "a")


def test_a_resumed_or_extended_run_picks_the_objectives_an_uninterrupted_one_does():
  # Picks from the history before each chunk of 2 generations: "b" once 3 generations were run.
  choice = ObjectiveChoice({"a": living_sphere, "b": living_sphere},
                           lambda history: "b" if len(history["generation"]) >= 3 else "a")
  method = make_de(3, DEConfig(0.5, 4))
  key = jax.random.PRNGKey(7)
  full = run_search(method, choice, key, Budget(max_generations=6), generations_per_chunk=2)
  np.testing.assert_array_equal(full.history["objective"], [0, 0, 0, 0, 1, 1])
  snapshots = []
  run_search(method, choice, key, Budget(max_generations=3), generations_per_chunk=2, on_chunk=snapshots.append)
  # Extended from generation 3: its first chunk ends at 4 and is picked from the first 2 generations.
  extended = run_search(method, choice, key, Budget(max_generations=6), generations_per_chunk=2,
                        initial=snapshots[-1])
  for name in ("objective", "best_fitness", "living_fraction"):
    np.testing.assert_array_equal(extended.history[name], full.history[name], err_msg=name)
  # A snapshot written before the living fraction and the pick were logged: unknown for its generations.
  old = dict(snapshots[-1], logs={name: values for name, values in snapshots[-1]["logs"].items()
                                  if name not in ("living_fraction", "objective")})
  resumed = run_search(method, choice, key, Budget(max_generations=6), generations_per_chunk=2, initial=old)
  np.testing.assert_array_equal(resumed.history["objective"], [-1, -1, -1, 0, 1, 1])
  np.testing.assert_array_equal(resumed.history["best_fitness"], full.history["best_fitness"])
  assert np.all(np.isnan(resumed.history["living_fraction"][:3]))
  np.testing.assert_array_equal(resumed.history["living_fraction"][3:], full.history["living_fraction"][3:])
