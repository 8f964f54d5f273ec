"""The search race's merge: held-out scores, time to each target, the headline, the report and the plot.

Every recorded best δ of every contestant and δ = 0 are scored in one batch on
the same fresh held-out rollouts with the engine (untimed). A contestant's time
to a target is the first time (since its launch, compile or set-up included) at
which its best δ's held-out return is ≤ the target fraction of the unattacked
return: 50, 40, 35 and 30 % (:data:`TARGET_FRACTIONS`). The headline is the
deepest of them that the best contestant reaches, and that contestant's ratios
to the best evosax strategy at its defaults and to scipy (a lower bound when
scipy never gets there).
"""

from __future__ import annotations

import json
import os
import time
from importlib import metadata
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from mjx_attack.fitness import make_fitness

HELD_OUT_SEED = 1_000_003  # never a search seed
HELD_OUT_CHUNK = 24_000  # rollouts stepped at once when scoring (bounds GPU memory)
BASELINES = ("scipy", "one_core")  # not the engine's evaluator: never the "best contestant" of the headline


def extrapolate_one_core(one_core: dict, engine: dict) -> list[dict]:
  """The engine's best δ per generation at one-core seconds per generation (interpolated linearly in the
  generation between the first and the last generation timed, when both were)."""
  timings = one_core["timings"]
  first = timings["first_generation"]["generation_s"]
  last = timings.get("last_generation")
  curve, elapsed = [], 0.0
  for point in engine["curve"]:
    g = point["generation"]
    span = (last["engine_generation"] - 1) if last else 0
    per_generation = first + (last["generation_s"] - first) * min(g - 1, span) / span if span > 0 else first
    elapsed += per_generation
    curve.append({**point, "seconds": elapsed, "search_seconds": elapsed, "extrapolated": True})
  return curve


def load_parts(folder: Path, order: tuple[str, ...] = ()) -> dict[str, dict]:
  """The contestants' parts, those named in ``order`` first in its order, then the others by name; raises
  ValueError if none, or if their sizes differ."""
  names = sorted((path.stem for path in folder.glob("*.json")),
                 key=lambda n: (order.index(n) if n in order else len(order), n))
  parts = {name: json.loads((folder / f"{name}.json").read_text()) for name in names}
  if not parts:
    raise ValueError(f"no contestant parts in {folder}: run some contestants first (--contestants)")
  configs = {json.dumps({k: v for k, v in p["config"].items() if k not in ("seconds", "workers")}, sort_keys=True)
             for p in parts.values()}
  if len(configs) > 1:
    raise ValueError(f"the parts in {folder} were run at different sizes; rerun them with one configuration")
  if "one_core" in parts:
    if "engine" not in parts:
      raise ValueError("the one_core contestant extrapolates the engine's generations: run the engine contestant too")
    parts["one_core"]["curve"] = extrapolate_one_core(parts["one_core"], parts["engine"])
  return parts


def score_held_out(config, victim, parts: dict[str, dict]) -> dict:
  """δ = 0 and every distinct recorded best δ, scored in one batch on the same fresh held-out rollouts.

  Adds ``held_out_index`` and ``held_out_return`` to every curve point; returns the batch.
  """
  index = {(0.0,) * victim.env.action_size: 0}
  for part in parts.values():
    for point in part["curve"]:
      point["held_out_index"] = index.setdefault(tuple(point["best_delta"]), len(index))
  deltas = jnp.asarray(list(index), jnp.float32)  # [K, D], δ = 0 first
  batch = len(index) * config.held_out
  fitness = make_fitness(victim.env, victim.policy, num_rollouts=config.held_out, horizon=config.horizon,
                         chunk_size=HELD_OUT_CHUNK if batch > HELD_OUT_CHUNK else None)
  start = time.perf_counter()
  evaluation = jax.block_until_ready(jax.jit(fitness)(jax.random.PRNGKey(HELD_OUT_SEED), deltas))
  returns = np.asarray(evaluation.mean_return, np.float64)
  for part in parts.values():
    for point in part["curve"]:
      point["held_out_return"] = float(returns[point["held_out_index"]])
  return {"seed": HELD_OUT_SEED, "rollouts": config.held_out, "horizon": config.horizon,
          "common_random_numbers": True, "candidates": len(index), "seconds": time.perf_counter() - start,
          "unattacked_return": float(returns[0]), "deltas": np.asarray(deltas).tolist(), "returns": returns.tolist(),
          "fall_rate": np.asarray(evaluation.fell, np.float64).mean(axis=1).tolist()}


def time_to_target(curve: list[dict], target_return: float) -> dict | None:
  """The first point whose best δ's held-out return is ≤ ``target_return`` (None if none)."""
  for point in curve:
    if point["held_out_return"] <= target_return:
      return {key: point[key] for key in ("seconds", "search_seconds", "generation", "evaluations", "held_out_return")}
  return None


TARGET_FRACTIONS = (0.5, 0.4, 0.35, 0.3)  # of the unattacked held-out return


def _ratio(value: float | None, reference_value: float | None) -> str:
  return f"{value / reference_value:.3g}×" if value is not None and reference_value else "—"


def report_rows(contestants: dict[str, dict]) -> list[list[str]]:
  engine = (contestants.get("engine") or {}).get("time_to_target")
  rows = []
  for c in contestants.values():
    hit = c["time_to_target"]
    if hit is None:
      last = c["curve"][-1] if c["curve"] else None
      missed = (f"not reached within {last['seconds']:.4g} s (last held-out {last['held_out_return']:.4g})"
                if last else "no generation finished")
      rows.append([c["label"], missed, "—", "—", "—"])
      continue
    ratio = (f"{_ratio(hit['seconds'], engine and engine['seconds'])} / "
             f"{_ratio(hit['search_seconds'], engine and engine['search_seconds'])}")
    rows.append([c["label"], f"{hit['seconds']:.4g}", f"{hit['search_seconds']:.4g}",
                 f"{hit['generation']} ({hit['evaluations']})", ratio])
  return rows


def plot(path: Path, contestants: dict[str, dict], held_out: dict, target_return: float, target: float) -> None:
  """Best-so-far held-out return vs seconds since each contestant started (log x), the target line."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, ax = plt.subplots(figsize=(8, 4.5))
  for name, c in contestants.items():
    if c["curve"]:
      seconds = [p["seconds"] for p in c["curve"]]
      ax.step(seconds, [p["held_out_return"] for p in c["curve"]], where="post", marker=".", label=c["label"],
              linestyle="--" if name == "one_core" else "-")
  ax.axhline(held_out["unattacked_return"], color="grey", linestyle=":", label="unattacked")
  ax.axhline(target_return, color="black", linestyle="--", linewidth=0.8, label=f"{100 * target:.0f} % of unattacked")
  ax.set(xscale="log", xlabel="seconds since the contestant started (compile / set-up included)",
         ylabel=f"held-out return of best δ ({held_out['rollouts']} rollouts)")
  ax.legend(fontsize=7)
  fig.tight_layout()
  temp = path.with_name(f".{path.name}.tmp.png")
  fig.savefig(temp, dpi=120)
  plt.close(fig)
  os.replace(temp, path)




def _reached(part: dict, target_return: float) -> tuple[float | None, float | None]:
  """(seconds to ``target_return`` incl. compile / set-up or None, the part's last point's seconds or None)."""
  hit = time_to_target(part["curve"], target_return)
  last = part["curve"][-1]["seconds"] if part["curve"] else None
  return (hit["seconds"] if hit else None), last


def headline(parts: dict[str, dict], unattacked: float, fractions: tuple[float, ...] = TARGET_FRACTIONS) -> dict:
  """The deepest fraction of ``fractions`` that a contestant on the engine's evaluator reaches (warm parts, named
  ``*_warm``, apart), the one that gets there first, and its ratios: to the best ``evosax_*`` contestant (an evosax
  strategy at its defaults) and to ``scipy``, each a lower bound (``≥``) when that one never gets there."""
  cold = {name: part for name, part in parts.items() if name not in BASELINES and not name.endswith("_warm")}
  for fraction in sorted(fractions):
    times = {name: _reached(part, fraction * unattacked)[0] for name, part in cold.items()}
    times = {name: seconds for name, seconds in times.items() if seconds is not None}
    if not times:
      continue
    best = min(times, key=times.get)
    result = {"fraction": fraction, "best": best, "label": parts[best]["label"], "seconds": times[best]}
    evosax = {n: times.get(n) for n in cold if n.startswith("evosax_")}
    for rival, names in (("evosax_defaults", list(evosax)), ("scipy", ["scipy"] if "scipy" in parts else [])):
      reached = [times.get(n) if n != "scipy" else _reached(parts[n], fraction * unattacked)[0] for n in names]
      if any(r is not None for r in reached):
        rival_s = min(r for r in reached if r is not None)
        result[rival] = {"seconds": rival_s, "ratio": rival_s / times[best], "bound": False}
      elif names:  # none got there: its last point bounds the ratio from below
        rival_s = max(_reached(parts[n], fraction * unattacked)[1] or 0.0 for n in names)
        result[rival] = {"seconds": rival_s, "ratio": rival_s / times[best], "bound": True}
    return result
  return {"fraction": None}


def headline_line(result: dict) -> str:
  if result["fraction"] is None:
    return "Headline: no contestant on the engine's evaluator reached any target within its cap."
  line = (f"Headline: the deepest target reached is ≤ {100 * result['fraction']:.0f} % of the unattacked return; "
          f"{result['label']} first, {result['seconds']:.4g} s from launch (compile included)")
  for rival, label in (("evosax_defaults", "the best evosax strategy at its defaults"), ("scipy", "scipy DE")):
    if rival in result:
      r = result[rival]
      line += (f"; {'≥ ' if r['bound'] else ''}{r['ratio']:.3g}× sooner than {label} "
               f"({'not reached in ' if r['bound'] else ''}{r['seconds']:.4g} s)")
  return line + "."


def target_rows(parts: dict[str, dict], unattacked: float, fractions: tuple[float, ...] = TARGET_FRACTIONS):
  """One row per contestant: seconds to each target (incl. compile / set-up), '> last' where never reached."""
  rows = []
  for part in parts.values():
    cells = []
    for fraction in fractions:
      seconds, last = _reached(part, fraction * unattacked)
      cells.append(f"{seconds:.4g}" if seconds is not None else (f"> {last:.4g}" if last is not None else "—"))
    rows.append([part["label"], *cells])
  return rows


def merge(out: Path, folder: Path, name: str, config, config_json: dict, victim, target: float,
          order: tuple[str, ...] = ()) -> Path:
  """Scores the parts in ``folder`` and writes ``<name>.json/.md/.png`` to ``out``."""
  parts = load_parts(folder, order)
  held_out = score_held_out(config, victim, parts)
  unattacked = held_out["unattacked_return"]
  target_return = target * unattacked
  for part in parts.values():
    part["time_to_target"] = time_to_target(part["curve"], target_return)
    part["time_to_targets"] = {f"{f:g}": time_to_target(part["curve"], f * unattacked) for f in TARGET_FRACTIONS}
  top = headline(parts, unattacked)
  payload = {"benchmark": "search_race", "quick": config.quick, "config": config_json,
             "target_fraction": target, "target_return": target_return, "target_fractions": list(TARGET_FRACTIONS),
             "headline": top, "held_out": held_out,
             "package_versions": {p: _version(p) for p in ("evosax", "scipy")}, "contestants": parts}
  notes = [
      headline_line(top),
      f"{config.robot}, ε = {config.epsilon}, NP = {config.population}, M = {config.rollouts}, T = {config.horizon}, "
      f"cap {config.seconds:g} s of search per contestant; time to target: first time the best δ's return on "
      f"{config.held_out} fresh held-out rollouts (the same for every contestant, scored after the race by the "
      f"engine in one batch) is ≤ the target × the unattacked {unattacked:.4g} on them. Search-only excludes "
      "compile / set-up. A contestant named *_warm ran in a process whose compilation cache an earlier run filled.",
      "Ratios: contestant time / engine time, compile included / search only, within this run.",
      *[f"{p['label']}: {p['variant']}; set-up {p['setup_s']:.3g} s ({p['setup_kind']}); device "
        f"{p['device']['kind']}, host {p['host']}, {p['cpu_count']} cores." for p in parts.values()],
  ]
  if "scipy" in parts:
    notes.append(f"scipy ran its own DE variant (no target re-scoring, its own initialization) with a population of "
                 f"{parts['scipy']['population']} (popsize {parts['scipy']['popsize']} × D), over "
                 f"{parts['scipy']['workers']} workers; its δ are scored by the same held-out evaluator.")
  if "one_core" in parts:
    t = parts["one_core"]["timings"]
    notes.append("One core is extrapolated, not run: (the engine's generations) × (one-core seconds per generation: "
                 f"{t['first_generation']['generation_s']:.4g} s at the first generation"
                 + (f", {t['last_generation']['generation_s']:.4g} s at the engine's last" if "last_generation" in t
                    else "") + f", each timed on {config.one_core_subset} of its {2 * config.population} candidates).")
  notes += [f"{p['label']}: the searcher's own ask + tell costs {1e3 * p['searcher_s_per_generation']:.3g} ms per "
            "generation." for p in parts.values() if p.get("searcher_s_per_generation") is not None]
  header = ["contestant", "time to target incl. compile / set-up (s)", "search only (s)",
            "generations (candidates scored)", "vs engine (incl. / search only)",
            *[f"to ≤ {100 * f:.0f} % (s)" for f in TARGET_FRACTIONS]]
  rows = [row + targets for row, targets in zip(report_rows(parts),
                                                (r[1:] for r in target_rows(parts, unattacked)))]
  path = common.write_results(out, name, payload, rows, header, notes)
  plot(out / f"{name}.png", parts, held_out, target_return, target)
  return path


def _version(package: str) -> str:
  try:
    return metadata.version(package)
  except metadata.PackageNotFoundError:
    return "not installed"
