"""The reproduction as a resumable plan: every unit of work writes one JSON, and a rerun skips what is done.

For each policy seed p and search seed s: ``sweep-p{p}-s{s}``, and
``compare-{method}-p{p}-s{s}`` for random search, DE and FD; then per policy
seed ``rescore-p{p}`` (δ = 0 and every final δ on fresh rollouts) and, once all
policy seeds are rescored, ``attribution-p{p}`` (its best δ at ε = 0.5 taken
apart, plus the other seeds' best δ for the transfer). A search stopped by the
deadline leaves a checkpoint under ``checkpoints/`` and resumes from it on the
next call. When every unit exists, they are assembled into ``<env>.json``.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mjx_attack import provenance
from mjx_attack.reproduce import units
from mjx_attack.reproduce.scale import COMPARE_EPSILON, COMPARE_METHODS, EPSILONS, PAPER, RobotScale

SCHEMA_VERSION = 2
SCORING_MARGIN_S = 90.0  # a scoring unit (no checkpoint inside) starts only this long before the deadline


def _write(path: Path, payload: dict) -> None:
  provenance.write_json(path, {**payload, **provenance.provenance()})


def _read(path: Path) -> dict | None:
  return json.loads(path.read_text()) if path.is_file() else None


def sweep_labels(search_seeds) -> dict[str, tuple[int, int]]:
  """Rescore label -> (search seed, ε index) of every sweep's best δ."""
  return {f"de_eps_{eps}_s{s}": (s, k) for s in search_seeds for k, eps in enumerate(EPSILONS)}


def best_at_compare_epsilon(rescored: dict, search_seeds) -> str:
  """The label of the ε = 0.5 sweep δ with the lowest fresh mean return over the search seeds."""
  labels = [f"de_eps_{COMPARE_EPSILON}_s{s}" for s in search_seeds]
  return min(labels, key=lambda label: rescored["scores"][label]["mean_return"])


def run_robot(env_name: str, scale: RobotScale, out: Path, *, policies: dict[int, str] | None = None,
              deadline: float | None = None, log: Callable[[str], None] = lambda line: None) -> bool:
  """Runs every unit not yet in ``out/<env>/`` until ``deadline`` (time.time()); True when all are done
  and ``out/<env>.json`` is written."""
  folder = out / env_name
  (folder / "checkpoints").mkdir(parents=True, exist_ok=True)
  policies = policies or {}
  victims: dict[int, units.Victim] = {}

  def victim(seed: int) -> units.Victim:
    if seed not in victims:
      victims[seed] = units.load_victim(env_name, seed, policies.get(seed))
    return victims[seed]

  def out_of_time(margin: float = 0.0) -> bool:
    return deadline is not None and time.time() > deadline - margin

  def search_unit(name: str, run: Callable[[Path], dict | None]) -> bool:
    if (folder / f"{name}.json").is_file():
      return True
    if out_of_time():
      return False
    log(f"[{env_name}] {name}: running")
    result = run(folder / "checkpoints" / name)
    if result is None:
      log(f"[{env_name}] {name}: stopped at the deadline, checkpointed")
      return False
    _write(folder / f"{name}.json", result)
    shutil.rmtree(folder / "checkpoints" / name, ignore_errors=True)
    log(f"[{env_name}] {name}: done in {result['wall_s']:.0f} s")
    return True

  def scoring_unit(name: str, run: Callable[[], dict]) -> bool:
    if (folder / f"{name}.json").is_file():
      return True
    if out_of_time(SCORING_MARGIN_S):
      return False
    log(f"[{env_name}] {name}: running")
    result = run()
    _write(folder / f"{name}.json", result)
    log(f"[{env_name}] {name}: done in {result['wall_s']:.0f} s")
    return True

  for p in scale.policy_seeds:
    for s in scale.search_seeds:
      if not search_unit(f"sweep-p{p}-s{s}", lambda ck, p=p, s=s: units.sweep(victim(p), scale, s, ck, deadline)):
        return False
      for method in COMPARE_METHODS:
        if not search_unit(f"compare-{method}-p{p}-s{s}",
                           lambda ck, p=p, s=s, m=method: units.compare(victim(p), scale, s, m, ck, deadline)):
          return False
    if not scoring_unit(f"rescore-p{p}", lambda p=p: units.rescore(victim(p), scale, _final_deltas(folder, p, scale))):
      return False
  best = {p: _best_delta(folder, p, scale) for p in scale.policy_seeds}
  for p in scale.policy_seeds:
    transfer = {f"transfer_from_p{q}": delta for q, delta in best.items() if q != p}
    if not scoring_unit(f"attribution-p{p}", lambda p=p, t=transfer: units.attribution(victim(p), scale, best[p],
                                                                                        extra=t)):
      return False
  _write(out / f"{env_name}.json", assemble(env_name, scale, folder))
  log(f"[{env_name}] assembled {out / f'{env_name}.json'}")
  return True


def _final_deltas(folder: Path, policy_seed: int, scale: RobotScale) -> dict[str, np.ndarray]:
  deltas = {}
  for s in scale.search_seeds:
    sweep = _read(folder / f"sweep-p{policy_seed}-s{s}.json")
    for k, eps in enumerate(EPSILONS):
      deltas[f"de_eps_{eps}_s{s}"] = np.asarray(sweep["best_delta"][k])
    for method in COMPARE_METHODS:
      deltas[f"compare_{method}_s{s}"] = np.asarray(_read(folder / f"compare-{method}-p{policy_seed}-s{s}.json")["best_delta"])
  return deltas


def _best_delta(folder: Path, policy_seed: int, scale: RobotScale) -> np.ndarray:
  rescored = _read(folder / f"rescore-p{policy_seed}.json")
  return np.asarray(rescored["scores"][best_at_compare_epsilon(rescored, scale.search_seeds)]["delta"])


def assemble(env_name: str, scale: RobotScale, folder: Path) -> dict:
  """Every unit of one robot in one dict (the schema :mod:`mjx_attack.reproduce.report` reads)."""
  policies, wall, devices, commits = {}, 0.0, set(), set()
  for p in scale.policy_seeds:
    entry = {"sweeps": {}, "compare": {m: {} for m in COMPARE_METHODS}}
    for s in scale.search_seeds:
      entry["sweeps"][str(s)] = _read(folder / f"sweep-p{p}-s{s}.json")
      for m in COMPARE_METHODS:
        entry["compare"][m][str(s)] = _read(folder / f"compare-{m}-p{p}-s{s}.json")
    entry["rescore"] = _read(folder / f"rescore-p{p}.json")
    entry["attribution"] = _read(folder / f"attribution-p{p}.json")
    for unit in [*entry["sweeps"].values(), *[r for m in entry["compare"].values() for r in m.values()],
                 entry["rescore"], entry["attribution"]]:
      wall += unit["wall_s"]
      devices.add(unit["device"]["kind"])
      commits.add(unit["commit"])
    entry["policy"], entry["physics"] = entry["rescore"]["policy"], entry["rescore"]["physics"]
    policies[str(p)] = entry
  first = _read(folder / f"sweep-p{scale.policy_seeds[0]}-s{scale.search_seeds[0]}.json")
  return {
      "schema_version": SCHEMA_VERSION, "env": env_name, "scale": dataclasses.asdict(scale), "paper": PAPER[env_name],
      "epsilons": list(EPSILONS), "compare_epsilon": COMPARE_EPSILON, "methods": list(COMPARE_METHODS),
      "actuators": _read(folder / f"attribution-p{scale.policy_seeds[0]}.json")["actuators"],
      "policies": policies, "units_wall_clock_s": wall,
      "unit_devices": sorted(devices), "unit_commits": sorted(commits),
      "first_unit_device": first["device"],
  }
