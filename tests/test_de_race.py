"""Racing DE (de-race): its stage plan, its sequential test's error rate on a synthetic objective with a known
noise (against full-M DE on the same rollouts), its best-so-far rule, resume, and its env steps on the Ant."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from search_checks import assert_resumes_identically

from mjx_attack.search import Budget, DERaceConfig, make_method, run_search
from mjx_attack.search.de_race import race_pairs, stage_plan


@struct.dataclass
class Scored:
  mean_return: jax.Array  # [B]
  returns: jax.Array  # [B, M]


@dataclasses.dataclass(frozen=True)
class NoisyLinear:
  """Return of δ on rollout j: δ₀ + noise · (c_j + w(δ, j)), c_j shared by every candidate (the start state's
  part: common random numbers), w(δ, j) ~ N(0, 1) a function of the key, j and δ's bits, so the same δ on the
  same rollout gets the same return wherever it sits in a batch. A pair's per-rollout difference is thus
  N(δ₀ − δ₀', 2 · noise²)."""

  num_rollouts: int
  noise: float = 1.0
  horizon: int = 1

  def __call__(self, key, deltas):
    common = jax.random.normal(key, (self.num_rollouts,))

    def own(bits):  # [D] uint32 -> [M]
      return jax.random.normal(jax.lax.fori_loop(0, bits.shape[0], lambda i, k: jax.random.fold_in(k, bits[i]), key),
                               (self.num_rollouts,))

    idiosyncratic = jax.vmap(own)(jax.lax.bitcast_convert_type(deltas, jnp.uint32))
    returns = deltas[:, :1] + self.noise * (common[None, :] + idiosyncratic)
    return Scored(returns.mean(axis=1), returns)


def test_stage_plan_counts_and_env_steps():
  config = DERaceConfig(0.5, 120)
  plan = stage_plan(config, 100)
  assert plan.counts == (10, 30, 100) and plan.new == (10, 20, 70) and plan.capacities == (120, 60, 30)
  assert plan.rollouts_per_generation() == 2 * (120 * 10 + 60 * 20 + 30 * 70)  # vs Alg. 2's 2 · 120 · 100
  # Bonferroni over the 2 interim looks: two-sided α / 2 each, Student's t at n − 1 degrees of freedom.
  from scipy.stats import t

  np.testing.assert_allclose(plan.critical, [t.ppf(1 - 0.05 / 4, 9), t.ppf(1 - 0.05 / 4, 29)])
  assert stage_plan(config, 8).counts == (2, 8)  # 0.1·8 and 0.3·8 round to the minimum 2: one look
  assert stage_plan(config, 2).counts == (2,) and stage_plan(config, 2).critical == ()
  for bad, message in [({"stages": (0.5, 0.3, 1.0)}, "stages must increase"), ({"stages": (0.1, 1.0)},
                       "capacities must be one per stage"), ({"error_rate": 0.0}, "error_rate"),
                       ({"rescore_targets": False}, "rescore_targets must be True")]:
    with pytest.raises(ValueError, match=message):
      DERaceConfig(0.5, 8, **bad)


def _decisions(config, key, trials, targets, num_rollouts):
  plan = stage_plan(config, num_rollouts)
  race = jax.jit(lambda k: race_pairs(NoisyLinear(num_rollouts), k, trials, targets, plan, jnp.float32(-jnp.inf)))
  score, full, stopped, forced, needed = race(key)
  size = trials.shape[0]
  return np.asarray(score.mean_return[:size] <= score.mean_return[size:]), np.asarray(full[:size]), int(needed)


@pytest.mark.parametrize("effects", ["zero", "spread"])
def test_race_decisions_agree_with_full_M_DE_at_the_stated_error_rate(effects):
  """Pairs of true mean difference 0 (the worst case) or spread over ±0.5 noise units, every capacity 1.0 (no
  forced decision): the share of pairs whose race decision differs from full-M DE's on the same rollouts is at
  most α, and at difference 0 so is the share stopped early at all."""
  pairs, num_rollouts, alpha, repeats = 2000, 100, 0.05, 3
  race = DERaceConfig(0.5, pairs, capacities=(1.0, 1.0, 1.0), error_rate=alpha)
  full_m = DERaceConfig(0.5, pairs, capacities=(1.0, 1.0, 1.0), error_rate=1e-12)  # never decides early
  key = jax.random.PRNGKey(0)
  difference = jnp.zeros(pairs) if effects == "zero" else jnp.linspace(-0.5, 0.5, pairs)
  other = jax.random.uniform(key, (2, pairs))  # the second coordinate makes every δ distinct
  trials, targets = jnp.stack([difference, other[0]], 1), jnp.stack([jnp.zeros(pairs), other[1]], 1)
  disagree, early, needed = [], [], []
  for repeat in range(repeats):
    rollouts = jax.random.fold_in(key, repeat)
    decided, full, used = _decisions(race, rollouts, trials, targets, num_rollouts)
    reference, reference_full, reference_used = _decisions(full_m, rollouts, trials, targets, num_rollouts)
    assert reference_full.all() and reference_used == 2 * pairs * num_rollouts
    disagree.append(np.mean(decided != reference))
    early.append(np.mean(~full))
    needed.append(used / reference_used)
  # 6000 pairs: a rate at α would exceed 0.8 α here with probability < 1e-3; the test's own slack is that.
  assert np.mean(disagree) <= alpha
  if effects == "zero":
    assert np.mean(early) <= alpha
  else:  # the race saves rollouts: about a fifth of the pairs stop early
    assert np.mean(early) > 0.1 and np.mean(needed) < 0.95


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


def test_de_race_in_the_driver_counts_its_env_steps_and_forced_decisions():
  objective = NoisyLinear(20, noise=0.3, horizon=5)
  result = run_search(make_method("de-race", 3, 0.5, population_size=12), objective, jax.random.PRNGKey(0),
                      Budget(max_generations=6), generations_per_chunk=3)
  plan = stage_plan(DERaceConfig(0.5, 12), 20)
  np.testing.assert_array_equal(result.history["rollouts"], np.arange(1, 7) * plan.rollouts_per_generation())
  np.testing.assert_array_equal(result.history["env_steps"], result.history["rollouts"] * 5)
  assert plan.rollouts_per_generation() < 2 * 12 * 20
  counters = jax.device_get(result.state.counters)
  stopped, forced = int(counters.stopped.sum()), int(counters.forced)
  assert stopped + forced > 0 and int(counters.needed_rollouts) <= result.history["rollouts"][-1]
  assert np.all(np.isfinite(result.history["best_fitness"][1:]))
  with pytest.raises(ValueError, match="cannot run as a sweep's lane"):
    from mjx_attack.search import make_sweep

    make_sweep(lambda e: make_method("de-race", 3, e, population_size=4), [0.1, 0.2])


def test_a_checkpointed_de_race_resumes_identically(tmp_path):
  assert_resumes_identically(make_method("de-race", 3, 0.5, population_size=6), NoisyLinear(10),
                             jax.random.PRNGKey(2), tmp_path, generations=6, chunk=2)


@pytest.mark.slow
def test_on_the_ant_de_race_steps_fewer_env_steps_per_generation_than_de(ant_env, random_ant_policy):
  from mjx_attack.evaluate import make_fitness

  fitness = make_fitness(ant_env, random_ant_policy, num_rollouts=10, horizon=20)
  runs = {name: run_search(make_method(name, ant_env.action_size, 0.5, population_size=4), fitness,
                           jax.random.PRNGKey(0), Budget(max_generations=2), generations_per_chunk=2)
          for name in ("de", "de-race")}
  de, race = (runs[name].history["env_steps"] for name in ("de", "de-race"))
  assert de[0] == 2 * 4 * 10 * 20
  plan = stage_plan(DERaceConfig(0.5, 4), 10)  # n = (2, 3, 10) rollouts, capacities (4, 2, 1) pairs
  assert race[0] == plan.rollouts_per_generation() * 20 == 2 * (4 * 2 + 2 * 1 + 1 * 7) * 20 < de[0]
  np.testing.assert_array_equal(np.diff(race), race[0])
  assert np.isfinite(runs["de-race"].best_fitness)
