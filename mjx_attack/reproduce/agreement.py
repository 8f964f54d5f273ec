"""MJX beside MuJoCo C: each re-scored δ's drop in both engines, with 95 % intervals, and which disagree.

A drop is (R0 − Rδ) / |R0| (:func:`mjx_attack.stats.relative_drop`) of one engine's own paired episodes:
the re-score's fresh MJX rollouts, or the cross-check's MuJoCo C episodes, each with its δ = 0 on the
same initial states. Its interval is a paired percentile bootstrap over episodes. The two engines' episodes
are independent samples, so the difference of the drops (MJX − MuJoCo C) gets a normal interval from the
two bootstrap standard errors.

Two engines that integrate differently (MJX in the victim's training solve, MuJoCo C converged) are never
equal to the last digit, and with hundreds of episodes of a robot that falls at the same step every time
the interval is narrow enough to exclude 0 for a difference of a hundredth of a point. So the verdict
compares the interval with a margin of :data:`MARGIN` (points of the unattacked return, the tolerance the
claims' own rules use): **agree** when the whole interval lies within ±margin, **disagree** when it lies
wholly beyond it, **unclear** when it straddles the margin. Whether the interval excludes 0 is reported
beside it (``significant``).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import stats

from mjx_attack.reproduce.crosscheck import UNATTACKED, group_of
from mjx_attack.stats import relative_drop

CONFIDENCE = 0.95
RESAMPLES = 2000
BOOTSTRAP_SEED = 0  # fixed: the report's intervals do not change from one rendering to the next
MARGIN = 0.05  # points of |R0|: F1 calls two methods comparable within 5 % of the unattacked return


def _drop_statistic(baseline: np.ndarray, attacked: np.ndarray, axis: int = -1) -> np.ndarray:
  base = np.mean(baseline, axis=axis)
  return (base - np.mean(attacked, axis=axis)) / np.abs(base)


def drop_with_interval(baseline_returns, attacked_returns, *, confidence: float = CONFIDENCE,
                       resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED) -> dict:
  """The relative drop of paired per-episode returns, with its paired bootstrap interval.

  Args:
    baseline_returns: [n] δ = 0's return per episode.
    attacked_returns: [n] the attack's return on the same episodes, in the same order.

  Returns:
    ``relative_drop`` ((R0 − Rδ) / |R0|), ``low`` / ``high`` (percentile bootstrap interval over episodes,
    resampled in pairs), ``standard_error`` (the bootstrap's), ``baseline_mean``, ``attacked_mean``,
    ``episodes``.

  Raises:
    ValueError: unpaired sizes, fewer than 2 episodes, or R0 = 0 (no relative drop).
  """
  baseline, attacked = np.asarray(baseline_returns, np.float64), np.asarray(attacked_returns, np.float64)
  if baseline.shape != attacked.shape or baseline.ndim != 1 or baseline.size < 2:
    raise ValueError(f"a paired drop needs two equal-length lists of >= 2 returns, got {baseline.shape} and "
                     f"{attacked.shape}")
  drop = relative_drop(float(baseline.mean()), float(attacked.mean()))
  if drop is None:
    raise ValueError("the unattacked mean return is 0: a relative drop is undefined")
  result = {"relative_drop": drop, "baseline_mean": float(baseline.mean()),
            "attacked_mean": float(attacked.mean()), "episodes": int(baseline.size)}
  if np.all(baseline - attacked == (baseline - attacked)[0]):  # no spread to resample
    return {**result, "low": drop, "high": drop, "standard_error": 0.0}
  boot = stats.bootstrap((baseline, attacked), _drop_statistic, paired=True, vectorized=True,
                         n_resamples=resamples, confidence_level=confidence, method="percentile",
                         rng=np.random.default_rng(seed))
  return {**result, "low": float(boot.confidence_interval.low), "high": float(boot.confidence_interval.high),
          "standard_error": float(boot.standard_error)}


def difference(mjx: dict, mujoco_c: dict, confidence: float = CONFIDENCE, margin: float = MARGIN) -> dict:
  """MJX's drop minus MuJoCo C's (two :func:`drop_with_interval` dicts of independent episodes), its normal
  interval from their standard errors, ``significant`` (the interval excludes 0) and ``verdict``: 'agree'
  (the interval within ±``margin``), 'disagree' (wholly beyond it) or 'unclear' (across it)."""
  estimate = mjx["relative_drop"] - mujoco_c["relative_drop"]
  half = stats.norm.ppf(0.5 + confidence / 2) * float(np.hypot(mjx["standard_error"], mujoco_c["standard_error"]))
  low, high = estimate - half, estimate + half
  if -margin < low and high < margin:
    verdict = "agree"
  elif low > margin or high < -margin:
    verdict = "disagree"
  else:
    verdict = "unclear"
  return {"estimate": estimate, "low": low, "high": high, "significant": bool(low > 0 or high < 0),
          "verdict": verdict}


def side_by_side(mjx_scores: dict, mujoco_c_scores: dict) -> list[dict]:
  """One row per δ scored in both engines (every label of ``mujoco_c_scores`` but δ = 0, by ε or method in
  the re-score's order, then by search seed):
  ``label``, ``group`` (its ε or method), ``mjx`` and ``mujoco_c`` (:func:`drop_with_interval` plus
  ``fall_rate``), and ``difference``. Both score dicts map labels to dicts with ``returns`` and ``fall_rate``."""
  groups = list(dict.fromkeys(group_of(label) for label in mjx_scores))
  labels = sorted((label for label in mujoco_c_scores if label != UNATTACKED and label in mjx_scores),
                  key=lambda label: (groups.index(group_of(label)), int(label.rsplit("_s", 1)[1])))
  rows = []
  for label in labels:
    checked = mujoco_c_scores[label]
    mjx = {**drop_with_interval(mjx_scores[UNATTACKED]["returns"], mjx_scores[label]["returns"]),
           "fall_rate": mjx_scores[label]["fall_rate"]}
    mujoco_c = {**drop_with_interval(mujoco_c_scores[UNATTACKED]["returns"], checked["returns"]),
                "fall_rate": checked["fall_rate"]}
    rows.append({"label": label, "group": group_of(label), "mjx": mjx, "mujoco_c": mujoco_c,
                 "difference": difference(mjx, mujoco_c)})
  return rows


def _percent(value: float) -> str:
  return f"{100 * value:.1f}"


def _interval(drop: dict) -> str:
  return f"{_percent(drop['relative_drop'])} [{_percent(drop['low'])}, {_percent(drop['high'])}]"


def _difference_cell(d: dict) -> str:
  """A :func:`difference` in points: 'estimate [low, high]'."""
  return f"{_percent(d['estimate'])} [{_percent(d['low'])}, {_percent(d['high'])}]"


def table_lines(rows: list[dict], describe) -> list[str]:
  """The side-by-side table in markdown; ``describe(label)`` names a δ ('DE ε = 0.3, search seed 1')."""
  lines = ["| δ | MJX drop % [95 % CI] | MuJoCo C drop % [95 % CI] | MJX − MuJoCo C, points [95 % CI] | "
           "falls MJX / MuJoCo C | agree? |", "|---|---|---|---|---|---|"]
  for row in rows:
    d = row["difference"]
    lines.append(f"| {describe(row['label'])} | {_interval(row['mjx'])} | {_interval(row['mujoco_c'])} | "
                 f"{_difference_cell(d)} | "
                 f"{row['mjx']['fall_rate']:.0%} / {row['mujoco_c']['fall_rate']:.0%} | "
                 f"{'**disagree**' if d['verdict'] == 'disagree' else d['verdict']} |")
  return lines


def disagreement_line(rows: list[dict], describe) -> str:
  """Sentences naming the δ whose drops disagree or are unclear, and how many differ at all."""
  def named(verdict: str) -> list[str]:
    return [f"{describe(r['label'])} (MJX {_percent(r['mjx']['relative_drop'])} %, MuJoCo C "
            f"{_percent(r['mujoco_c']['relative_drop'])} %)" for r in rows if r["difference"]["verdict"] == verdict]

  margin = f"±{_percent(MARGIN)} points"
  disagree, unclear = named("disagree"), named("unclear")
  agree = len(rows) - len(disagree) - len(unclear)
  lines = [f"{agree} of {len(rows)} drops agree within {margin}."]
  if disagree:
    lines.append(f"{len(disagree)} disagree by more than {margin}: " + "; ".join(disagree) + ".")
  if unclear:
    lines.append(f"{len(unclear)} unclear (the interval crosses {margin}): " + "; ".join(unclear) + ".")
  significant = sum(r["difference"]["significant"] for r in rows)
  chance = (f"; with {len(rows)} intervals at {CONFIDENCE:.0%}, about {(1 - CONFIDENCE) * len(rows):.1f} would "
            "by chance alone if the engines agreed exactly" if len(rows) > 1 else "")
  lines.append(f"The difference's interval excludes 0 for {significant} of {len(rows)}{chance}.")
  return " ".join(lines)


def solve_lines(rows: list[dict], others: list[dict], describe) -> list[str]:
  """The δ whose drops do not agree, each in MuJoCo C under other solves (``others``: cross-check records)
  beside MJX's: where MJX agrees with MuJoCo C in the victims' own solve but not in the converged one, the
  difference is the solve's, not the engine's."""
  flagged = [r for r in rows if r["difference"]["verdict"] != "agree"]
  lines = []
  for record in others:
    scores, physics = record["scores"], record["identity"]["physics"]
    cells = []
    for row in flagged:
      if row["label"] not in scores or UNATTACKED not in scores:
        continue
      drop = drop_with_interval(scores[UNATTACKED]["returns"], scores[row["label"]]["returns"])
      beside = difference(row["mjx"], drop)
      cells.append(f"{describe(row['label'])}: {_interval(drop)} %, falls {scores[row['label']]['fall_rate']:.0%} "
                   f"(MJX − it: {_difference_cell(beside)} points, {beside['verdict']})")
    if cells:
      lines += [f"The same δ in MuJoCo C under `{physics['name']}` ({physics['description']}), "
                f"{record['identity']['episodes']} episodes from the same seeds: " + "; ".join(cells) + ". Where "
                "MJX agrees with this solve but not with the converged one, the difference is the solve's.", ""]
  return lines


def describe_label(label: str, compare_epsilon: float) -> str:
  """A re-scored δ in words: 'DE ε = 0.3, search seed 1', 'random search ε = 0.5, search seed 0'."""
  from mjx_attack.experiments.figures import LABELS

  group, seed = group_of(label), label.rsplit("_s", 1)[1]
  if group.startswith("de_eps_"):
    return f"DE ε = {group[len('de_eps_'):]}, search seed {seed}"
  method = group[len("compare_"):]
  return f"{LABELS.get(method, method)} ε = {compare_epsilon}, search seed {seed}"


def _header(p: str, entry: dict, check: dict) -> list[str]:
  ident, rescore = check["identity"], entry["rescore"]
  physics = ident["physics"]
  mjx_none, c_none = rescore["scores"][UNATTACKED], check["scores"][UNATTACKED]
  return [f"Policy seed {p}: {len(check['scores']) - 1} of {len(check['labels']) - 1} re-scored δ run in MuJoCo C "
          f"({physics['name']}: {physics['description']}), {ident['episodes']} episodes each (numpy seeds "
          f"{ident['seeds'][0]}–{ident['seeds'][1]}, T = {ident['horizon']}), every δ on the same episodes as "
          f"δ = 0; commit {check['commit']}, {check['cpu'].get('model', 'CPU')}. MJX: the re-score's "
          f"{rescore['rollouts']} fresh rollouts in {rescore['physics']} (the victim's training physics) on "
          f"{rescore.get('device', {}).get('kind', 'its device')}.", "",
          f"Unattacked: MJX {mjx_none['mean_return']:.1f} (falls {mjx_none['fall_rate']:.1%}), MuJoCo C "
          f"{c_none['mean_return']:.1f} (falls {c_none['fall_rate']:.1%}).", ""]


def crosscheck_section(result: dict, checks: dict[str, dict], other_solves: dict[str, list[dict]] | None = None
                       ) -> list[str]:
  """The report's MuJoCo C section of one robot: per policy seed with a re-score, its cross-check's drops
  beside MJX's (``checks``: policy seed -> cross-check record), or what is still to run; for the δ that do not
  agree, their drops in the other solves of ``other_solves`` (policy seed -> cross-check records)."""
  lines = ["Drops are (R0 − Rδ) / |R0| in each engine's own paired episodes; 95 % intervals: paired percentile "
           f"bootstrap ({RESAMPLES} resamples); the difference's: normal, from the two bootstrap standard errors "
           f"(independent episodes). *Agree*: the difference's 95 % interval lies within ±{_percent(MARGIN)} points (the "
           "claims' own tolerance); **disagree**: it lies wholly beyond them; *unclear*: it crosses them.", ""]
  rescored = {p: e for p, e in result["policies"].items() if e.get("rescore") is not None}
  if not rescored:
    return [f"Nothing to cross-check yet: no policy seed of {result['env']} has its re-score, so there are no "
            "fresh MJX returns to set beside MuJoCo C's (`python -m mjx_attack.reproduce crosscheck --env "
            f"{result['env']}` runs once `rescore-p<k>` exists).", ""]
  for p, entry in rescored.items():
    check = checks.get(p)
    if check is None:
      lines += [f"Policy seed {p}: not cross-checked yet (`python -m mjx_attack.reproduce crosscheck --env "
                f"{result['env']} --policy-seed {p}`).", ""]
      continue
    describe = functools.partial(describe_label, compare_epsilon=result["compare_epsilon"])
    rows = side_by_side(entry["rescore"]["scores"], check["scores"])
    lines += [*_header(p, entry, check), *table_lines(rows, describe), "", disagreement_line(rows, describe), ""]
    lines += [*solve_lines(rows, (other_solves or {}).get(p, []), describe)]
    missing = [label for label in check["labels"] if label not in check["scores"]]
    if missing:
      lines += [f"Still to run in MuJoCo C (`--resume` continues): {', '.join(missing)}.", ""]
  return lines
