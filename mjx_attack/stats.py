"""Statistics of results and reports, on scipy.stats: paired tests of fresh returns, intervals, and the words
for a change of the return that hold for returns of either sign.

A drop is ``mean_drop = R0 − Rδ`` (the unattacked mean minus the attacked mean), relative to ``|R0|``:
positive when the attack lowers the return, whatever the sign of the returns. A return that goes from
−10.46 to −11.98 fell by 14.5 %; one that goes from 100 to 85 fell by 15 %.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

T_TEST = "paired Student t-test, two-sided, on per-rollout fresh returns (same initial states)"
WILCOXON_TEST = "paired Wilcoxon signed-rank test, two-sided, on per-rollout fresh returns (same initial states)"
SHORT_NAMES = {T_TEST: "paired t-test", WILCOXON_TEST: "paired Wilcoxon test"}
DIRECTIONS = ("fell", "rose", "unchanged")


def relative_drop(baseline_mean: float, attacked_mean: float) -> float | None:
  """(R0 − Rδ) / |R0|: positive when the return fell, for returns of either sign; None when R0 = 0."""
  return None if baseline_mean == 0 else (baseline_mean - attacked_mean) / abs(baseline_mean)


def return_change(baseline_mean: float, attacked_mean: float) -> dict:
  """``baseline_mean``, ``attacked_mean``, ``mean_drop`` (R0 − Rδ), ``relative_drop`` (mean_drop / |R0|,
  None when R0 = 0) and ``direction`` ('fell', 'rose' or 'unchanged') of two mean returns."""
  baseline_mean, attacked_mean = float(baseline_mean), float(attacked_mean)
  drop = baseline_mean - attacked_mean
  return {"baseline_mean": baseline_mean, "attacked_mean": attacked_mean, "mean_drop": drop,
          "relative_drop": relative_drop(baseline_mean, attacked_mean),
          "direction": "fell" if drop > 0 else "rose" if drop < 0 else "unchanged"}


def _paired(baseline_returns, attacked_returns) -> tuple[np.ndarray, np.ndarray]:
  baseline = np.asarray(baseline_returns, np.float64).ravel()
  attacked = np.asarray(attacked_returns, np.float64).ravel()
  if baseline.shape != attacked.shape:
    raise ValueError(f"paired returns must have one attacked return per baseline return, got {baseline.size} "
                     f"and {attacked.size}")
  return baseline, attacked


def _untested(test: str, baseline: np.ndarray, attacked: np.ndarray, statistic: str) -> dict:
  """A test's dict with the change filled in (None where a return is not finite or there are none) and its
  statistic and p still None."""
  result = {"test": test, "num_rollouts": int(baseline.size), "baseline_mean": None, "attacked_mean": None,
            "mean_drop": None, "relative_drop": None, "direction": None, statistic: None, "p_value": None}
  if baseline.size and np.all(np.isfinite(baseline)) and np.all(np.isfinite(attacked)):
    result.update(return_change(baseline.mean(), attacked.mean()))
  return result


def paired_t_test(baseline_returns, attacked_returns) -> dict:
  """Whether the attack changes the return: a paired t-test (scipy's ``ttest_rel``) over rollouts that share
  their initial states.

  Args:
    baseline_returns: [M] δ = 0's return on each fresh rollout.
    attacked_returns: [M] the attack's return on the same rollouts, in the same order.

  Returns:
    ``test`` (what was computed), ``num_rollouts`` M, the keys of :func:`return_change`, ``t``, ``df``
    (M − 1) and ``p_value`` (two-sided). The change is None when a return is not finite; t and p also when
    M < 2. Identical returns give p = 1; a constant non-zero difference gives p = 0.
  """
  baseline, attacked = _paired(baseline_returns, attacked_returns)
  result = _untested(T_TEST, baseline, attacked, "t")
  result["df"] = max(baseline.size - 1, 0)
  if result["mean_drop"] is None or baseline.size < 2:
    return result
  difference = baseline - attacked
  if np.all(difference == difference[0]):  # no spread: scipy's t is 0/0 or x/0
    drop = float(difference[0])
    result["t"], result["p_value"] = (0.0, 1.0) if drop == 0 else (math.copysign(math.inf, drop), 0.0)
    return result
  test = stats.ttest_rel(baseline, attacked)
  result["t"], result["p_value"] = float(test.statistic), float(test.pvalue)
  return result


def paired_wilcoxon(baseline_returns, attacked_returns) -> dict:
  """As :func:`paired_t_test`, with scipy's Wilcoxon signed-rank test (``statistic`` for ``t``, no ``df``);
  identical returns give p = 1."""
  baseline, attacked = _paired(baseline_returns, attacked_returns)
  result = _untested(WILCOXON_TEST, baseline, attacked, "statistic")
  if result["mean_drop"] is None:
    return result
  if np.all(baseline == attacked):  # scipy refuses a sample of zero differences
    result["statistic"], result["p_value"] = 0.0, 1.0
    return result
  test = stats.wilcoxon(baseline, attacked)
  result["statistic"], result["p_value"] = float(test.statistic), float(test.pvalue)
  return result


P_FLOOR = 1e-300  # below it a double's p-value has underflowed (to 0 or a subnormal): said as 'p < 1e-300'


def format_p(p_value: float | None) -> str:
  """'p = 0.032', 'p = 3.2e-05', 'p < 1e-300' where the p-value underflowed, or 'p n/a' when the test could
  not be computed."""
  if p_value is None:
    return "p n/a"
  if p_value < P_FLOOR:
    return f"p < {P_FLOOR:.0e}"
  return f"p = {p_value:.2g}" if p_value >= 1e-3 else f"p = {p_value:.1e}"


def change_words(change: dict) -> str:
  """'dropped by 14.5 %', 'rose by 3.0 %' or 'is unchanged' for a dict with :func:`return_change`'s keys (the
  absolute change, 'dropped by 1.52', where R0 = 0; 'n/a' where it is None). A return drops (direction
  'fell'); robots fall, which :func:`mjx_attack.evaluate.summarize`'s fall rates say."""
  direction = change.get("direction")
  if direction not in DIRECTIONS:
    return "n/a"
  if direction == "unchanged":
    return "is unchanged"
  relative = change["relative_drop"]
  size = f"{abs(change['mean_drop']):.2f}" if relative is None else f"{100 * abs(relative):.1f} %"
  return f"{'dropped' if direction == 'fell' else direction} by {size}"


def describe_change(test: dict, spec: str = ".2f") -> str:
  """A paired test in words: 'dropped by 14.5 % (-10.46 → -11.98, paired t-test p = 1.8e-09)'.

  Args:
    test: :func:`paired_t_test` or :func:`paired_wilcoxon`'s dict.
    spec: format of the two mean returns.
  """
  if test.get("direction") not in DIRECTIONS:
    return f"n/a (no finite returns to compare, {SHORT_NAMES.get(test.get('test'), 'paired test')} not run)"
  means = f"{format(test['baseline_mean'], spec)} → {format(test['attacked_mean'], spec)}"
  return (f"{change_words(test)} ({means}, {SHORT_NAMES.get(test['test'], test['test'])} "
          f"{format_p(test['p_value'])})")


def is_clear_drop(test: dict, min_relative_drop: float, significance_level: float) -> bool:
  """Whether a paired test shows the return fell by at least ``min_relative_drop`` of |R0| with
  p < ``significance_level`` (a rise, however large, is never a drop)."""
  return (test.get("direction") == "fell" and test["relative_drop"] is not None
          and test["relative_drop"] >= min_relative_drop
          and test["p_value"] is not None and test["p_value"] < significance_level)


def mean_ci(values, confidence: float = 0.95) -> tuple[float, float | None, float | None]:
  """(mean, low, high) of ``values`` with a Student-t interval across them (None, None for one value; a NaN
  mean for none)."""
  values = np.asarray(values, np.float64)
  if values.size == 0:
    return math.nan, None, None
  mean = float(values.mean())
  if values.size < 2:
    return mean, None, None
  half = stats.t.ppf(0.5 + confidence / 2, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size)
  return mean, float(mean - half), float(mean + half)


def format_ci(values, spec: str = ".0f") -> str:
  """'mean [low, high]' (or just the mean for one value)."""
  mean, low, high = mean_ci(values)
  return format(mean, spec) if low is None else f"{format(mean, spec)} [{format(low, spec)}, {format(high, spec)}]"


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
  """The Wilson score interval of a binomial proportion (scipy's ``binomtest(...).proportion_ci``)."""
  if trials < 1 or not 0 <= successes <= trials:
    raise ValueError(f"a proportion needs 0 <= successes <= trials and trials >= 1, got {successes} of {trials}")
  interval = stats.binomtest(int(successes), int(trials)).proportion_ci(confidence_level=confidence, method="wilson")
  return float(interval.low), float(interval.high)


def two_proportion_p(a: float, n_a: int, b: float, n_b: int) -> float:
  """Two-sided p-value of a pooled two-proportion z-test of fractions ``a`` of ``n_a`` and ``b`` of ``n_b``
  (1.0 where both are 0 or both 1)."""
  pooled = (a * n_a + b * n_b) / (n_a + n_b)
  spread = math.sqrt(pooled * (1 - pooled) * (1 / n_a + 1 / n_b))
  return 1.0 if spread == 0 else float(2 * stats.norm.sf(abs(a - b) / spread))
