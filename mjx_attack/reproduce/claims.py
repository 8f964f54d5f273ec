"""The reproduction's claims, each judged by a stated rule on the re-scored fresh returns of the policy seeds
whose units exist: F1 the methods, F2 Ant vulnerable / F3 Humanoid robust, F4 the joints. The same rules
judge the MuJoCo C cross-check's returns (:func:`in_mujoco_c`)."""

from __future__ import annotations

import numpy as np

from mjx_attack.experiments import figures
from mjx_attack.experiments.tables import JOINT_MATTERS, labels_with, rescored_scores
from mjx_attack.stats import change_words, is_clear_drop, paired_wilcoxon, return_change

SIGNIFICANT_DROP = 0.20  # a "significant" reduction: ≥ 20 % of the unattacked mean, paired p < 0.01
ROBUST_DROP = 0.10  # "robust": the strongest attack costs < 10 % of the unattacked mean
SAME_STRENGTH = 0.05  # "comparable": two methods' fresh means within 5 % of the unattacked mean
def _has(entry: dict, need: str) -> bool:
  """Whether a policy seed's units that ``need`` names ('rescore', 'attribution', 'sweeps') all exist."""
  if need == "sweeps":
    return all(run is not None for run in entry["sweeps"].values())
  return entry.get(need) is not None


def with_units(result: dict, *needs: str) -> dict:
  """``result`` restricted to the policy seeds whose ``needs`` exist (figures and verdicts read only these)."""
  return {**result, "policies": {p: e for p, e in result["policies"].items() if all(_has(e, n) for n in needs)}}


def fresh_means(entry: dict, prefix: str) -> list[float]:
  """Fresh mean returns of every search seed's δ whose label starts with ``prefix``."""
  return [rescored_scores(entry)[label]["mean_return"] for label in labels_with(entry, prefix)]


def strongest_label(entry: dict, prefix: str) -> str:
  return min(labels_with(entry, prefix), key=lambda label: rescored_scores(entry)[label]["mean_return"])


def paired_drops(entry: dict, prefix: str) -> list[dict]:
  """The paired Wilcoxon test against δ = 0 of every search seed's δ whose label starts with ``prefix``."""
  none = rescored_scores(entry)["none"]["returns"]
  return [paired_wilcoxon(none, rescored_scores(entry)[label]["returns"]) for label in labels_with(entry, prefix)]


def change_vs_unattacked(entry: dict, prefix: str) -> str:
  """'fell by 14.5 %' or 'rose by …': the mean fresh return over search seeds against δ = 0's."""
  return change_words(return_change(rescored_scores(entry)["none"]["mean_return"], np.mean(fresh_means(entry, prefix))))


def _verdicts(values: dict[str, bool], planned: int | None = None) -> str:
  """The verdict over the policy seeds judged; ``planned`` (if more) says how many are still to come."""
  held = [p for p, ok in values.items() if ok]
  pending = f"; {planned - len(values)} more policy seed(s) still to run" if planned and planned > len(values) else ""
  if len(held) == len(values):
    return f"**reproduced** (on every policy seed judged: {', '.join(values)}{pending})"
  if not held:
    return f"**not reproduced** (on none of the {len(values)} policy seeds judged{pending})"
  return f"**reproduced on {len(held)} of {len(values)} policy seeds** ({', '.join(held)}{pending})"


def _pending(result: dict, claim: str, unit: str) -> str | None:
  """The claim's line when no policy seed has the units it needs yet (None when one has)."""
  if result["policies"]:
    return None
  return f"*{claim}:* no verdict yet: it needs {unit} of at least one policy seed, still to run."


def _planned(result: dict) -> int:
  return len(result["scale"]["policy_seeds"])


def claim_methods(result: dict) -> str:
  result = with_units(result, "rescore")
  if (line := _pending(result, "F1, the methods", "the re-score")) is not None:
    return line
  holds, parts = {}, []
  for p, entry in result["policies"].items():
    fresh = {m: np.mean(fresh_means(entry, f"compare_{m}_s")) for m in result["methods"]}
    none = rescored_scores(entry)["none"]["mean_return"]
    if result["env"] == "ant":
      holds[p] = min(fresh, key=fresh.get) == "de"
    else:
      holds[p] = abs(fresh["de"] - fresh["random"]) / abs(none) < SAME_STRENGTH
    parts.append(f"seed {p}: " + ", ".join(f"{figures.LABELS[m]} {fresh[m]:.1f}" for m in result["methods"]))
  rule = ("DE's best δ has the lowest fresh mean return (mean over search seeds) of the three" if result["env"] == "ant"
          else f"DE and random search within {SAME_STRENGTH:.0%} of the unattacked return of each other")
  paper = ("DE finds the strongest attack" if result["env"] == "ant" else "DE is comparable to random search")
  return (f"*F1, paper: {paper}.* Fresh means: {'; '.join(parts)}. Rule: {rule}. "
          f"Verdict: {_verdicts(holds, _planned(result))}.")


def claim_vulnerability(result: dict) -> str:
  claim = "F2, Ant vulnerable" if result["env"] == "ant" else "F3, Humanoid robust"
  result = with_units(result, "rescore")
  if (line := _pending(result, claim, "the re-score")) is not None:
    return line
  holds, parts = {}, []
  for p, entry in result["policies"].items():
    if result["env"] == "ant":
      checks = [is_clear_drop(test, SIGNIFICANT_DROP, 0.01) for eps in result["epsilons"] if eps >= 0.3
                for test in paired_drops(entry, f"de_eps_{eps}_s")]
      holds[p] = all(checks)
    else:
      strongest = strongest_label(entry, f"de_eps_{result['epsilons'][-1]}_s")
      test = paired_wilcoxon(rescored_scores(entry)["none"]["returns"], rescored_scores(entry)[strongest]["returns"])
      holds[p] = test["relative_drop"] is not None and test["relative_drop"] < ROBUST_DROP  # a rise costs nothing
    drops = [f"ε {eps}: {change_vs_unattacked(entry, f'de_eps_{eps}_s')}" for eps in result["epsilons"]]
    parts.append(f"seed {p} ({', '.join(drops)})")
  if result["env"] == "ant":
    return (f"*F2, paper: attacks with ε ≥ 0.3 significantly reduce Ant's return.* Mean fresh return: "
            f"{'; '.join(parts)}. Rule: under every search seed's δ at every ε ≥ 0.3 the fresh mean fell by "
            f"≥ {SIGNIFICANT_DROP:.0%} with a "
            f"paired Wilcoxon p < 0.01. Verdict: {_verdicts(holds, _planned(result))}.")
  return (f"*F3, paper: Humanoid's return is unchanged at every ε.* Mean fresh return: {'; '.join(parts)}. "
          "Rule: the "
          f"strongest δ at ε = {result['epsilons'][-1]} costs < {ROBUST_DROP:.0%} (of |unattacked mean|). "
          f"Verdict: {_verdicts(holds, _planned(result))}.")


def claim_joints(result: dict, matters: dict[str, list[str]]) -> str:
  result = with_units(result, "attribution")
  if (line := _pending(result, "F4, the joints", "the attribution")) is not None:
    return line
  if result["env"] != "ant":
    return "Joints that matter, per policy seed: " + "; ".join(f"seed {p}: {', '.join(m) or 'none alone'}"
                                                               for p, m in matters.items()) + "."
  holds, parts = {}, []
  for p, entry in result["policies"].items():
    delta = np.asarray(entry["attribution"]["scores"]["best"]["delta"])
    legs = {}
    for name in result["actuators"]:
      legs.setdefault(name.split("_")[-1], []).append(name)
    spared = [leg for leg, joints in legs.items() if not any(j in matters[p] for j in joints)]
    positive = int(np.sum(delta > 0))
    holds[p] = len(spared) == 1 and positive >= 6
    parts.append(f"seed {p}: legs whose joints do not matter {', '.join(spared) or 'none'}, {positive} of "
                 f"{delta.size} entries of the best δ positive")
  return ("*F4, paper (Table 1, Fig. 7): the attack amplifies three legs' torques and spares leg 1.* Judged on the "
          f"attribution, not on one δ: {'; '.join(parts)}. Rule: exactly one leg none of whose joints matters "
          f"(leaving it out recovers < {JOINT_MATTERS:.0%}) and ≥ 6 of 8 entries positive. "
          f"Verdict: {_verdicts(holds, _planned(result))}.")


def in_mujoco_c(result: dict, checks: dict[str, dict]) -> dict:
  """``result`` restricted to the policy seeds whose cross-check is complete, each re-score's scores replaced
  by the MuJoCo C ones (the claims' rules then judge MuJoCo C's returns)."""
  policies = {}
  for p, entry in with_units(result, "rescore")["policies"].items():
    check = checks.get(p)
    if check is not None and check["complete"]:
      policies[p] = {**entry, "rescore": {**entry["rescore"], "scores": check["scores"]}}
  return {**result, "policies": policies}


def mujoco_c_claim_lines(result: dict, checks: dict[str, dict]) -> list[str]:
  checked = in_mujoco_c(result, checks)
  if not checked["policies"]:
    return ["No claim judged in MuJoCo C yet: it needs a complete cross-check of a policy seed.", ""]
  return ["The same rules on the MuJoCo C returns of the same δ (policy seeds "
          f"{', '.join(checked['policies'])}; episodes per δ: "
          f"{', '.join(str(checks[p]['identity']['episodes']) for p in checked['policies'])}):", "",
          "- " + claim_methods(checked), "- " + claim_vulnerability(checked), ""]
