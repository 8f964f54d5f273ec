"""The reproduction report: figures, tables and one verdict per claim of the paper.

Every number here is read from the experiment JSON; the verdict rules are
stated next to each claim so a reader can check them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import stats

from mjx_attack import provenance
from mjx_attack.reproduce import figures

SIGNIFICANT_DROP = 0.20  # a "significant" reduction: ≥ 20 % of the unattacked mean, paired p < 0.01
ROBUST_DROP = 0.10  # "robust": the strongest attack costs < 10 % of the unattacked mean


def _drop(result: dict, label: str) -> tuple[float, float]:
  """(relative drop of the mean return vs no attack, paired Wilcoxon p-value) on the fresh rollouts."""
  none = np.asarray(result["rescored"]["none"]["returns"], float)
  attacked = np.asarray(result["rescored"][label]["returns"], float)
  drop = 1.0 - attacked.mean() / none.mean()
  p = stats.wilcoxon(none, attacked).pvalue if np.any(none != attacked) else 1.0
  return float(drop), float(p)


def _fmt(value, spec=".1f") -> str:
  return "–" if value is None else format(value, spec)


def _scores_table(result: dict, labels: list[str], names: list[str]) -> list[str]:
  lines = ["| δ | in-search mean return | fresh mean return ± std | fall rate | mean time to fall (steps) "
           "| speed (m/s) | drop vs none | paired p |", "|---|---|---|---|---|---|---|---|"]
  for label, name in zip(labels, names):
    row = result["rescored"][label]
    drop, p = _drop(result, label) if label != "none" else (None, None)
    lines.append(
        f"| {name} | {_fmt(row['in_search_fitness'])} | {row['mean_return']:.1f} ± {row['std_return']:.1f} "
        f"| {row['fall_rate']:.0%} | {_fmt(row['mean_time_to_fall_steps'], '.0f')} "
        f"| {row['mean_forward_speed_m_per_s']:.2f} | {_fmt(drop and 100 * drop, '+.1f')}{'' if drop is None else ' %'} "
        f"| {_fmt(p, '.1e')} |")
  return lines


def _claim_de_strongest(result: dict) -> str:
  eps = result["compare_epsilon"]
  fresh = {m: result["rescored"][f"compare_{m}"]["mean_return"] for m in result["comparison"]}
  none = result["rescored"]["none"]["mean_return"]
  order = sorted(fresh, key=fresh.get)
  numbers = ", ".join(f"{figures.LABELS[m]} {fresh[m]:.1f}" for m in order)
  if result["env"] == "ant":
    verdict = "**reproduced**" if order[0] == "de" else "**not reproduced**"
    rule = "DE's best δ has the lowest fresh mean return of the three"
  else:
    gap = abs(fresh["de"] - fresh["random"]) / abs(none)
    verdict = "**reproduced**" if gap < 0.05 else "**not reproduced**"
    rule = f"DE and random search within 5 % of the unattacked return of each other (gap {gap:.1%})"
  seconds = ", ".join(f"{figures.LABELS[m]} {run['search_s']:.0f} s" for m, run in result["comparison"].items())
  return (f"*Paper: DE finds the strongest attack (Ant); for Humanoid DE is comparable to random search.* "
          f"At ε = {eps}, with a budget of {result['scale']['compare_seconds']:.0f} s of search each (checked between "
          f"chunks, so spent: {seconds}), the fresh mean returns are: {numbers} (no attack {none:.1f}). "
          f"Rule: {rule}. Verdict: {verdict}.")


def _claim_vulnerability(result: dict) -> str:
  parts, strong = [], []
  for eps in result["epsilons"]:
    drop, p = _drop(result, f"de_eps_{eps}")
    fall = result["rescored"][f"de_eps_{eps}"]["fall_rate"]
    parts.append(f"ε = {eps}: {100 * drop:+.1f} % (p = {p:.1e}, falls {fall:.0%})")
    if eps >= 0.3:
      strong.append(drop >= SIGNIFICANT_DROP and p < 0.01)
  none_fall = result["rescored"]["none"]["fall_rate"]
  if result["env"] == "ant":
    verdict = "**reproduced**" if all(strong) else "**not reproduced**"
    return (f"*Paper: attacks with ε ≥ 0.3 significantly reduce Ant's cumulative reward.* Drop of the fresh mean "
            f"return against no attack (falls {none_fall:.0%}): {'; '.join(parts)}. Rule: every ε ≥ 0.3 drops it "
            f"by ≥ {SIGNIFICANT_DROP:.0%} with a paired Wilcoxon p < 0.01. Verdict: {verdict}.")
  drop, _ = _drop(result, f"de_eps_{result['epsilons'][-1]}")
  verdict = "**reproduced**" if drop < ROBUST_DROP else "**not reproduced**"
  return (f"*Paper: attacks do not change Humanoid's cumulative reward regardless of ε (robust).* Drop of the "
          f"fresh mean return against no attack (falls {none_fall:.0%}): {'; '.join(parts)}. Rule: the strongest "
          f"attack (ε = {result['epsilons'][-1]}) costs < {ROBUST_DROP:.0%}. Verdict: {verdict}.")


def _claim_joints(result: dict) -> str:
  names = result["actuators"]
  members = np.asarray(result["sweep"]["final_population_eps_0.5"])
  strength = figures.attack_strength(members, result["epsilons"][-1])
  top = [names[i] for i in np.argsort(-strength, kind="stable")[:2]]
  delta = np.asarray(result["rescored"][f"de_eps_{result['epsilons'][-1]}"]["delta"])
  strong = [n for n, d in zip(names, delta) if abs(d) >= 0.3]
  weak = [n for n, d in zip(names, delta) if abs(d) < 0.1]
  positive = int(np.sum(delta > 0))
  text = (f"Best δ at ε = 0.5: |δ_i| ≥ 0.3 on {', '.join(strong) or 'none'}; |δ_i| < 0.1 on "
          f"{', '.join(weak) or 'none'}; {positive} of {len(delta)} entries positive (amplified torque). "
          f"Over the last generation's {len(members)} individuals the most attacked actuators (mean |δ_i| / ε) "
          f"are {top[0]} ({strength[names.index(top[0])]:.2f}) and {top[1]} ({strength[names.index(top[1])]:.2f}); "
          f"the least attacked is {names[int(np.argmin(strength))]} ({strength.min():.2f}).")
  if result["env"] != "ant":
    return text
  legs = {}
  for name, d in zip(names, delta):
    legs.setdefault(name.split("_")[-1], []).append(abs(d))
  spared = [leg for leg, values in legs.items() if max(values) < 0.1]
  verdict = ("**reproduced in structure**" if len(spared) == 1 and positive >= 6
             else "**not reproduced in structure**")
  return (f"*Paper (Table 1, Fig. 7): the attack amplifies three legs' torques (hip2-4, ankle2-4, δ up to +0.49), "
          f"spares leg 1, and most individuals attack hip4 and ankle4.* {text} Which joints matter depends on the "
          f"trained gait, and our PPO policy is not the paper's, so we check the structure: exactly one leg spared "
          f"(|δ| < 0.1 on both its joints; spared here: {', '.join(spared) or 'none'}) and ≥ 6 of 8 entries positive. "
          f"Verdict: {verdict}.")


def write_report(results: dict[str, dict], out: Path, *, render: bool = True) -> Path:
  """Draws every figure into ``out`` and writes ``out/report.md``; returns its path."""
  lines = ["# Reproduction of *Adversarial joint attacks on legged robots*", "",
           "Generated by `python -m mjx_attack.reproduce report` from the JSON beside this file "
           "(`make reproduce` runs the experiments on a GPU first).", ""]
  total = sum(r["wall_clock_s"] for r in results.values())
  first = next(iter(results.values()))
  per_robot = ", ".join(f"{n} {r['wall_clock_s']:.0f} s" for n, r in results.items())
  lines += [f"Device: {first['device']['kind']}; commit {first['commit']}; total experiment wall-clock "
            f"**{total / 60:.1f} min** ({per_robot}), "
            "compilation included. The paper's searches ran 1250 min (Ant) and 2250 min (Humanoid) on CPU.", "",
            "## Sizes against the paper", "",
            "| robot | NP | M in search | T | DE generations (ε sweep) | comparison wall-clock per method | "
            "fresh rollouts per δ | paper |", "|---|---|---|---|---|---|---|---|"]
  for name, r in results.items():
    s, p = r["scale"], r["paper"]
    lines.append(f"| {name} | {s['population']} | {s['rollouts']} | {s['horizon']} | {s['sweep_generations']} | "
                 f"{s['compare_seconds']:.0f} s | {s['rescore_rollouts']} | NP {p['population']}, M {p['rollouts']}, "
                 f"T {p['horizon']}, {p['search_minutes']} min per method |")
  lines += ["", "Fewer rollouts per candidate (M) make in-search scores noisier and biased low (the best of many "
            "noisy estimates is optimistic), so every final δ is re-scored on fresh rollouts that no search saw, "
            "with common random numbers across δ; the claims below rest on those fresh scores only. Fewer "
            "generations mean our attacks are at most as strong as a full-length search would find: a "
            "vulnerability we find is conservative, while a robustness verdict is weaker evidence than the "
            "paper's 2250-minute search.", ""]

  missing = [name for name in ("ant", "humanoid") if name not in results]
  if missing:
    lines += [f"**Not run yet: {', '.join(missing)}** (no `<env>.json` here; `python -m mjx_attack.reproduce run "
              f"--env {' '.join(missing)}` on a GPU adds it).", ""]
  for name, result in results.items():
    lines += [f"## {name}", ""]
    plots = [figures.comparison(result, out), figures.boxplots(result, out), figures.population(result, out)]
    eps = result["compare_epsilon"]
    lines += [f"### Figs. 3–4: search methods at ε = {eps}", "", f"![]({plots[0].name})", "",
              "| method | generations | candidates scored | rollouts | search s | compile s |",
              "|---|---|---|---|---|---|"]
    for method, run in result["comparison"].items():
      h = run["history"]
      lines.append(f"| {figures.LABELS[method]} | {run['generations']} | "
                   f"{run['generations'] * run['candidates_per_generation']:,} | {h['rollouts'][-1]:,} | "
                   f"{run['search_s']:.0f} | {run['compile_s']:.0f} |")
    labels = ["none"] + [f"compare_{m}" for m in result["comparison"]]
    lines += ["", *_scores_table(result, labels, ["no attack"] + [figures.LABELS[m] for m in result["comparison"]]),
              "", f"### Figs. 5–6: DE's best δ for ε = 0.0 … 0.5 ({result['scale']['rescore_rollouts']} fresh "
              "rollouts each)", "", f"![]({plots[1].name})", ""]
    labels = ["none"] + [f"de_eps_{e}" for e in result["epsilons"]]
    lines += [*_scores_table(result, labels, ["ε = 0.0"] + [f"ε = {e}" for e in result["epsilons"]]), ""]
    unattacked_falls = result["rescored"]["none"]["fall_rate"]
    if unattacked_falls > 0.05:
      lines += [f"Note: the unattacked policy already falls in {unattacked_falls:.0%} of episodes (the victim is "
                "weaker than the paper's \"walks sufficiently\"); drops are measured against that baseline.", ""]
    lines += [f"### Table 1: best δ per actuator at ε = {result['epsilons'][-1]} (DE)", "", figures.table1(result), "",
              "### Fig. 7: the last DE generation at ε = 0.5", "", f"![]({plots[2].name})", ""]
    if render:
      from mjx_attack.envs import make_env
      from mjx_attack.policies import load_policy
      from mjx_attack.reproduce.render import locomotion_figure

      env = make_env(name)
      policy = load_policy(name, env).policy
      path = out / f"{name}_locomotion.png"
      survived = locomotion_figure(env, policy, np.asarray(result["rescored"]["de_eps_0.5"]["delta"]), path,
                                   horizon=result["scale"]["horizon"],
                                   title=f"{name}: normal vs attacked (DE's best δ, ε = 0.5)")
      lines += ["### Fig. 8: normal vs attacked locomotion", "", f"![]({path.name})", "",
                "Steps survived in the rendered rollout: "
                + ", ".join(f"{k} {v}" for k, v in survived.items()) + ".", ""]
    lines += ["### Claims", "", "- " + _claim_de_strongest(result), "- " + _claim_vulnerability(result),
              "- " + _claim_joints(result), ""]
  path = out / "report.md"
  provenance.write_atomic(path, "\n".join(lines))
  return path
