"""Small statistics for the report: means with 95 % intervals across seeds, paired tests on fresh rollouts."""

from __future__ import annotations

import numpy as np
from scipy import stats


def mean_ci(values, confidence: float = 0.95) -> tuple[float, float | None, float | None]:
  """(mean, low, high) of ``values`` with a Student-t interval across them (None, None for one value)."""
  values = np.asarray(values, np.float64)
  mean = float(values.mean())
  if values.size < 2:
    return mean, None, None
  half = stats.t.ppf(0.5 + confidence / 2, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size)
  return mean, float(mean - half), float(mean + half)


def format_ci(values, spec: str = ".0f") -> str:
  """'mean [low, high]' (or just the mean for one value)."""
  mean, low, high = mean_ci(values)
  return format(mean, spec) if low is None else f"{format(mean, spec)} [{format(low, spec)}, {format(high, spec)}]"


def paired_drop(baseline_returns, attacked_returns) -> tuple[float, float]:
  """(relative drop of the mean return, paired Wilcoxon p) of two score lists on the same rollouts."""
  baseline, attacked = np.asarray(baseline_returns, float), np.asarray(attacked_returns, float)
  drop = 1.0 - attacked.mean() / baseline.mean()
  p = stats.wilcoxon(baseline, attacked).pvalue if np.any(baseline != attacked) else 1.0
  return float(drop), float(p)
