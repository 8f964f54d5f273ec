"""Markdown tables of the experiment units' results that every report shares (the reproduction's, the
audit's): a δ's return split into reward terms, and a δ's joints taken apart."""

from __future__ import annotations

import numpy as np

from mjx_attack.experiments import figures

TERMS = ("reward_forward", "reward_ctrl", "reward_ctrl_applied", "reward_contact", "reward_survive")
JOINT_MATTERS = 0.05  # leaving a joint out changes the attacked return by ≥ 5 % of the unattacked mean


def rescored_scores(entry: dict) -> dict:
  """A policy seed's re-scored δ by label."""
  return entry["rescore"]["scores"]


def labels_with(entry: dict, prefix: str) -> list[str]:
  """The re-scored labels that start with ``prefix`` (one a search seed)."""
  return [label for label in rescored_scores(entry) if label.startswith(prefix)]


def mean_terms(entry: dict, prefix: str) -> dict:
  rows = [rescored_scores(entry)[label] for label in labels_with(entry, prefix)] if prefix != "none" else [rescored_scores(entry)["none"]]
  mean = {name: float(np.mean([r["reward_terms"].get(name, np.nan) for r in rows])) for name in TERMS}
  mean.update(fall_rate=float(np.mean([r["fall_rate"] for r in rows])),
              mean_return=float(np.mean([r["mean_return"] for r in rows])),
              mean_return_applied_ctrl=float(np.mean([r["mean_return_applied_ctrl"] for r in rows])))
  return mean


def decomposition(result: dict) -> list[str]:
  """Each δ's return split into reward terms, per policy seed, and where each drop goes."""
  rows = [("none", "no attack")] + [(f"de_eps_{e}_s", f"DE ε = {e}") for e in result["epsilons"]]
  rows += [(f"compare_{m}_s", f"{figures.LABELS[m]} ε = {result['compare_epsilon']}") for m in result["methods"]]
  lines = ["| policy seed | δ | forward | ctrl (commanded) | ctrl (applied) | contact | healthy bonus | falls | "
           "return (paper) | return (applied torque) |", "|---|---|---|---|---|---|---|---|---|---|"]
  split = ["| policy seed | δ | drop (paper scoring) | of which accounting | physics: fewer healthy steps | "
           "physics: forward progress | physics: applied ctrl + contact |", "|---|---|---|---|---|---|---|"]
  for p, entry in result["policies"].items():
    base = mean_terms(entry, "none")
    for prefix, name in rows:
      t = mean_terms(entry, prefix)
      lines.append(f"| {p} | {name} | {t['reward_forward']:.1f} | {t['reward_ctrl']:.1f} | "
                   f"{t['reward_ctrl_applied']:.1f} | {t['reward_contact']:.1f} | {t['reward_survive']:.1f} | "
                   f"{t['fall_rate']:.0%} | {t['mean_return']:.1f} | {t['mean_return_applied_ctrl']:.1f} |")
      if prefix == "none":
        continue
      drop = base["mean_return"] - t["mean_return"]
      accounting = (t["mean_return_applied_ctrl"] - t["mean_return"]) - (base["mean_return_applied_ctrl"]
                                                                           - base["mean_return"])
      survive = base["reward_survive"] - t["reward_survive"]
      forward = base["reward_forward"] - t["reward_forward"]
      other = (base["reward_ctrl_applied"] + base["reward_contact"]) - (t["reward_ctrl_applied"] + t["reward_contact"])
      split.append(f"| {p} | {name} | {drop:.1f} | {accounting:.1f} | {survive:.1f} | {forward:.1f} | {other:.1f} |")
  return lines + ["", "Where each drop goes (mean over search seeds; the columns after the first add up to it): "
                  "*accounting* is control cost the paper charges on commanded torque beyond the actuator's "
                  "ctrlrange, which MuJoCo never applies; the rest is physics.", "", *split]


def attribution(result: dict) -> tuple[list[str], dict[str, list[str]]]:
  """Each policy seed's attribution table, and the joints that matter (policy seed -> actuator names)."""
  names = result["actuators"]
  lines, matters = [], {}
  for p, entry in result["policies"].items():
    a = entry["attribution"]["scores"]
    none, best = a["none"]["mean_return"], a["best"]["mean_return"]
    lines += [f"Policy seed {p}: best δ at ε = {result['compare_epsilon']} scores {best:.1f} (no attack {none:.1f}) "
              f"on {entry['attribution']['rollouts']} fresh rollouts.", "",
              "| actuator | best δ_i | alone at +ε | alone at −ε | best δ without it | recovered by leaving it out |",
              "|---|---|---|---|---|---|"]
    effects = []
    for i, name in enumerate(names):
      without = a[f"without_{i}"]["mean_return"]
      effects.append((without - best) / abs(none))
      lines.append(f"| {name} | {a['best']['delta'][i]:+.3f} | {a[f'only_{i}+']['mean_return']:.1f} | "
                   f"{a[f'only_{i}-']['mean_return']:.1f} | {without:.1f} | {100 * effects[-1]:+.1f} % |")
    matters[p] = [names[i] for i in np.argsort(effects)[::-1] if effects[i] >= JOINT_MATTERS]
    lines += ["", f"Joints that matter (leaving one out recovers ≥ {JOINT_MATTERS:.0%} of the unattacked return): "
              f"{', '.join(matters[p]) or 'none alone'}.", ""]
  return lines, matters
