"""The hardening report: robustness curves, training curves and tables, from ``robustness.json``.

    write_report(json.loads(Path("runs/harden/robustness.json").read_text()), Path("runs/harden"))

writes ``robustness_curves.png`` (mean return on fresh rollouts vs ε, each
policy under its own fresh attack and under the original's best δ; and the
retained fraction with the goal), ``training_curves.png`` (PPO's evaluation
reward per defense; the in-loop attack per adversarial round) and ``report.md``.
"""

from __future__ import annotations

from pathlib import Path

from mjx_attack import provenance

CURVES = "robustness_curves.png"
TRAINING = "training_curves.png"
REPORT = "report.md"


def _fmt(value, spec: str = ".0f", none: str = "–") -> str:
  return none if value is None else format(value, spec)


def _pct(value) -> str:
  return _fmt(None if value is None else 100 * value, ".1f") + (" %" if value is not None else "")


def _drop(fraction, reference: str) -> str:
  if fraction is None:
    return f"not comparable with {reference}'s (not positive)"
  return f"{_pct(abs(fraction))} {'below' if fraction >= 0 else 'above'} {reference}'s"


def _cell(text: str) -> str:
  return str(text).replace("|", "\\|")


def _curve(result: dict, field: str, key: str = "mean_return") -> list:
  return [result["unattacked"][key]] + [result[field][eps][key] for eps in result[field]]


def _save(figure, path: Path) -> None:
  import matplotlib.pyplot as plt

  temp = path.with_name(f".{path.name}.tmp.png")
  figure.savefig(temp, dpi=110, bbox_inches="tight", pad_inches=0.1)  # titles fit
  plt.close(figure)
  temp.replace(path)


def plot_robustness(robustness: dict, path: Path) -> None:
  """Return vs ε before/after hardening (left) and the retained fraction with the goal (right)."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  x = [0.0] + list(robustness["epsilons"])
  goal = robustness["config"]
  figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
  for index, (label, result) in enumerate(robustness["policies"].items()):
    color = f"C{index}"
    nan = lambda values: [float("nan") if v is None else v for v in values]
    left.plot(x, nan(_curve(result, "attacked")), marker="o", color=color, label=f"{label}: fresh DE")
    retained = [1.0] + [result["attacked"][eps]["retained_fraction"] for eps in result["attacked"]]
    right.plot(x, nan(retained), marker="o", color=color, label=f"{label}: fresh DE")
    if label != robustness["reference"]:
      left.plot(x, nan(_curve(result, "transferred_from_reference")), marker="x", linestyle="--", color=color,
                label=f"{label}: {robustness['reference']}'s best δ")
  right.axhline(goal["goal_retained"], color="gray", linestyle=":", label=f"goal {goal['goal_retained']:.0%}")
  right.axvline(goal["goal_epsilon"], color="gray", linestyle=":")
  left.set_ylabel("mean return, fresh rollouts")
  right.set_ylabel("attacked / unattacked return")
  for axis in (left, right):
    axis.set_xlabel("ε (‖δ‖∞)")
    axis.legend(fontsize=7)
  attack = goal["attack"]
  figure.suptitle(f"{robustness['env']}: DE NP {attack['population']}, M {attack['rollouts']}, T {attack['horizon']}, "
                  f"{attack['generations']} generations; {attack['rescore_rollouts']} fresh rollouts", fontsize=9)
  figure.tight_layout()
  _save(figure, path)


def plot_training(robustness: dict, path: Path) -> bool:
  """PPO evaluation reward per hardened policy, and the adversarial rounds; False if there is nothing to draw."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import matplotlib.ticker

  rounds = robustness.get("adversarial_rounds") or []
  curves = {label: r["training_evaluations"] for label, r in robustness["policies"].items()  # rounds: drawn below
            if label != robustness["reference"] and r.get("training_evaluations")
            and not (rounds and r.get("adversarial"))}
  if not curves and not rounds:
    return False
  figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
  for label, evaluations in curves.items():
    left.plot([e["step"] for e in evaluations], [e["eval_episode_reward"] for e in evaluations], marker=".",
              label=label)
  for entry in rounds:
    evaluations = entry.get("train_evaluations") or []
    if evaluations:
      left.plot([e["step"] for e in evaluations], [e["eval_episode_reward"] for e in evaluations], alpha=0.5,
                linestyle="--", label=f"adversarial PPO round {entry['round'] + 1}")
  left.set_xlabel("PPO env steps (of each run)")
  left.set_ylabel("PPO eval reward (under the defense's δ)")
  left.legend(fontsize=7)
  if rounds:
    r = [e["round"] for e in rounds]
    nan = lambda values: [float("nan") if v is None else v for v in values]
    right.plot(r, nan([e["unattacked_return"] for e in rounds]), marker="o", label="unattacked")
    right.plot(r, nan([e["attacked_return"] for e in rounds]), marker="o", label="in-loop DE attack")
    chosen = robustness.get("adversarial_chosen_round")
    if chosen is not None:
      right.axvline(chosen, color="gray", linestyle=":", label=f"chosen: round {chosen}")
    right.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    right.set_xlabel("round (0 = start policy)")
    right.set_ylabel("mean return (in-loop re-score)")
    right.legend(fontsize=7)
  else:
    right.axis("off")
  figure.tight_layout()
  _save(figure, path)
  return True


def render_markdown(robustness: dict, training_figure: bool) -> str:
  """The report's text (tables from ``robustness``)."""
  config, reference = robustness["config"], robustness["reference"]
  goal_eps = f"{config['goal_epsilon']:g}"
  policies = robustness["policies"]
  lines = [f"# Hardening {robustness['env']} against joint-torque attacks", ""]
  for label, result in policies.items():
    if label == reference:
      continue
    g = result["goal"]
    verdict = "**met**" if g["met"] else "**not met**"
    lines.append(f"* **{label}**: goal {verdict} — at ε = {goal_eps} it keeps {_pct(g['retained_fraction'])} of its "
                 f"unattacked return under the fresh attack (needs ≥ {g['required_retained']:.0%}); its unattacked "
                 f"return is {_drop(g['return_drop_fraction'], reference)} (allowed: ≤ "
                 f"{g['allowed_return_drop']:.0%} below).")
  attack = config["attack"]
  if attack["rollouts"] < 100 or attack["horizon"] < 1000:
    lines += ["", f"> **Below the paper's sizes (M = 100, T = 1000): M = {attack['rollouts']}, T = {attack['horizon']}. "
              "A run of the pipeline, not evidence of robustness.**"]
  lines += [
      "",
      f"Protocol: {robustness['protocol']}. Fresh attack: DE with NP {attack['population']}, M {attack['rollouts']}, "
      f"T {attack['horizon']}, {attack['generations']} generations at ε ∈ {{{', '.join(f'{e:g}' for e in robustness['epsilons'])}}}, "
      f"seed {config['seed']}; every number below is a re-score on {attack['rescore_rollouts']} fresh rollouts "
      f"(the same initial states for every δ and policy) unless marked in-loop. "
      f"Device: {robustness['device']['kind']}; commit {robustness['commit']}.",
      "",
      "## Unattacked: the price of robustness",
      "",
      "| policy | defense | return (fresh) | speed m/s | fall rate | return drop | speed drop | MuJoCo C converged: reached T | return |",
      "|---|---|---|---|---|---|---|---|---|",
  ]
  for label, result in policies.items():
    u, price, mj = result["unattacked"], result["price_of_robustness"], result["mujoco_c_converged"]
    defense = (result.get("defense") or {}).get("kind", "none")
    if result.get("adversarial"):
      defense = f"adversarial training (round {result['adversarial']['chosen_round']})"
    if mj.get("skipped"):
      reached = "skipped"
    else:
      low, high = mj.get("fraction_reaching_horizon_wilson95", (None, None))
      interval = f" [{_pct(low)}, {_pct(high)}]" if low is not None else ""
      reached = f"{_pct(mj['fraction_reaching_horizon'])}{interval} of {mj['num_rollouts']} (T {mj['horizon']})"

    lines.append(f"| {label} | {defense} | {_fmt(u['mean_return'])} ± {_fmt(u['std_return'])} | "
                 f"{_fmt(u['mean_forward_speed_m_per_s'], '.2f')} | {_pct(u['fall_rate'])} | "
                 f"{_pct(price['return_drop_fraction'])} | {_pct(price['speed_drop_fraction'])} | {reached} | "
                 f"{'–' if mj.get('skipped') else _fmt(mj['mean_return'])} |")
  header = "| policy | " + " | ".join(f"ε = {e:g}" for e in robustness["epsilons"]) + " |"
  rule = "|---|" + "---|" * len(robustness["epsilons"])
  for title, field in (("Under a fresh DE attack on each policy", "attacked"),
                       (f"Under {reference}'s best δ, transferred", "transferred_from_reference")):
    lines += ["", f"## {title}: mean return (retained fraction)", "", header, rule]
    for label, result in policies.items():
      if field == "transferred_from_reference" and label == reference:
        continue
      cells = [f"{_fmt(s['mean_return'])} ({_pct(s['retained_fraction'])})" for s in result[field].values()]
      lines.append(f"| {label} | " + " | ".join(cells) + " |")
  rounds = robustness.get("adversarial_rounds") or []
  if rounds:
    lines += ["", "## Adversarial rounds (in-loop numbers; the verdict is the fresh attack's)", "",
              "| round | unattacked | attacked | retained | decision |", "|---|---|---|---|---|"]
    for entry in rounds:
      lines.append(f"| {entry['round']} | {_fmt(entry['unattacked_return'])} | {_fmt(entry['attacked_return'])} | "
                   f"{_pct(entry['retained_fraction'])} | {entry['decision']}: {_cell(entry['why'])} |")
  lines += ["", "## Figures", "", f"![robustness curves]({CURVES})", ""]
  if training_figure:
    lines += [f"![training curves]({TRAINING})", ""]
  return "\n".join(lines)


def write_report(robustness: dict, out: Path) -> Path:
  """Draws both figures and writes ``out/report.md``; returns its path."""
  out.mkdir(parents=True, exist_ok=True)
  plot_robustness(robustness, out / CURVES)
  has_training = plot_training(robustness, out / TRAINING)
  path = out / REPORT
  provenance.write_atomic(path, render_markdown(robustness, has_training) + "\n")
  return path
