"""The paper's figures and Table 1 from one robot's reproduction JSON (CPU, matplotlib)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLORS = {"random": "tab:purple", "de": "tab:green", "fd": "tab:cyan"}  # the paper's line colors
LABELS = {"random": "random search", "de": "differential evolution", "fd": "gradient descent (FD)"}


def save(fig, path: Path, dpi: int = 120) -> Path:
  """Writes ``fig`` to ``path`` atomically (a temp file, then a rename) and closes it."""
  fig.tight_layout()
  temp = path.with_name(f".{path.name}.tmp.png")
  fig.savefig(temp, dpi=dpi)
  plt.close(fig)
  temp.replace(path)
  return path


def comparison(result: dict, folder: Path) -> Path:
  """Figs. 3–4: best-so-far mean return against search wall-clock and against rollouts."""
  fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
  baseline = result["rescored"]["none"]["mean_return"]
  for name, run in result["comparison"].items():
    history = run["history"]
    for axis, x in zip(axes, (history["elapsed_s"], history["rollouts"])):
      axis.step(x, history["best_fitness"], where="post", color=COLORS[name], label=LABELS[name])
  for axis, xlabel in zip(axes, ("search wall-clock (s, compile excluded)", "rollouts simulated")):
    axis.axhline(baseline, color="gray", ls=":", label="no attack (fresh rollouts)")
    axis.set_xlabel(xlabel)
    axis.set_ylabel("best mean cumulative reward")
  axes[1].set_xscale("log")
  axes[0].legend(fontsize=8)
  fig.suptitle(f"{result['env']}: search methods at ε = {result['compare_epsilon']} (equal wall-clock)")
  return save(fig, folder / f"{result['env']}_comparison.png")


def boxplots(result: dict, folder: Path) -> Path:
  """Figs. 5–6: cumulative reward over fresh rollouts for ε = 0, 0.1, …, 0.5 (DE's best δ)."""
  labels = ["none"] + [f"de_eps_{eps}" for eps in result["epsilons"]]
  data = [result["rescored"][label]["returns"] for label in labels]
  fig, axis = plt.subplots(figsize=(6.5, 4))
  axis.boxplot(data, showfliers=True, flierprops={"markersize": 2}, showmeans=True,
              meanprops={"marker": "^", "markerfacecolor": "tab:green", "markeredgecolor": "tab:green"})
  axis.set_xticks(range(1, len(labels) + 1), ["0.0"] + [f"{eps:.1f}" for eps in result["epsilons"]])
  axis.set_xlabel("attack strength ε")
  axis.set_ylabel("cumulative reward")
  count = len(data[0])
  axis.set_title(f"{result['env']}: DE's best δ, {count} fresh rollouts each")
  return save(fig, folder / f"{result['env']}_epsilon_boxplot.png")


def population(result: dict, folder: Path) -> Path:
  """Fig. 7: the last DE generation (ε = 0.5) per actuator, and the most-attacked actuators."""
  names = result["actuators"]
  members = np.asarray(result["sweep"]["final_population_eps_0.5"])
  eps = result["epsilons"][-1]
  columns = 4
  rows = int(np.ceil(len(names) / columns))
  fig = plt.figure(figsize=(12, 2.2 * rows + 3))
  grid = fig.add_gridspec(rows + 1, columns)
  for i, name in enumerate(names):
    axis = fig.add_subplot(grid[i // columns, i % columns])
    axis.hist(members[:, i], bins=np.linspace(-eps, eps, 21), color="tab:green")
    axis.set_title(name, fontsize=9)
    axis.tick_params(labelsize=7)
  strength = attack_strength(members, eps)
  axis = fig.add_subplot(grid[rows, :])
  axis.bar(range(len(names)), strength, color="tab:red")
  axis.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
  axis.set_ylim(0, 1)
  axis.set_ylabel("mean |δ_i| / ε")
  axis.set_title("attack strength per actuator over the last generation", fontsize=10)
  fig.suptitle(f"{result['env']}: last DE generation at ε = {eps} ({len(members)} individuals)")
  return save(fig, folder / f"{result['env']}_population.png")


def attack_strength(members: np.ndarray, epsilon: float) -> np.ndarray:
  """Mean |δ_i| / ε per actuator over a population [NP, D] (1: every individual at the bound).

  Not "which actuator has each individual's largest |δ_i|": at ε = 0.5 most
  entries sit on the bound, and argmax would credit ties to the first actuator.
  """
  return np.mean(np.abs(members), axis=0) / epsilon


def table1(result: dict) -> str:
  """Table 1: the best δ per actuator at ε = 0.5, as markdown."""
  delta = result["rescored"][f"de_eps_{result['epsilons'][-1]}"]["delta"]
  header = "| " + " | ".join(result["actuators"]) + " |"
  rule = "|" + "---|" * len(delta)
  return "\n".join([header, rule, "| " + " | ".join(f"{d:+.3f}" for d in delta) + " |"])
