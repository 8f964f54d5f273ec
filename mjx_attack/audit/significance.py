"""Is a drop real? A paired t-test on per-rollout fresh returns, in plain Python (no scipy at run time).

The re-scores score δ = 0 and the attack on the *same* fresh initial states
(common random numbers), so each rollout gives one paired difference, and the
test asks whether their mean is zero. Student's t distribution is evaluated
through the regularized incomplete beta function (a continued fraction in
float64), accurate far below the p-values a few dozen rollouts reach.
"""

from __future__ import annotations

import math

import numpy as np

TEST_NAME = "paired Student t-test, two-sided, on per-rollout fresh returns (same initial states)"
_TINY = 1e-300


def _beta_continued_fraction(a: float, b: float, x: float) -> float:
  """The continued fraction of I_x(a, b) (modified Lentz), converging fast for x < (a + 1) / (a + b + 2)."""
  c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
  d = 1.0 / (d if abs(d) > _TINY else _TINY)
  fraction = d
  for m in range(1, 1000):
    for numerator in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                      -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
      d = 1.0 + numerator * d
      d = 1.0 / (d if abs(d) > _TINY else _TINY)
      c = 1.0 + numerator / c
      c = c if abs(c) > _TINY else _TINY
      fraction *= c * d
    if abs(c * d - 1.0) < 1e-15:
      break
  return fraction


def regularized_incomplete_beta(a: float, b: float, x: float) -> float:
  """I_x(a, b) for a, b > 0 and 0 <= x <= 1."""
  if not (a > 0 and b > 0 and 0.0 <= x <= 1.0):
    raise ValueError(f"regularized_incomplete_beta needs a, b > 0 and 0 <= x <= 1, got a={a}, b={b}, x={x}")
  if x in (0.0, 1.0):
    return x
  log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
  if x < (a + 1.0) / (a + b + 2.0):
    return math.exp(log_front) * _beta_continued_fraction(a, b, x) / a
  return 1.0 - math.exp(log_front) * _beta_continued_fraction(b, a, 1.0 - x) / b


def student_t_two_sided_p(t: float, df: float) -> float:
  """P(|T| >= |t|) for Student's t with ``df`` degrees of freedom."""
  if math.isinf(t):
    return 0.0
  return regularized_incomplete_beta(df / 2.0, 0.5, df / (df + t * t))


def paired_t_test(baseline_returns, attacked_returns) -> dict:
  """Whether the attack lowers the return: a paired t-test over rollouts that share their initial states.

  Args:
    baseline_returns: [M] δ = 0's return on each fresh rollout.
    attacked_returns: [M] the attack's return on the same rollouts, in the same order.

  Returns:
    ``test`` (what was computed), ``num_rollouts`` M, ``mean_drop`` (mean of
    baseline − attacked), ``relative_drop`` (1 − attacked mean / baseline mean),
    ``t``, ``df`` (M − 1) and ``p_value`` (two-sided); t and p are None when
    M < 2 or a return is not finite. Identical returns give p = 1; a constant
    non-zero difference gives p = 0.
  """
  baseline = np.asarray(baseline_returns, np.float64).ravel()
  attacked = np.asarray(attacked_returns, np.float64).ravel()
  if baseline.shape != attacked.shape:
    raise ValueError(f"paired returns must have one attacked return per baseline return, got {baseline.size} "
                     f"and {attacked.size}")
  difference = baseline - attacked
  count = int(difference.size)
  result = {"test": TEST_NAME, "num_rollouts": count, "mean_drop": None, "relative_drop": None, "t": None,
            "df": max(count - 1, 0), "p_value": None}
  if count == 0 or not np.all(np.isfinite(difference)):
    return result
  mean = float(difference.mean())
  result["mean_drop"] = mean
  base_mean = float(baseline.mean())
  result["relative_drop"] = mean / base_mean if base_mean != 0 else None
  if count < 2:
    return result
  spread = float(difference.std(ddof=1))
  if spread == 0.0:
    result["t"], result["p_value"] = (0.0, 1.0) if mean == 0.0 else (math.copysign(math.inf, mean), 0.0)
    return result
  t = mean / (spread / math.sqrt(count))
  result["t"], result["p_value"] = t, student_t_two_sided_p(t, count - 1)
  return result


def format_p(p_value: float | None) -> str:
  """'p = 3.2e-05' (or 'p n/a' when the test could not be computed)."""
  return "p n/a" if p_value is None else f"p = {p_value:.2g}" if p_value >= 1e-3 else f"p = {p_value:.1e}"
