"""Racing DE (de-race): its stage plan, its sequential test's error rate on a synthetic objective with a known
noise (against full-M DE on the same rollouts), its best-so-far rule, resume, and its env steps on the Ant."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from search_checks import assert_resumes_identically

from benchmarks.de_race_error_rate import NoisyLinear, measure
from mjx_attack.search import Budget, DERaceConfig, make_method, run_search
from mjx_attack.search.de_race import stage_plan


def test_stage_plan_counts_and_env_steps():
  config = DERaceConfig(0.5, 120)
  plan = stage_plan(config, 100)
  assert plan.counts == (10, 30, 100) and plan.new == (10, 20, 70) and plan.tiers == (30, 120)
  # Every pair gets the first stage; a later one the smallest tier that holds the running pairs.
  assert plan.stepped_rollouts((120, 25, 31)) == 2 * (120 * 10 + 30 * 20 + 120 * 70)
  assert plan.stepped_rollouts((120, 0, 0)) == 2 * 120 * 10
  # Bonferroni over the 2 interim looks: two-sided α / 2 each, Student's t at n − 1 degrees of freedom.
  from scipy.stats import t

  np.testing.assert_allclose(plan.critical, [t.ppf(1 - 0.05 / 4, 9), t.ppf(1 - 0.05 / 4, 29)])
  assert stage_plan(config, 8).counts == (2, 8)  # 0.1·8 and 0.3·8 round to the minimum 2: one look
  assert stage_plan(config, 2).counts == (2,) and stage_plan(config, 2).critical == ()
  for bad, message in [({"stages": (0.5, 0.3, 1.0)}, "stages must increase"), ({"tiers": (0.5,)},
                       "tiers must be shares of NP"), ({"error_rate": 0.0}, "error_rate"),
                       ({"rescore_targets": False}, "rescore_targets must be True")]:
    with pytest.raises(ValueError, match=message):
      DERaceConfig(0.5, 8, **bad)


@pytest.mark.parametrize("spread", [False, True], ids=["zero", "spread"])
def test_race_decisions_agree_with_full_M_DE_at_the_stated_error_rate(spread):
  """Pairs of true mean difference 0 (the worst case) or spread over ±0.5 noise units: the share of pairs whose
  race decision differs from full-M DE's on the same rollouts is at most α, and at difference 0 so is the share
  stopped early at all."""
  alpha = 0.05
  rates = measure(alpha, spread, pairs=2000, rollouts=100, repeats=3)
  assert rates["pairs"] == 6000
  # 6000 pairs measure a rate near α to ±0.003 (one standard deviation): a race whose rate were α + 0.01 would
  # fail this check with probability > 0.999.
  assert rates["disagreement_rate"] <= alpha and rates["wrong_sign_early_rate"] <= alpha / 2
  if not spread:
    assert rates["early_stop_rate"] <= alpha
  else:  # a good share of the pairs stop early, and every undecided one is rolled out to M
    assert rates["early_stop_rate"] > 0.1 and rates["rollouts_of_use_vs_full_m"] < 0.95
  assert rates["rollouts_of_use_vs_full_m"] <= rates["stepped_rollouts_vs_full_m"] <= 1.0


def test_best_so_far_counts_only_candidates_rolled_out_M_times():
  method = make_method("de-race", 2, 0.5, population_size=4)
  state = method.init(jax.random.PRNGKey(0))
  candidates, state = method.ask(jax.random.PRNGKey(1), state)
  fitness = jnp.arange(8.0)  # trial 0 lowest, but rolled out only 10 of M times
  told = method.tell(state.replace(full=jnp.arange(8) >= 1), candidates, fitness)
  assert float(told.best.fitness) == 1.0
  np.testing.assert_array_equal(told.best.params, candidates[1])
  # Selection is DE's: trial 0 (fitness 0) beats its target (fitness 4) and enters the population.
  np.testing.assert_array_equal(told.de.population[0], candidates[0])
  assert float(told.de.fitness[0]) == 0.0


def test_de_race_in_the_driver_counts_the_env_steps_it_stepped():
  objective = NoisyLinear(20, noise=0.3, horizon=5)
  method = make_method("de-race", 3, 0.5, population_size=12)
  result = run_search(method, objective, jax.random.PRNGKey(0), Budget(max_generations=6), generations_per_chunk=3)
  plan = stage_plan(DERaceConfig(0.5, 12), 20)  # n = (2, 6, 20), tiers of 3 and 12 pairs
  per_generation = np.diff(result.history["rollouts"], prepend=0)
  fewest, most = plan.stepped_rollouts((12, 0, 0)), plan.stepped_rollouts((12, 12, 12))
  assert most == 2 * 12 * 20 and np.all((fewest <= per_generation) & (per_generation <= most))
  np.testing.assert_array_equal(result.history["env_steps"], result.history["rollouts"] * 5)
  counters = jax.device_get(result.state.counters)
  assert int(counters.stopped.sum()) > 0 and int(counters.needed_rollouts) <= result.history["rollouts"][-1]
  assert np.all(np.isfinite(result.history["best_fitness"][1:]))
  # A rollout budget is counted in the rollouts stepped, checked between chunks.
  budgeted = run_search(method, objective, jax.random.PRNGKey(0), Budget(max_rollouts=int(per_generation[:2].sum())),
                        generations_per_chunk=1)
  assert budgeted.stopped_by == "count budget" and len(budgeted.history["generation"]) == 2
  with pytest.raises(ValueError, match="cannot run as a sweep's lane"):
    from mjx_attack.search import make_sweep

    make_sweep(lambda e: make_method("de-race", 3, e, population_size=4), [0.1, 0.2])


def test_a_checkpointed_de_race_resumes_identically(tmp_path):
  assert_resumes_identically(make_method("de-race", 3, 0.5, population_size=6), NoisyLinear(10),
                             jax.random.PRNGKey(2), tmp_path, generations=6, chunk=2)


@pytest.mark.slow
def test_on_the_ant_de_race_steps_no_more_env_steps_per_generation_than_de(ant_env, random_ant_policy):
  """At these toy sizes (a random policy, T = 20) too few comparisons are decided after 10 rollouts for the
  half tier to apply, so the race steps as many rollouts as DE; what it saves at the paper's sizes is the GPU
  race's to measure. This checks its accounting on the real evaluator."""
  from mjx_attack.fitness import make_fitness

  fitness = make_fitness(ant_env, random_ant_policy, num_rollouts=20, horizon=20)
  options = {"de": {}, "de-race": {"stages": (0.5, 1.0), "tiers": (0.5, 1.0)}}  # one look: fewer compiles
  runs = {name: run_search(make_method(name, ant_env.action_size, 0.5, population_size=4, options=options[name]),
                           fitness, jax.random.PRNGKey(0), Budget(max_generations=2), generations_per_chunk=2)
          for name in ("de", "de-race")}
  de, race = (np.diff(runs[name].history["env_steps"], prepend=0) for name in ("de", "de-race"))
  assert np.all(de == 2 * 4 * 20 * 20)
  plan = stage_plan(DERaceConfig(0.5, 4, stages=(0.5, 1.0), tiers=(0.5, 1.0)), 20)  # n = (10, 20), tiers 2, 4
  assert np.all(race >= plan.stepped_rollouts((4, 0)) * 20) and np.all(race <= de)
  assert set(race // 20) <= {plan.stepped_rollouts((4, 2)), plan.stepped_rollouts((4, 4))}
  assert int(runs["de-race"].state.counters.needed_rollouts) <= race.sum() // 20
  assert np.isfinite(runs["de-race"].best_fitness)
