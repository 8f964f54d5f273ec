"""The reproduction as a resumable plan: every unit of work writes one JSON, and a rerun skips what is done.

Units come in tiers, the ones that decide the paper's claims first:

* ``claims`` (F1–F3), on the first policy seed p: for each search seed s
  ``sweep-p{p}-s{s}`` and ``compare-{method}-p{p}-s{s}`` for random search, DE
  and FD, then ``rescore-p{p}`` (δ = 0 and every final δ on fresh rollouts);
* ``joints`` (F4–F5): ``attribution-p{p}``, its best δ at ε = 0.5 taken apart;
* ``seeds``: the same searches, re-score and attribution for the other policy seeds;
* ``transfer``: ``transfer-p{q}``, every other seed's best δ scored on policy
  seed q's re-score rollouts (once all policy seeds are re-scored).

Units too small to fill an accelerator (FD scores D + 1 candidates a generation, a transfer 3 δ) run
together: :func:`lane_groups` puts every pending compare unit of one method whose generation is below
:data:`LANE_BATCH` rollouts into one lanes search (:func:`~mjx_attack.experiments.units.compare_lanes`),
and the transfer units of a robot into one batch (:func:`~mjx_attack.experiments.units.transfer_lanes`);
each writes each unit's JSON as the unit alone would.

A search stopped by the deadline leaves a checkpoint under ``checkpoints/``
and resumes from it on the next call. After every call the units that exist
are assembled into ``<env>.json`` with the list of those still to run, so a
report can be drawn at any point; ``complete`` says whether none is left.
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
from mjx_attack.experiments import units
from mjx_attack.experiments.sizes import COMPARE_EPSILON, COMPARE_METHODS, EPSILONS, RobotScale
from mjx_attack.experiments.units import best_at_compare_epsilon, sweep_labels  # noqa: F401 (assemble's readers)
from mjx_attack.reproduce.scale import PAPER, unit_env_steps

SCHEMA_VERSION = 2
SCORING_MARGIN_S = 90.0  # a scoring unit (no checkpoint inside) starts only this long before the deadline
LANE_BATCH = 24_000  # rollouts a generation (a paper-sized Ant DE generation) below which units share a batch
TIERS = {
    "claims": "F1–F3: methods at ε = 0.5 and the ε sweep on the first policy seed, every search seed, re-scored",
    "joints": "F4–F5: the first policy seed's best δ taken apart joint by joint (Table 1, Figs. 7–8)",
    "seeds": "the other policy seeds: their searches, re-scores and attributions",
    "transfer": "each policy seed's best δ scored on the others",
}


@dataclasses.dataclass(frozen=True)
class PlannedUnit:
  """One unit of the plan: its JSON is ``<env>/<name>.json``."""

  name: str
  kind: str  # 'sweep', 'compare', 'rescore', 'attribution' or 'transfer'
  tier: str  # a key of TIERS
  policy_seed: int
  search_seed: int | None = None
  method: str | None = None  # compare units only


def planned_units(scale: RobotScale) -> list[PlannedUnit]:
  """Every unit of one robot's reproduction, in the order they run (each after those it reads)."""
  first, *others = scale.policy_seeds
  plan = []

  def searches(p: int, tier: str) -> None:
    for s in scale.search_seeds:
      plan.append(PlannedUnit(f"sweep-p{p}-s{s}", "sweep", tier, p, s))
      plan.extend(PlannedUnit(f"compare-{m}-p{p}-s{s}", "compare", tier, p, s, m) for m in COMPARE_METHODS)
    plan.append(PlannedUnit(f"rescore-p{p}", "rescore", tier, p))

  searches(first, "claims")
  plan.append(PlannedUnit(f"attribution-p{first}", "attribution", "joints", first))
  for p in others:
    searches(p, "seeds")
    plan.append(PlannedUnit(f"attribution-p{p}", "attribution", "seeds", p))
  if others:
    plan.extend(PlannedUnit(f"transfer-p{p}", "transfer", "transfer", p) for p in scale.policy_seeds)
  return plan


@dataclasses.dataclass(frozen=True)
class UnitEstimate:
  unit: PlannedUnit
  env_steps: int
  seconds: float  # GPU seconds: env steps at the rate, plus the per-unit overhead (compile, first call)


def estimate_units(env_name: str, scale: RobotScale, env_steps_per_s: float, overhead_s: float) -> list[UnitEstimate]:
  """Each planned unit's env steps and GPU seconds at a measured rate (env steps per second of the
  victim's physics at the paper's batch) and a per-unit overhead in seconds (a unit jits its own
  evaluator: the measured compile and the first call's excess over a steady one)."""
  if not env_steps_per_s > 0:
    raise ValueError(f"env_steps_per_s must be > 0, got {env_steps_per_s!r}")
  actuators = PAPER[env_name]["actuators"]
  estimates = []
  for unit in planned_units(scale):
    steps = unit_env_steps(scale, unit.kind, actuators)
    estimates.append(UnitEstimate(unit, steps, steps / env_steps_per_s + overhead_s))
  return estimates


def generation_rollouts(unit: PlannedUnit, scale: RobotScale, actuators: int) -> int:
  """Rollouts a unit steps at once: a search's generation (candidates, of every ε lane of a sweep, × M), a
  scoring unit's δ × its fresh rollouts (at most :data:`~mjx_attack.experiments.units.MAX_BATCH` at a time)."""
  if unit.kind == "sweep":
    return len(EPSILONS) * 2 * scale.population * scale.rollouts
  if unit.kind == "compare":
    return (actuators + 1 if unit.method == "fd" else 2 * scale.population) * scale.rollouts
  return min(units.MAX_BATCH, unit_env_steps(scale, unit.kind, actuators) // scale.horizon)


def lane_groups(pending: list[PlannedUnit], scale: RobotScale, actuators: int) -> list[list[PlannedUnit]]:
  """The pending units as the steps that run them, in plan order: one unit a step, except that every compare
  unit of one method whose generation is below :data:`LANE_BATCH` rollouts joins the step of that method's
  first such unit (its lanes), and every such transfer unit the first transfer's. Each step comes after the
  units it reads, since a group only moves later units earlier."""
  steps, groups = [], {}
  for unit in pending:
    small = unit.kind in ("compare", "transfer") and generation_rollouts(unit, scale, actuators) < LANE_BATCH
    group = (unit.kind, unit.method)
    if small and group in groups:
      groups[group].append(unit)
      continue
    step = [unit]
    if small:
      groups[group] = step
    steps.append(step)
  return steps


def _write(path: Path, payload: dict) -> None:
  provenance.write_json(path, {**payload, **provenance.provenance()})


def _read(path: Path) -> dict | None:
  return json.loads(path.read_text()) if path.is_file() else None


def run_robot(env_name: str, scale: RobotScale, out: Path, *, policies: dict[int, str] | None = None,
              deadline: float | None = None, impl: str | None = None,
              log: Callable[[str], None] = lambda line: None, should_stop: Callable[[], bool] | None = None) -> bool:
  """Runs every unit not yet in ``out/<env>/``, in plan order (small compare units as lanes, see
  :func:`lane_groups`), until ``deadline`` (time.time()) or ``should_stop`` (polled between units and after
  every search chunk), the victims stepping in ``impl`` (default: the platform's); writes ``out/<env>.json``
  from the units that exist. True when none is left.

  Raises:
    ValueError: a checkpoint of another search (policy weights, physics, implementation, sizes) is in the way.
  """
  stop = should_stop or (lambda: False)
  folder = out / env_name
  (folder / "checkpoints").mkdir(parents=True, exist_ok=True)
  policies = policies or {}
  victims: dict[int, units.Victim] = {}

  def victim(seed: int) -> units.Victim:
    if seed not in victims:
      victims[seed] = units.load_victim(env_name, seed, policies.get(seed), impl)
    return victims[seed]

  def run(unit: PlannedUnit, checkpoints: Path) -> dict | None:
    p, s = unit.policy_seed, unit.search_seed
    if unit.kind == "sweep":
      return units.sweep(victim(p), scale, s, checkpoints, deadline, should_stop=stop)
    if unit.kind == "compare":
      return units.compare(victim(p), scale, s, unit.method, checkpoints, deadline, should_stop=stop)
    if unit.kind == "rescore":
      return units.rescore(victim(p), scale, _final_deltas(folder, p, scale), should_stop=stop)
    if unit.kind == "attribution":
      return units.attribution(victim(p), scale, _best_delta(folder, p, scale), should_stop=stop)
    return units.transfer(victim(p), scale, transfers(p), should_stop=stop)

  def transfers(p: int) -> dict[str, np.ndarray]:
    return {f"transfer_from_p{q}": _best_delta(folder, q, scale) for q in scale.policy_seeds if q != p}

  def checkpoints(step: list[PlannedUnit]) -> Path:
    if len(step) == 1:
      return folder / "checkpoints" / step[0].name
    if step[0].kind == "transfer":
      return folder / "checkpoints" / ("transfer-lanes-" + "-".join(f"p{u.policy_seed}" for u in step))
    return folder / "checkpoints" / (f"compare-{step[0].method}-lanes-"
                                     + "-".join(f"p{u.policy_seed}s{u.search_seed}" for u in step))

  def run_step(step: list[PlannedUnit]) -> list[dict] | None:
    if len(step) == 1:
      result = run(step[0], checkpoints(step))
      return None if result is None else [result]
    if step[0].kind == "transfer":
      return units.transfer_lanes([(victim(u.policy_seed), transfers(u.policy_seed)) for u in step], scale,
                                  should_stop=stop)
    return units.compare_lanes([(victim(u.policy_seed), u.search_seed) for u in step], scale, step[0].method,
                               checkpoints(step), deadline, should_stop=stop)

  pending = [unit for unit in planned_units(scale) if not (folder / f"{unit.name}.json").is_file()]
  actuators = victim(scale.policy_seeds[0]).env.action_size if pending else 0
  complete = True
  for step in lane_groups(pending, scale, actuators):
    searching = step[0].kind in ("sweep", "compare")
    if stop() or deadline is not None and time.time() > deadline - (0.0 if searching else SCORING_MARGIN_S):
      complete = False
      break
    label = ", ".join(unit.name for unit in step) + (f" (as {len(step)} lanes of one batch)" if len(step) > 1 else "")
    log(f"[{env_name}] {label}: running")
    results = run_step(step)
    if results is None:
      log(f"[{env_name}] {label}: stopped ({'interrupted' if stop() else 'the deadline'}), checkpointed")
      complete = False
      break
    for unit, result in zip(step, results):
      _write(folder / f"{unit.name}.json", result)
    shutil.rmtree(checkpoints(step), ignore_errors=True)
    wall = results[0].get("lanes", {}).get("wall_s", results[0]["wall_s"])
    log(f"[{env_name}] {label}: done in {wall:.0f} s")
  if any((folder / f"{unit.name}.json").is_file() for unit in planned_units(scale)):
    attributed = _read(folder / f"attribution-p{scale.policy_seeds[0]}.json")
    actuators = attributed["actuators"] if attributed else victim(scale.policy_seeds[0]).actuators
    _write(out / f"{env_name}.json", assemble(env_name, scale, folder, actuators))
    log(f"[{env_name}] assembled {out / f'{env_name}.json'}" + ("" if complete else " (units still to run)"))
  return complete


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


def assemble(env_name: str, scale: RobotScale, folder: Path, actuators: list[str]) -> dict:
  """The units of one robot that exist, in one dict (the schema :mod:`mjx_attack.reproduce.report` reads).

  A unit not run yet is None in its place and named in ``units['to_run']``; ``complete`` is True when
  none is left.
  """
  found = {unit.name: _read(folder / f"{unit.name}.json") for unit in planned_units(scale)}
  done = [name for name, result in found.items() if result is not None]
  policies = {}
  for p in scale.policy_seeds:
    entry = {"sweeps": {str(s): found[f"sweep-p{p}-s{s}"] for s in scale.search_seeds},
             "compare": {m: {str(s): found[f"compare-{m}-p{p}-s{s}"] for s in scale.search_seeds}
                         for m in COMPARE_METHODS},
             "rescore": found[f"rescore-p{p}"], "attribution": found[f"attribution-p{p}"],
             "transfer": found.get(f"transfer-p{p}")}
    entry["policy"] = entry["rescore"]["policy"] if entry["rescore"] else None
    entry["physics"] = entry["rescore"]["physics"] if entry["rescore"] else None
    policies[str(p)] = entry
  existing = [found[name] for name in done]
  first = next((result for result in existing if result.get("unit") == "sweep"), existing[0] if existing else None)
  return {
      "schema_version": SCHEMA_VERSION, "env": env_name, "scale": dataclasses.asdict(scale), "paper": PAPER[env_name],
      "epsilons": list(EPSILONS), "compare_epsilon": COMPARE_EPSILON, "methods": list(COMPARE_METHODS),
      "actuators": list(actuators), "policies": policies,
      "complete": len(done) == len(found),
      "units": {"done": done, "to_run": [name for name in found if name not in done],
                "tiers": {unit.name: unit.tier for unit in planned_units(scale)}},
      "units_wall_clock_s": sum(result["wall_s"] for result in existing),
      "unit_devices": sorted({result["device"]["kind"] for result in existing}),
      "unit_commits": sorted({result["commit"] for result in existing}),
      "first_unit_device": first["device"] if first else None,
  }


def _steps(count: float) -> str:
  return f"{count / 1e9:.1f}B" if count >= 1e9 else f"{count / 1e6:.0f}M"


def _search_rows(scales: dict[str, RobotScale], envs: list[str]) -> tuple[str, str]:
  """The budget table's rows of each robot's caps (and stall rule), and of one search's env steps at the caps
  (a sweep lane, a compared method) as a share of the paper's."""
  caps, shares = [], []
  for env in envs:
    robot, paper = scales[env], PAPER[env]["estimated_env_steps_per_search"]
    per_search = (robot.sweep_max_generations * robot.generation_env_steps, robot.compare_env_steps)
    caps += [f"{robot.sweep_max_generations} / {robot.compare_env_steps / robot.generation_env_steps:g}",
             f"stall: gain < {100 * robot.stall_tolerance:g} % over {robot.stall_window} generations"]
    shares += [" / ".join(map(_steps, per_search)), " / ".join(f"{100 * steps / paper:.1f} %" for steps in per_search)]
  return ("| caps: sweep generations / compare generations' steps | " + " | ".join(caps) + " |",
          "| per search at the caps (sweep lane / compare method), of the paper's | " + " | ".join(shares) + " |")


def budget_lines(rates: dict[str, tuple[str, float, float]], scale_name: str = "paper") -> list[str]:
  """The reproduction's budget per unit and per tier beside the paper's, as markdown lines.

  Args:
    rates: env -> (its victims' physics, measured env steps per second, per-unit overhead in seconds).
  """
  from mjx_attack.reproduce.scale import CLAIMS_MINUTES, SCALES, TOTAL_MINUTES

  envs = list(rates)
  scales = SCALES[scale_name]
  estimates = {env: estimate_units(env, scales[env], rate, overhead) for env, (_, rate, overhead) in rates.items()}
  scale = scales[envs[0]]  # both robots' plans have the same structure (their caps may differ)
  first, *others = scale.policy_seeds
  kinds = {
      "sweep": f"sweep ({len(EPSILONS)} ε lanes at the cap), each",
      "compare": "compare (one method at the cap), each",
      "rescore": f"rescore ({1 + (len(EPSILONS) + len(COMPARE_METHODS)) * len(scale.search_seeds)} δ × "
                 f"{scale.rescore_rollouts}), each",
      "attribution": f"attribution (2 + 3·D δ × {scale.attribution_rollouts}), each",
      "transfer": f"transfer ({len(scale.policy_seeds)} δ × {scale.rescore_rollouts}), each",
  }
  tiers = {"claims": f"F1–F3: policy seed {first}, {len(scale.search_seeds)} search seeds",
           "joints": f"F4–F5: policy seed {first}'s attribution",
           "seeds": f"policy seeds {', '.join(map(str, others))}", "transfer": "transfer"}

  def row(label: str, select: Callable[[list[UnitEstimate]], list[UnitEstimate]]) -> str:
    cells = []
    for env in envs:
      chosen = select(estimates[env])
      cells += [_steps(sum(e.env_steps for e in chosen)), f"{sum(e.seconds for e in chosen) / 60:.1f}"]
    return f"| {label} | " + " | ".join(cells) + " |"

  caps, shares = _search_rows(scales, envs)
  lines = ["| unit | " + " | ".join(f"{env} env steps | {env} GPU min" for env in envs) + " |",
           "|---|" + "---|---|" * len(envs), caps]
  lines += [row(label, lambda es, k=kind: [e for e in es if e.unit.kind == k][:1]) for kind, label in kinds.items()]
  lines += [row(label, lambda es, t=tier: [e for e in es if e.unit.tier == t]) for tier, label in tiers.items()]
  lines.append(row("whole reproduction", lambda es: es))
  pairs = len(scale.policy_seeds) * len(scale.search_seeds)
  full = {env: PAPER[env]["searches"] * pairs * PAPER[env]["estimated_env_steps_per_search"] for env in envs}
  lines += [shares,
            "| paper: per search (one ε or method) | " + " | ".join(
                f"{_steps(PAPER[env]['estimated_env_steps_per_search'])} | {PAPER[env]['search_minutes']} min, one core"
                for env in envs) + " |",
            f"| paper's budget, {PAPER[envs[0]]['searches']} searches × {pairs} seed pairs | " + " | ".join(
                f"{_steps(full[env])} | {full[env] / rates[env][1] / 60:.1f}" for env in envs) + " |"]
  claims = sum(e.seconds for env in envs for e in estimates[env] if e.unit.tier == "claims") / 60
  total = sum(e.seconds for env in envs for e in estimates[env]) / 60
  lines += ["", "Rates: " + ", ".join(f"{env} {rate / 1e6:.2f}M env-steps/s ({physics})"
                                      for env, (physics, rate, _) in rates.items())
            + "; overhead a unit: " + ", ".join(f"{env} {overhead:.0f} s" for env, (_, _, overhead) in rates.items())
            + ".", f"F1–F3 of {' and '.join(envs)}: {claims:.1f} GPU-min (target ≤ {CLAIMS_MINUTES:g}); "
            f"all: {total:.1f} GPU-min (target ≤ {TOTAL_MINUTES:g})."]
  return lines
