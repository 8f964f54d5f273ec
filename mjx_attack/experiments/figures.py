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
  """Writes ``fig`` to ``path`` atomically (a temp file, then a rename) and closes it; the image grows to hold
  every title and label (a long title is never cut off)."""
  fig.tight_layout()
  temp = path.with_name(f".{path.name}.tmp.png")
  fig.savefig(temp, dpi=dpi, bbox_inches="tight", pad_inches=0.1)
  plt.close(fig)
  temp.replace(path)
  return path


def _policy_seeds(result: dict) -> list[str]:
  return list(result["policies"])


def comparison(result: dict, folder: Path) -> Path:
  """Figs. 3–4: best-so-far in-search mean return against env steps, per policy seed (lines: search seeds)."""
  seeds = _policy_seeds(result)
  fig, axes = plt.subplots(1, len(seeds), figsize=(4.2 * len(seeds), 3.6), squeeze=False)
  for axis, p in zip(axes[0], seeds):
    entry = result["policies"][p]
    for method in result["methods"]:
      for i, run in enumerate(entry["compare"][method].values()):
        history = run["history"]
        axis.step(history["env_steps"], history["best_fitness"], where="post", color=COLORS[method], alpha=0.8,
                  label=LABELS[method] if i == 0 else None)
    axis.axhline(entry["rescore"]["scores"]["none"]["mean_return"], color="gray", ls=":", label="no attack (fresh)")
    axis.set_xlabel("env steps simulated (candidates × M × T)")
    axis.set_title(f"policy seed {p}", fontsize=10)
  axes[0][0].set_ylabel("best in-search mean return")
  axes[0][0].legend(fontsize=7)
  fig.suptitle(f"{result['env']}: methods at ε = {result['compare_epsilon']}, equal env-step budgets "
               f"({result['scale']['compare_env_steps']:.3g} each; one line per search seed)")
  return save(fig, folder / f"{result['env']}_comparison.png")


def sweep_curves(result: dict, folder: Path) -> Path:
  """The ε sweep's best in-search fitness per generation (stop rule visible), per policy seed."""
  seeds = _policy_seeds(result)
  fig, axes = plt.subplots(1, len(seeds), figsize=(4.2 * len(seeds), 3.6), squeeze=False)
  colors = plt.cm.viridis(np.linspace(0, 0.9, len(result["epsilons"])))
  for axis, p in zip(axes[0], seeds):
    for i, run in enumerate(result["policies"][p]["sweeps"].values()):
      best = np.asarray(run["history"]["best_fitness"])  # [G, K]
      for k, eps in enumerate(result["epsilons"]):
        axis.plot(run["history"]["generation"], best[:, k], color=colors[k], alpha=0.8,
                  label=f"ε = {eps}" if i == 0 else None)
    axis.set_xlabel("DE generation")
    axis.set_title(f"policy seed {p}", fontsize=10)
  axes[0][0].set_ylabel("best in-search mean return")
  axes[0][0].legend(fontsize=7)
  fig.suptitle(f"{result['env']}: ε sweep until the best stops improving (one line per search seed)")
  return save(fig, folder / f"{result['env']}_sweep.png")


def boxplots(result: dict, folder: Path) -> Path:
  """Figs. 5–6: fresh returns for ε = 0, 0.1, …, 0.5 (each ε: the strongest search seed's δ), per policy seed."""
  seeds = _policy_seeds(result)
  fig, axes = plt.subplots(1, len(seeds), figsize=(4.2 * len(seeds), 3.8), squeeze=False)
  for axis, p in zip(axes[0], seeds):
    scores = result["policies"][p]["rescore"]["scores"]
    data = [scores["none"]["returns"]]
    for eps in result["epsilons"]:
      labels = [label for label in scores if label.startswith(f"de_eps_{eps}_s")]
      data.append(scores[min(labels, key=lambda label: scores[label]["mean_return"])]["returns"])
    axis.boxplot(data, showfliers=True, flierprops={"markersize": 2}, showmeans=True,
                 meanprops={"marker": "^", "markerfacecolor": "tab:green", "markeredgecolor": "tab:green"})
    axis.set_xticks(range(1, len(data) + 1), ["0.0"] + [f"{eps:.1f}" for eps in result["epsilons"]])
    axis.set_xlabel("attack strength ε")
    axis.set_title(f"policy seed {p} ({len(data[0])} fresh rollouts each)", fontsize=10)
  axes[0][0].set_ylabel("cumulative reward")
  fig.suptitle(f"{result['env']}: DE's best δ per ε")
  return save(fig, folder / f"{result['env']}_epsilon_boxplot.png")


def population(result: dict, folder: Path, policy_seed: str | None = None) -> Path:
  """Fig. 7: the last DE generation (ε = 0.5, every search seed pooled) per actuator, and attack strength."""
  policy_seed = policy_seed or _policy_seeds(result)[0]
  names = result["actuators"]
  eps = result["epsilons"][-1]
  members = np.concatenate([np.asarray(run["final_population"])[-1]
                            for run in result["policies"][policy_seed]["sweeps"].values()])
  columns = 4 if len(names) <= 8 else 6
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
  fig.suptitle(f"{result['env']} policy seed {policy_seed}: last DE generation at ε = {eps} "
               f"({len(members)} individuals, search seeds pooled)")
  return save(fig, folder / f"{result['env']}_population_p{policy_seed}.png")


def attack_strength(members: np.ndarray, epsilon: float) -> np.ndarray:
  """Mean |δ_i| / ε per actuator over a population [NP, D] (1: every individual at the bound).

  Not "which actuator has each individual's largest |δ_i|": at ε = 0.5 most
  entries sit on the bound, and argmax would credit ties to the first actuator.
  """
  return np.mean(np.abs(members), axis=0) / epsilon


def table1(actuators: list[str], deltas: dict[str, np.ndarray]) -> str:
  """Table 1: δ per actuator, one row per label, as markdown."""
  lines = ["| δ | " + " | ".join(actuators) + " |", "|---|" + "---|" * len(actuators)]
  lines += [f"| {label} | " + " | ".join(f"{d:+.3f}" for d in delta) + " |" for label, delta in deltas.items()]
  return "\n".join(lines)
