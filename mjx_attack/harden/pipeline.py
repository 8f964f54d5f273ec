"""A whole hardening run in one folder: defenses → fresh evaluation → ``robustness.json`` → report.

    from mjx_attack.harden import make_plan, run_pipeline
    outcome = run_pipeline(make_plan("cpu", "ant", 0.3), Path("/tmp/harden"))

Folder layout (every stage resumes from what is on disk):

    harden.json            the plan (written by the CLI)
    random_gains/          defense 1: Brax checkpoint, metadata.json (defense), quality.json
    adversarial/           defense 2: rounds.json, policy_XX/ per round, policy/ (the chosen one)
    evaluation/            the fresh attack's units (per policy: sweep, rescore, mujoco)
    robustness.json        the evaluation, with the adversarial rounds
    report.md, robustness_curves.png, training_curves.png
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from mjx_attack import provenance
from mjx_attack.harden.adversarial import FINAL_POLICY, round_summary, run_adversarial
from mjx_attack.harden.defenses import train_randomized_gains
from mjx_attack.harden.pacing import Pacer
from mjx_attack.harden.plan import HardenPlan
from mjx_attack.harden.report import write_report
from mjx_attack.harden.robustness import evaluate_robustness
from mjx_attack.policies import load_policy

RANDOM_GAINS = "random_gains"
ADVERSARIAL = "adversarial"
EVALUATION = "evaluation"
ROBUSTNESS = "robustness.json"
LABELS = {"random": RANDOM_GAINS, "adversarial": ADVERSARIAL}


def run_pipeline(plan: HardenPlan, out: Path, pacer: Pacer | None = None,
                 log: Callable[[str], None] = lambda line: None) -> dict:
  """Runs (or resumes) every stage of ``plan`` in ``out`` that ``pacer`` lets start.

  Returns ``{"status": "paused", "next": what}`` (call again to continue) or
  ``{"status": "complete", "robustness": dict, "report": path}``.
  """
  pacer = pacer or Pacer()
  out.mkdir(parents=True, exist_ok=True)
  policies = {"original": plan.policy}
  action_size = load_policy(plan.policy).action_size

  if "random" in plan.defenses:
    folder = out / RANDOM_GAINS
    if not (folder / "metadata.json").is_file():
      if not pacer.may_start("train"):
        return {"status": "paused", "next": "randomized-gains training"}
      with pacer.unit("train"):
        train_randomized_gains(plan.env, plan.epsilon, folder, plan.random_gains, action_size=action_size,
                               seed=plan.seed, init_from=plan.policy if plan.start == "shipped" else None, log=log)
      log(f"[random gains] saved {folder}")
    policies[RANDOM_GAINS] = str(folder)

  rounds = None
  if "adversarial" in plan.defenses:
    start = plan.policy if plan.start == "shipped" else str(out / RANDOM_GAINS)
    rounds = run_adversarial(plan.env, start, plan.adversarial, out / ADVERSARIAL, pacer=pacer, log=log)
    if rounds["status"] != "complete":
      return {"status": "paused", "next": f"adversarial round {len(rounds['rounds'])}"}
    policies[ADVERSARIAL] = str(out / ADVERSARIAL / FINAL_POLICY)

  robustness = evaluate_robustness(plan.env, policies, plan.robustness, out / EVALUATION, pacer=pacer, log=log)
  if robustness.get("status") == "paused":
    return robustness
  if rounds is not None:
    robustness["adversarial_rounds"] = [round_summary(entry) for entry in rounds["rounds"]]
    robustness["adversarial_chosen_round"] = rounds["chosen_round"]
    robustness["adversarial_stop_reason"] = rounds["stop_reason"]
  robustness["plan"] = plan.to_json()
  provenance.write_json(out / ROBUSTNESS, robustness)
  for label, result in robustness["policies"].items():
    if label != robustness["reference"]:
      _record_quality(Path(result["path"]), result)
  robustness = json.loads((out / ROBUSTNESS).read_text())  # as the report reads it later (NaN -> null)
  report = write_report(robustness, out)
  return {"status": "complete", "robustness": robustness, "report": str(report)}


def _record_quality(folder: Path, result: dict) -> None:
  """Adds the converged-physics score and the fresh attack's verdict to a hardened policy's quality.json."""
  path = folder / "quality.json"
  existing = json.loads(path.read_text()) if path.is_file() else {}
  if not result["mujoco_c_converged"].get("skipped"):
    existing.setdefault("mujoco_c", {})["converged"] = result["mujoco_c_converged"]
  existing["robustness"] = {
      "goal": result["goal"],
      "attacked_mean_return": {eps: s["mean_return"] for eps, s in result["attacked"].items()},
      "unattacked_mean_return": result["unattacked"]["mean_return"],
      "see": "robustness.json of the hardening run",
  }
  provenance.write_json(path, existing)
