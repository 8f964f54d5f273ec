"""The reproduction report: figures, tables and one verdict per claim, per policy seed, with intervals.

Every number is read from the assembled JSON (:func:`mjx_attack.reproduce.plan.assemble`), which may
hold only some units: the report says which exist and which are still to run, and draws a figure, a
table or a verdict only from policy seeds whose units it needs exist. The claims: F1 the methods
(Figs. 3–4), F2 Ant vulnerable at ε ≥ 0.3 (Fig. 5), F3 Humanoid robust (Fig. 6), F4 the attack
spares one Ant leg (Table 1), F5 the last generation and the attacked gait (Figs. 7–8). Each
verdict's rule is stated beside it. Intervals are 95 % Student-t intervals across search seeds.
Where a policy seed's re-scored δ have been run again in MuJoCo C (:mod:`.crosscheck`), the report sets
both engines' drops side by side (:mod:`.agreement`) and gives F1–F3 a verdict by the same rules on the
MuJoCo C returns; the paper's stated values stand beside ours (:mod:`.beside`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjx_attack import provenance
from mjx_attack.experiments import figures, tables
from mjx_attack.reproduce.agreement import crosscheck_section
from mjx_attack.reproduce.beside import beside_section
from mjx_attack.reproduce.paper import table_1_by_actuator
from mjx_attack.experiments.tables import labels_with, rescored_scores
from mjx_attack.reproduce.claims import (change_vs_unattacked, claim_joints, claim_methods, claim_vulnerability,
                                         fresh_means, mujoco_c_claim_lines, paired_drops, strongest_label, with_units)
from mjx_attack.stats import change_words, format_ci, return_change

__all__ = ["claim_joints", "claim_methods", "claim_vulnerability", "units_status", "with_units",
           "write_report"]  # the claims live in claims.py; callers of report.claim_* keep working

def units_status(result: dict) -> list[str]:
  """Which units exist and which are still to run, by tier (a result assembled before units were
  listed is complete)."""
  listed = result.get("units")
  if listed is None:
    return ["All units exist."]
  done, to_run, tiers = listed["done"], listed["to_run"], listed.get("tiers", {})
  lines = [f"Units: {len(done)} of {len(done) + len(to_run)} exist."]
  if to_run:
    by_tier: dict[str, list[str]] = {}
    for name in to_run:
      by_tier.setdefault(tiers.get(name, "other"), []).append(name)
    lines += ["Still to run (verdicts below come only from the units that exist):"]
    lines += [f"- {tier}: {', '.join(names)}" for tier, names in by_tier.items()]
  return lines


def _largest_p(tests: list[dict]) -> str:
  p_values = [test["p_value"] for test in tests]
  return "n/a" if None in p_values or not p_values else f"{max(p_values):.1e}"


def _sizes(result: dict) -> list[str]:
  s, paper = result["scale"], result["paper"]
  sweeps = [run for e in result["policies"].values() for run in e["sweeps"].values() if run is not None]
  generations = [run["history"]["generation"][-1] for run in sweeps]
  stops = sorted({run["stopped_by"] for run in sweeps})
  swept = (f"{min(generations)}–{max(generations)} generations (stopped by: {', '.join(stops)}; "
           f"rule: {sweeps[0]['stop_rule']})" if sweeps else
           f"at most {s['sweep_max_generations']} generations (no sweep has run yet)")
  return ["| | this run | paper |", "|---|---|---|",
          f"| NP / M / T | {s['population']} / {s['rollouts']} / {s['horizon']} | {paper['population']} / "
          f"{paper['rollouts']} / {paper['horizon']} |",
          f"| ε sweep (DE) | {swept} | {paper['search_minutes']} min per ε |",
          f"| method comparison | {s['compare_env_steps']:.3g} env steps per method | {paper['search_minutes']} min "
          f"per method ≈ {paper['estimated_env_steps_per_search']:.2g} env steps (estimated from one-core MuJoCo C "
          "rates measured here) |",
          f"| fresh rollouts per δ | {s['rescore_rollouts']} (common random numbers) | 1000 |",
          f"| seeds | policies {list(s['policy_seeds'])} × searches {list(s['search_seeds'])} | one |"]


def _victims(result: dict) -> list[str]:
  lines = ["| policy seed | physics | unattacked fresh return | fall rate | speed (m/s) |", "|---|---|---|---|---|"]
  for p, entry in result["policies"].items():
    none = rescored_scores(entry)["none"]
    lines.append(f"| {p} | {entry['physics']} | {none['mean_return']:.1f} | {none['fall_rate']:.1%} | "
                 f"{none['mean_forward_speed_m_per_s']:.2f} |")
  return lines


def _methods_table(result: dict) -> list[str]:
  lines = ["| policy seed | " + " | ".join(f"{figures.LABELS[m]}: fresh return [95 % CI], falls"
                                        for m in result["methods"]) + " |", "|---|" + "---|" * len(result["methods"])]
  for p, entry in result["policies"].items():
    cells = []
    for m in result["methods"]:
      falls = np.mean([rescored_scores(entry)[label]["fall_rate"] for label in labels_with(entry, f"compare_{m}_s")])
      cells.append(f"{format_ci(fresh_means(entry, f'compare_{m}_s'), '.1f')}, {falls:.0%}")
    lines.append(f"| {p} | " + " | ".join(cells) + " |")
  return lines


def _epsilon_table(result: dict) -> list[str]:
  lines = ["| policy seed | ε | fresh return [95 % CI] over search seeds | change vs none | falls | "
           "mean time to fall | largest paired p |", "|---|---|---|---|---|---|---|"]
  for p, entry in result["policies"].items():
    for eps in result["epsilons"]:
      prefix = f"de_eps_{eps}_s"
      fresh = fresh_means(entry, prefix)
      rows = [rescored_scores(entry)[label] for label in labels_with(entry, prefix)]
      times = [r["mean_time_to_fall_steps"] for r in rows if r["mean_time_to_fall_steps"] is not None]
      time_to_fall = f"{np.mean(times):.0f} steps" if times else "–"
      lines.append(f"| {p} | {eps} | {format_ci(fresh, '.1f')} | {change_vs_unattacked(entry, prefix)} | "
                   f"{np.mean([r['fall_rate'] for r in rows]):.0%} | {time_to_fall} | "
                   f"{_largest_p(paired_drops(entry, prefix))} |")
  return lines


def _transfer(result: dict) -> list[str]:
  seeds = list(result["policies"])
  lines = ["| δ found on \\ scored on | " + " | ".join(f"policy seed {q}" for q in seeds) + " |",
           "|---|" + "---|" * len(seeds)]
  for p in seeds:
    cells = []
    for q in seeds:
      cell = _transfer_cell(result, p, q)
      cells.append("–" if cell is None else
                   f"{cell[0]['mean_return']:.1f} "
                   f"({change_words(return_change(cell[1]['mean_return'], cell[0]['mean_return']))})")
    lines.append(f"| policy seed {p} | " + " | ".join(cells) + " |")
  return lines + ["", "Each cell: fresh mean return of the best ε = 0.5 δ found on the row's policy, scored on the "
                  "column's, and how its return changed against that policy unattacked on the same rollouts "
                  "(–: not run yet)."]


def _transfer_cell(result: dict, found_on: str, scored_on: str) -> tuple[dict, dict] | None:
  """(score, unattacked score on the same rollouts) of ``found_on``'s best δ on ``scored_on``, or None."""
  entry = result["policies"][scored_on]
  if found_on == scored_on:
    if entry["rescore"] is None:
      return None
    scores = rescored_scores(entry)
    return scores[strongest_label(entry, f"de_eps_{result['compare_epsilon']}_s")], scores["none"]
  scores = (entry.get("transfer") or entry.get("attribution") or {}).get("scores", {})
  hit = scores.get(f"transfer_from_p{found_on}")
  return (hit, scores["none"]) if hit is not None else None


def write_report(results: dict[str, dict], out: Path, *, render: bool = True,
                 crosschecks: dict[str, dict[str, dict]] | None = None,
                 other_solves: dict[str, dict[str, list[dict]]] | None = None) -> Path:
  """Draws every figure the existing units allow into ``out`` and writes ``out/report.md``; returns its path.

  ``crosschecks``: robot -> policy seed -> its MuJoCo C cross-check record (:mod:`.crosscheck`), if any;
  ``other_solves``: robot -> policy seed -> its cross-checks in other MuJoCo C solves."""
  crosschecks, other_solves = crosschecks or {}, other_solves or {}
  lines = ["# Reproduction of *Adversarial joint attacks on legged robots*", "",
           "Generated by `python -m mjx_attack.reproduce report` from the JSON beside this file "
           "(`make reproduce` runs the experiments on a GPU first, in resumable pieces).", ""]
  for name, result in results.items():
    minutes = result["units_wall_clock_s"] / 60
    lines += [f"{name}: units ran on {', '.join(result['unit_devices'])} at commit(s) "
              f"{', '.join(result['unit_commits'])}; **{minutes:.1f} min** of unit wall-clock in all "
              "(compilation included). " + " ".join(units_status(result)[:1]), ""]
  missing = [name for name in ("ant", "humanoid") if name not in results]
  if missing:
    lines += [f"**Not run yet: {', '.join(missing)}**.", ""]
  for name, result in results.items():
    lines += [f"## {name}", "", *units_status(result), "", "### Sizes and budgets", "", *_sizes(result), ""]
    lines += _rescored_sections(with_units(result, "rescore"), out)
    attribution_lines, matters = tables.attribution(with_units(result, "attribution"))
    attributed = with_units(result, "attribution")
    best = {f"policy seed {p}": np.asarray(e["attribution"]["scores"]["best"]["delta"])
            for p, e in attributed["policies"].items()}
    if best and name == "ant":
      best["paper, Table I"] = np.asarray(list(table_1_by_actuator(result["actuators"]).values()))
    lines += [f"### F4, Table 1 and joint attribution (ε = {result['compare_epsilon']})", ""]
    lines += ([figures.table1(result["actuators"], best), "", *attribution_lines] if best
              else ["Not run yet (the attribution units).", ""])
    swept = with_units(result, "sweeps")
    lines += ["### F5, Fig. 7: the last DE generation", ""]
    lines += ([f"![]({figures.population(swept, out).name})", ""] if swept["policies"]
              else ["Not run yet (every search seed's sweep of one policy seed).", ""])
    lines += ["### Transfer between policy seeds", "", *_transfer(result), ""]
    if render and attributed["policies"]:
      lines += _render(name, attributed, out)
    lines += ["### Claims", "", "- " + claim_methods(result), "- " + claim_vulnerability(result),
              "- " + claim_joints(result, matters), ""]
    checks = crosschecks.get(name, {})
    lines += ["### The claims cross-checked in MuJoCo C", "",
              *crosscheck_section(result, checks, other_solves.get(name, {})),
              *mujoco_c_claim_lines(result, checks)]
    lines += ["### The paper beside us", "", *beside_section(result, checks, matters)]
  path = out / "report.md"
  provenance.write_atomic(path, "\n".join(lines))
  return path


def _rescored_sections(result: dict, out: Path) -> list[str]:
  """Victims, Figs. 3–6 and the return's decomposition, from the policy seeds with a re-score."""
  if not result["policies"]:
    return ["### Victims, Figs. 3–6", "", "Not run yet (the re-score of a policy seed, after its searches).", ""]
  plots = [figures.comparison(result, out), figures.sweep_curves(result, out), figures.boxplots(result, out)]
  return ["### Victims", "", *_victims(result), "", f"### F1, Figs. 3–4: methods at ε = {result['compare_epsilon']}, "
          "equal env-step budgets", "", f"![]({plots[0].name})", "", *_methods_table(result), "",
          "### F2–F3, Figs. 5–6: DE at ε = 0.1 … 0.5", "", f"![]({plots[1].name})", "", f"![]({plots[2].name})", "",
          *_epsilon_table(result), "", "### Where the return goes", "", *tables.decomposition(result), ""]


def _render(name: str, result: dict, out: Path) -> list[str]:
  from mjx_attack.reproduce.render import locomotion_figure
  from mjx_attack.experiments.units import load_victim

  p, entry = next(iter(result["policies"].items()))
  victim = load_victim(name, int(p), entry["policy"])
  path = out / f"{name}_locomotion.png"
  survived = locomotion_figure(victim.env, victim.loaded.policy,
                               np.asarray(entry["attribution"]["scores"]["best"]["delta"]), path,
                               horizon=result["scale"]["horizon"],
                               title=f"{name} policy seed {p}: normal vs attacked (best δ, ε = 0.5)")
  return ["### F5, Fig. 8: normal vs attacked locomotion", "", f"![]({path.name})", "",
          "Steps survived in the rendered rollout: " + ", ".join(f"{k} {v}" for k, v in survived.items()) + ".", ""]
