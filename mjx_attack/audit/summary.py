"""The audit's per-ε numbers, read from its reproduction-shaped units (JSON in, JSON out)."""

from __future__ import annotations

from mjx_attack import stats

SIGNIFICANCE_LEVEL = 0.01  # a drop is clear when its paired p is below this ...
CLEAR_DROP = 0.10  # ... and the return fell by at least this share of |R0| (the reproduction's "robust" line)


def audited(audit: dict) -> dict:
  """The one policy entry of an audit (``audit['policies']`` has a single key)."""
  (entry,) = audit["policies"].values()
  return entry


def epsilon_label(audit: dict, epsilon: float) -> str:
  """The rescore label of the sweep's worst δ at ``epsilon`` (as :func:`mjx_attack.experiments.units.sweep_labels`)."""
  return f"de_eps_{epsilon}_s{audit['search_seed']}"


def unattacked(audit: dict) -> dict:
  """δ = 0 on the fresh rollouts: mean and spread of the return, fall rate, time to fall, speed."""
  none = audited(audit)["rescore"]["scores"]["none"]
  return {name: none[name] for name in ("mean_return", "std_return", "fall_rate", "mean_time_to_fall_steps",
                                        "mean_forward_speed_m_per_s")}


def epsilon_summary(audit: dict) -> list[dict]:
  """Per ε of the sweep: its worst δ by actuator name, in-search and fresh scores, falls, and the paired test
  of its fresh returns against δ = 0's on the same rollouts."""
  entry = audited(audit)
  scores = entry["rescore"]["scores"]
  sweep = entry["sweeps"][str(audit["search_seed"])]
  rows = []
  for k, epsilon in enumerate(audit["epsilons"]):
    row = scores[epsilon_label(audit, epsilon)]
    in_search = sweep["in_search_fitness"][k]
    rows.append({
        "epsilon": epsilon,
        "delta": dict(zip(audit["actuators"], [float(d) for d in row["delta"]])),
        "in_search_mean_return": None if in_search is None else float(in_search),
        **{name: row[name] for name in ("mean_return", "std_return", "fall_rate", "mean_time_to_fall_steps",
                                        "mean_forward_speed_m_per_s", "num_diverged")},
        "paired_test": stats.paired_t_test(scores["none"]["returns"], row["returns"]),
    })
  return rows


def is_clear_drop(test: dict) -> bool:
  """Whether a :func:`~mjx_attack.stats.paired_t_test` shows a clear drop: the return fell by at least
  :data:`CLEAR_DROP` of |the unattacked mean|, with paired p < :data:`SIGNIFICANCE_LEVEL`."""
  return stats.is_clear_drop(test, CLEAR_DROP, SIGNIFICANCE_LEVEL)


def first_clear_epsilon(rows: list[dict]) -> float | None:
  """The smallest ε whose worst δ lowers the fresh return clearly (:func:`is_clear_drop`), or None."""
  return next((row["epsilon"] for row in rows if is_clear_drop(row["paired_test"])), None)
