"""The paper beside us: each claim's value as the paper states it (:data:`mjx_attack.reproduce.paper.PAPER`)
next to ours, in MJX and in MuJoCo C, and why the two can differ."""

from __future__ import annotations

import numpy as np

from mjx_attack.physics import get_physics
from mjx_attack.reproduce.claims import SAME_STRENGTH
from mjx_attack.reproduce.crosscheck import CROSSCHECK_PHYSICS
from mjx_attack.experiments.figures import LABELS
from mjx_attack.reproduce.paper import NOT_STATED, paper_value, table_1_by_actuator
from mjx_attack.robots import robot
from mjx_attack.stats import change_words, return_change


def _cite(env_name: str, key: str) -> str:
  value = paper_value(env_name, key)
  return f"“{value.quote}” ({value.location}{', approximate' if value.approximate else ''})"


def _group_mean(scores: dict, prefix: str) -> float | None:
  values = [s["mean_return"] for label, s in scores.items() if label.startswith(prefix)]
  return float(np.mean(values)) if values else None


def _change(scores: dict, prefix: str) -> str:
  attacked = _group_mean(scores, prefix)
  return "–" if attacked is None else change_words(return_change(scores["none"]["mean_return"], attacked))


def _engines(entry: dict, check: dict | None) -> list[tuple[str, dict]]:
  """(engine, scores by label): MJX's re-score, and MuJoCo C's once the cross-check has every δ (a partial one
  would average other search seeds than MJX's)."""
  engines = [("MJX", entry["rescore"]["scores"])]
  return engines + ([("MuJoCo C", check["scores"])] if check is not None and check["complete"] else [])


def _methods_cell(result: dict, entry: dict, check: dict | None) -> tuple[str, bool]:
  """Each engine's mean fresh return per method, and whether every engine agrees with the paper (Ant: DE
  lowest; Humanoid: DE and random search within :data:`~.claims.SAME_STRENGTH` of the unattacked return)."""
  parts, agree = [], True
  for engine, scores in _engines(entry, check):
    means = {m: _group_mean(scores, f"compare_{m}_s") for m in result["methods"]}
    if None in means.values():
      continue
    lowest = min(means, key=means.get)
    if result["env"] == "ant":
      agree &= lowest == "de"
    else:
      agree &= abs(means["de"] - means["random"]) / abs(scores["none"]["mean_return"]) < SAME_STRENGTH
    parts.append(f"{engine}: " + ", ".join(f"{LABELS[m]} {v:.0f}" for m, v in means.items()) +
                 f" (lowest: {LABELS[lowest]})")
  return "; ".join(parts), agree


HALF = 0.5  # a single actuator's fault that costs over half the unattacked return fells the victim


def _verdict(agree: bool) -> str:
  return "same" if agree else "**differs**"


def _epsilon_rows(result: dict, entry: dict, check: dict | None) -> list[str]:
  env = result["env"]
  claim = paper_value(env, "vulnerability")
  rows = ["| ε | paper | MJX: mean fresh return over search seeds | MuJoCo C: the same δ |", "|---|---|---|---|"]
  for eps in result["epsilons"]:
    said = ("significant reduction" if eps >= 0.3 else "no claim") if env == "ant" else "unchanged"
    cells = [_change(scores, f"de_eps_{eps}_s") for _, scores in _engines(entry, check)]
    rows.append(f"| {eps} | {said} ({claim.location}) | {cells[0]} | {cells[1] if len(cells) > 1 else '–'} |")
  return rows


def _table_1_line(result: dict, entry: dict) -> str:
  ours = dict(zip(result["actuators"], entry["attribution"]["scores"]["best"]["delta"]))
  theirs = table_1_by_actuator(result["actuators"])
  same_sign = sum(np.sign(ours[a]) == np.sign(theirs[a]) for a in ours)
  close = sum(abs(ours[a] - theirs[a]) <= 0.1 for a in ours)
  positive = sum(v > 0 for v in ours.values())
  return (f"Table I's δ beside our best δ (table above): the sign agrees on {same_sign} of {len(ours)} entries, "
          f"{close} of {len(ours)} are within 0.1; the paper's has {sum(v > 0 for v in theirs.values())} of 8 "
          f"positive, ours {positive}. The paper names joints hip1 … ankle4; we take them as the MJCF's hip_1 … "
          "ankle_4 (if the paper numbered the actuators in their MJCF order instead, hip_4 and ankle_4 come first, "
          "its leg 1 would be the MJCF's leg 4).")


def _last_generation(result: dict, entry: dict) -> tuple[str, list[str]]:
  members = np.concatenate([np.asarray(run["final_population"])[-1] for run in entry["sweeps"].values()])
  strength = np.abs(members).mean(axis=0)  # [N_a] mean |δ_i| of the last generation at the largest ε
  top = np.argsort(strength)[::-1][:2]
  words = ", ".join(f"{result['actuators'][i]} (mean |δ| {strength[i]:.2f}, mean δ {members[:, i].mean():+.2f})"
                    for i in top) + f" over {len(members)} members"
  return words, [result["actuators"][i] for i in top]


def _falls(result: dict, entry: dict, check: dict | None) -> tuple[str, bool]:
  eps = result["epsilons"][-1]
  parts, more = [], True
  for engine, scores in _engines(entry, check):
    attacked = [s["fall_rate"] for label, s in scores.items() if label.startswith(f"de_eps_{eps}_s")]
    under = f"{np.mean(attacked):.0%}" if attacked else "–"
    more &= bool(attacked) and np.mean(attacked) > scores["none"]["fall_rate"]
    parts.append(f"{engine}: falls {scores['none']['fall_rate']:.0%} unattacked, {under} under DE's ε = {eps} δ "
                 "(mean over search seeds)")
  return "; ".join(parts), more


def _ant_rows(result: dict, entry: dict, check: dict | None, matters: list[str] | None) -> list[str]:
  methods, methods_agree = _methods_cell(result, entry, check)
  falls, falls_agree = _falls(result, entry, check)
  rows = [f"| F1, methods (Fig. 3) | {_cite('ant', 'methods')} | {methods} | {_verdict(methods_agree)} |",
          f"| falls (Fig. 8) | {_cite('ant', 'falls')} | {falls} | {_verdict(falls_agree)} |"]
  if entry.get("sweeps") and all(run is not None for run in entry["sweeps"].values()):
    words, top = _last_generation(result, entry)
    paper = [f"{name[:-1]}_{name[-1]}" for name in paper_value("ant", "most_attacked").value]  # hip4 -> hip_4
    rows.append(f"| most attacked in the last generation (Fig. 7) | {_cite('ant', 'most_attacked')} | "
                f"largest mean |δ| at ε = {result['epsilons'][-1]}: {words} | {_verdict(set(top) == set(paper))} |")
  if matters is not None:
    legs = sorted({name.split("_")[-1] for name in result["actuators"]})
    spared = [leg for leg in legs if not any(name.endswith(f"_{leg}") for name in matters)]
    paper_leg = paper_value("ant", "spared_leg").value
    rows.append(f"| spared leg (Table I) | leg {paper_leg}: {_cite('ant', 'spared_leg')} | leg(s) none of whose "
                f"joints matter in the attribution: {', '.join(spared) or 'none'} | "
                f"{_verdict(spared == [paper_leg])} |")
  return rows


def _robust_row(result: dict, entry: dict) -> str:
  """The paper's explanation of Humanoid's robustness (a victim that learned not to fall) against the
  attribution: does one actuator alone, off by ε, fell ours?"""
  said = f"| why robust | {_cite(result['env'], 'why_robust')} |"
  if entry.get("attribution") is None:
    return f"{said} not tested yet (the attribution unit) | – |"
  unit = entry["attribution"]
  scores, eps = unit["scores"], unit["epsilon"]
  none = scores["none"]["mean_return"]
  alone = sorted((scores[f"only_{i}{sign}"]["mean_return"], name, sign)
                 for i, name in enumerate(result["actuators"]) for sign in "+-")
  felled = [(r, name, sign) for r, name, sign in alone if r < HALF * none]
  named = ", ".join(f"{name} at {'+' if sign == '+' else '−'}ε: {r:.0f}" for r, name, sign in felled)
  ours = (f"MJX, one actuator alone off by ε = {eps}: {len(felled)} of {2 * len(result['actuators'])} single "
          f"faults cost over half the unattacked return {none:.0f}" + (f" ({named})" if felled else ""))
  return f"{said} {ours} | {_verdict(not felled)} |"


def beside_section(result: dict, checks: dict[str, dict], matters: dict[str, list[str]]) -> list[str]:
  """The report's 'paper beside us' section of one robot, from its first policy seed with a re-score
  (``checks``: policy seed -> cross-check record; ``matters``: the attribution's joints that matter)."""
  env = result["env"]
  lines = [f"The paper gives no number for {NOT_STATED}: its claims about returns are words about a figure, "
           "quoted here (the sizes table's paper T = 1000 is Gym's episode length, not the paper's). Ours: the MJX "
           "re-score (fresh rollouts) and, where it has run, the MuJoCo C cross-check of the same δ.", ""]
  rescored = {p: e for p, e in result["policies"].items() if e.get("rescore") is not None}
  if not rescored:
    lines += [f"- F1, methods (Fig. {3 if env == 'ant' else 4}): {_cite(env, 'methods')}; ours: no re-score yet.",
              f"- {'F2' if env == 'ant' else 'F3'} (Fig. {5 if env == 'ant' else 6}): {_cite(env, 'vulnerability')}; "
              "ours: no re-score yet.", ""]
    return lines + _why(result)
  p, entry = next(iter(rescored.items()))
  check = checks.get(p)
  lines += [f"Policy seed {p}.", "", "| claim | paper | ours | ours vs the paper |", "|---|---|---|---|"]
  if env == "ant":
    lines += _ant_rows(result, entry, check, matters.get(p))
  else:
    methods, methods_agree = _methods_cell(result, entry, check)
    lines += [f"| F1, methods (Fig. 4) | {_cite(env, 'methods')} | {methods} | {_verdict(methods_agree)} |",
              _robust_row(result, entry)]
  lines += ["", f"{'F2' if env == 'ant' else 'F3'}: {_cite(env, 'vulnerability')}", "",
            *_epsilon_rows(result, entry, check), ""]
  if env == "ant" and entry.get("attribution") is not None:
    lines += [_table_1_line(result, entry), ""]
  return lines + _why(result)


def _why(result: dict) -> list[str]:
  env, scale, paper = result["env"], result["scale"], result["paper"]
  share = scale["compare_env_steps"] / paper["estimated_env_steps_per_search"]
  facts = robot(env).paper
  names = sorted({e["physics"] for e in result["policies"].values() if e.get("physics")})
  solve = ", ".join(f"{n} ({get_physics(n).description})" for n in names) + ", " if names else ""
  solve += "the victims' training solve"
  return ["Why ours can differ from the paper's:", "",
          f"- **The robots.** The paper's {facts.gym_env} is Gym's (MuJoCo 1.5 through mujoco-py); ours is Brax's "
          f"MJX variant of the same MJCF with the paper's reward, the same frame skip and timestep, but "
          f"{facts.ours_beside_gym}.",
          "- **The victims.** Ours are Brax PPO policies trained here in MJX, the checkpoint chosen "
          "by how often it reaches T; the paper's are PPO policies of unstated recipe and return. A different "
          "gait has different weak joints, so δ and the spared leg need not match.",
          f"- **The physics.** Our searches and re-scores run MJX in {solve}; the cross-check runs MuJoCo C "
          f"{get_physics(CROSSCHECK_PHYSICS).description}; the paper's ran Gym's MuJoCo C with its MJCF options.",
          f"- **The budget.** A search here gets {scale['compare_env_steps']:.3g} env steps, {share:.0%} of the "
          f"paper's {paper['search_minutes']} min per search as estimated in the sizes table: our δ may be less "
          "converged than the paper's.",
          "- **The statistics.** Our verdicts test 1000 fresh paired rollouts per δ (Wilcoxon); the paper reads "
          "box plots of 1000 simulations, with no test stated.", ""]
