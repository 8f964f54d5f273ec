"""mjx_attack.stats against scipy and numpy by hand, for robots whose returns are negative and positive."""

import math

import numpy as np
import pytest
from scipy import stats as scipy_stats

from mjx_attack import stats


def _paired(baseline_mean, attacked_mean, count=32, seed=0):
  """Returns [M] of two policies on shared rollouts whose means are exactly the ones given."""
  rng = np.random.default_rng(seed)
  shared = rng.normal(0.0, 1.0, count)
  noise = rng.normal(0.0, 0.3, count)
  return baseline_mean + shared - shared.mean(), attacked_mean + shared + noise - (shared + noise).mean()


# (R0, Rδ, direction, words): a robot whose returns are negative (the return fell from −10.46 to −11.98) and
# one whose returns are positive, each under an attack that lowers and one that raises its return.
CASES = [
    pytest.param(-10.46, -11.98, "fell", "dropped by 14.5 %", id="negative-returns-fell"),
    pytest.param(-11.98, -10.46, "rose", "rose by 12.7 %", id="negative-returns-rose"),
    pytest.param(100.0, 85.5, "fell", "dropped by 14.5 %", id="positive-returns-fell"),
    pytest.param(85.5, 100.0, "rose", "rose by 17.0 %", id="positive-returns-rose"),
]


@pytest.mark.parametrize("baseline_mean,attacked_mean,direction,words", CASES)
def test_every_key_and_sentence_has_the_sign_of_the_drop(baseline_mean, attacked_mean, direction, words):
  baseline, attacked = _paired(baseline_mean, attacked_mean)
  test = stats.paired_t_test(baseline, attacked)
  # The keys, recomputed by hand: the drop is R0 − Rδ, relative to |R0|.
  r0, r_delta = baseline.mean(), attacked.mean()
  np.testing.assert_allclose([test["baseline_mean"], test["attacked_mean"]], [r0, r_delta], rtol=1e-12)
  np.testing.assert_allclose(test["mean_drop"], r0 - r_delta, rtol=1e-12)
  np.testing.assert_allclose(test["relative_drop"], (r0 - r_delta) / abs(r0), rtol=1e-12)
  assert test["direction"] == direction
  assert np.sign(test["mean_drop"]) == np.sign(test["relative_drop"]) == (1 if direction == "fell" else -1)
  reference = scipy_stats.ttest_rel(baseline, attacked)
  np.testing.assert_allclose([test["t"], test["p_value"]], [reference.statistic, reference.pvalue], rtol=1e-10)
  assert np.sign(test["t"]) == np.sign(test["mean_drop"])  # baseline − attacked, as scipy orders it
  # The sentence: direction, size, both means and the p-value, all from the numbers above.
  p = f"{reference.pvalue:.1e}" if reference.pvalue < 1e-3 else f"{reference.pvalue:.2g}"
  assert stats.describe_change(test) == (f"{words} ({baseline_mean:.2f} → {attacked_mean:.2f}, "
                                         f"paired t-test p = {p})")
  assert stats.change_words(test) == words
  assert stats.change_words(stats.return_change(baseline_mean, attacked_mean)) == words
  # A clear drop is a fall, never a rise however large and significant.
  assert stats.is_clear_drop(test, 0.10, 0.01) == (direction == "fell")
  assert not stats.is_clear_drop(test, 0.20, 0.01)  # 14.5 % is not 20 %
  wilcoxon = stats.paired_wilcoxon(baseline, attacked)
  assert wilcoxon["direction"] == direction and wilcoxon["relative_drop"] == test["relative_drop"]
  np.testing.assert_allclose(wilcoxon["p_value"], scipy_stats.wilcoxon(baseline, attacked).pvalue, rtol=1e-12)
  assert stats.describe_change(wilcoxon).startswith(f"{words} ({baseline_mean:.2f} → {attacked_mean:.2f}, "
                                                    "paired Wilcoxon test p = ")


@pytest.mark.parametrize("count,shift", [(2, 40.0), (3, 5.0), (8, 40.0), (32, 40.0), (32, 0.5), (200, 10.0)])
def test_paired_t_test_matches_scipy(count, shift):
  rng = np.random.default_rng(count)
  baseline = rng.normal(300.0, 50.0, count)
  attacked = baseline - rng.normal(shift, 30.0, count)
  ours = stats.paired_t_test(baseline, attacked)
  theirs = scipy_stats.ttest_rel(baseline, attacked)
  np.testing.assert_allclose(ours["t"], theirs.statistic, rtol=1e-10)
  np.testing.assert_allclose(ours["p_value"], theirs.pvalue, rtol=1e-10)
  assert ours["df"] == count - 1 and ours["num_rollouts"] == count
  np.testing.assert_allclose(ours["relative_drop"], (baseline.mean() - attacked.mean()) / abs(baseline.mean()),
                             rtol=1e-12)


def test_paired_tests_far_tail_and_degenerate_cases():
  rng = np.random.default_rng(0)
  baseline = rng.normal(300.0, 5.0, 64)
  attacked = baseline - 100.0 + rng.normal(0.0, 5.0, 64)  # p ~ 1e-60
  np.testing.assert_allclose(stats.paired_t_test(baseline, attacked)["p_value"],
                             scipy_stats.ttest_rel(baseline, attacked).pvalue, rtol=1e-10)
  same = stats.paired_t_test([1.0, 2.0], [1.0, 2.0])
  assert same["p_value"] == 1.0 and same["direction"] == "unchanged" and same["mean_drop"] == 0.0
  assert stats.describe_change(same) == "is unchanged (1.50 → 1.50, paired t-test p = 1)"
  constant = stats.paired_t_test([5.0, 6.0], [4.0, 5.0])  # the same drop on every rollout
  assert constant["p_value"] == 0.0 and constant["t"] == math.inf and constant["direction"] == "fell"
  rising = stats.paired_t_test([-5.0, -6.0], [-4.0, -5.0])
  assert rising["t"] == -math.inf and rising["direction"] == "rose" and rising["relative_drop"] == -1.0 / 5.5
  one = stats.paired_t_test([5.0], [4.0])
  assert one["p_value"] is None and one["mean_drop"] == 1.0 and one["direction"] == "fell"
  diverged = stats.paired_t_test([5.0, np.nan], [4.0, 3.0])
  assert diverged["p_value"] is None and diverged["direction"] is None and diverged["mean_drop"] is None
  assert stats.describe_change(diverged).startswith("n/a") and stats.change_words(diverged) == "n/a"
  at_zero = stats.paired_t_test([1.0, -1.0], [-0.5, -1.5])  # R0 = 0: no relative drop, the absolute one
  assert at_zero["relative_drop"] is None and at_zero["mean_drop"] == 1.0
  assert stats.change_words(at_zero) == "dropped by 1.00" and not stats.is_clear_drop(at_zero, 0.1, 0.5)
  assert stats.paired_wilcoxon([1.0, 2.0], [1.0, 2.0])["p_value"] == 1.0
  for paired_test in (stats.paired_t_test, stats.paired_wilcoxon):
    with pytest.raises(ValueError, match="one attacked return per baseline return, got 2 and 3"):
      paired_test([1.0, 2.0], [1.0, 2.0, 3.0])


def test_format_p():
  assert [stats.format_p(p) for p in (None, 0.5, 0.0123, 1.8e-9)] == ["p n/a", "p = 0.5", "p = 0.012",
                                                                      "p = 1.8e-09"]


def test_mean_ci_and_format_ci():
  values = np.array([10.0, 12.0, 9.0, 14.0])
  mean, low, high = stats.mean_ci(values)
  theirs = scipy_stats.t.interval(0.95, values.size - 1, loc=values.mean(), scale=scipy_stats.sem(values))
  np.testing.assert_allclose([mean, low, high], [values.mean(), *theirs], rtol=1e-12)
  assert stats.format_ci(values, ".1f") == f"{mean:.1f} [{low:.1f}, {high:.1f}]"
  assert stats.mean_ci([3.0]) == (3.0, None, None) and stats.format_ci([3.0]) == "3"


@pytest.mark.parametrize("successes,trials", [(0, 10), (7, 10), (10, 10), (989, 1000), (1, 1)])
def test_wilson_interval_matches_the_closed_form(successes, trials):
  z = scipy_stats.norm.ppf(0.975)
  p = successes / trials
  centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
  half = z / (1 + z * z / trials) * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
  np.testing.assert_allclose(stats.wilson_interval(successes, trials), [max(0, centre - half), min(1, centre + half)],
                             rtol=1e-12, atol=1e-15)


def test_wilson_interval_rejects_impossible_counts():
  for successes, trials in ((1, 0), (5, 4), (-1, 4)):
    with pytest.raises(ValueError, match=f"got {successes} of {trials}") as info:
      stats.wilson_interval(successes, trials)
    assert "\n" not in str(info.value)


def test_two_proportion_p():
  a, n_a, b, n_b = 0.9, 200, 0.8, 100
  pooled = (a * n_a + b * n_b) / (n_a + n_b)
  z = (a - b) / math.sqrt(pooled * (1 - pooled) * (1 / n_a + 1 / n_b))
  np.testing.assert_allclose(stats.two_proportion_p(a, n_a, b, n_b), 2 * scipy_stats.norm.sf(z), rtol=1e-12)
  assert stats.two_proportion_p(1.0, 10, 1.0, 20) == 1.0
