"""What the GPU queue has done and will cost: measured rates, GPU-time estimates, targets and results.

Read by ``python -m benchmarks.gpu_session --status`` (``make gpu-status``) and by the queue's plans
(each stage's ``estimator`` and ``check``). Rates come from the committed GPU results in
``benchmarks/results`` and, once the queue's measurement stages have run, from their JSON in the
state, so the estimates follow the newest measurement. Nothing here imports JAX until an estimate or
a check needs it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

RESULTS_DIR = Path(__file__).resolve().parent / "results"
RECORD = "done.json"  # the queue's record of its stages, in the state


def read_json(path: Path) -> dict | None:
  """The JSON at ``path``, or None if there is none."""
  return json.loads(path.read_text()) if path.is_file() else None


# --- targets: each result against what it must reach -----------------------------------------------------


def _against(value: float, target: float, at_least: bool, unit: str = "×") -> str:
  met = value >= target if at_least else value <= target
  if met:
    return f"{value:.3g}{unit} (target {'≥' if at_least else '≤'} {target:g}{unit}: met)"
  gap = target / value if at_least and value > 0 else value / target if target > 0 else math.inf
  return f"{value:.3g}{unit} (target {'≥' if at_least else '≤'} {target:g}{unit}: missed by {gap:.2g}×)"


def check_generation(state: Path) -> str | None:
  result = read_json(state / "bench" / "generation.json")
  if result is None:
    return None
  physics = (result.get("physics") or {}).get("name", "?")
  return (f"{physics}: all {result['cpu_count']} cores {_against(result['speedup_vs_cpu_all_cores'], 30, True)}; "
          f"one core {_against(result['speedup_vs_cpu_one_core'], 300, True)}")


def check_engine(state: Path) -> str | None:
  result = read_json(state / "bench" / "engine.json")
  if result is None:
    return None
  return "; ".join(f"{r['env']} overhead {_against(100 * (r['evaluator_over_raw_time'] - 1), 2, False, ' %')}"
                   for r in result["results"])


def check_compaction(state: Path) -> str | None:
  result = read_json(state / "bench" / "compaction.json")
  if result is None:
    return None
  found = result["crossover"]
  if found["living_fraction"] is None:
    return f"no crossover: compacted was never ≥ {found['required_speedup']}× faster"
  return f"crossover at {100 * found['living_fraction']:.1f} % living steps (≥ {found['required_speedup']}× faster)"


def _race_time(race: dict, name: str) -> tuple[float | None, float | None]:
  """(seconds to the target from launch, or None; the last recorded second, a lower bound if not reached)."""
  part = race["contestants"].get(name)
  if part is None:
    return None, None
  hit = part["time_to_target"]
  return (hit["seconds"] if hit else None), (part["curve"][-1]["seconds"] if part["curve"] else None)


def check_race(state: Path) -> str | None:
  race = read_json(state / "race" / "search_race.json")
  if race is None:
    return None
  engine, _ = _race_time(race, "engine")
  if engine is None:
    return "the engine did not reach half the unattacked held-out return"
  line = f"engine cold {_against(engine, 30, False, ' s')}"
  scipy, scipy_last = _race_time(race, "scipy")
  if scipy is not None:
    line += f"; scipy / engine {_against(scipy / engine, 50, True)}"
  elif scipy_last is not None:
    line += (f"; scipy did not reach it in {scipy_last:.0f} s: ≥ "
             + _against(scipy_last / engine, 50, True).split(" (")[0] + " sooner (a lower bound)")
  return line


def check_race_warm(state: Path) -> str | None:
  race = read_json(state / "race-warm" / "search_race.json")
  if race is None:
    return None
  engine, _ = _race_time(race, "engine")
  return "not reached" if engine is None else f"engine warm {_against(engine, 10, False, ' s')}"


def check_reproduction(state: Path, env_name: str) -> str | None:
  result = read_json(state / "reproduction" / f"{env_name}.json")
  if result is None:
    return None
  from mjx_attack.reproduce import report

  verdicts = []
  for claim in (report.claim_methods(result), report.claim_vulnerability(result)):
    label = claim.split(",")[0].strip("*")
    verdict = claim.split("Verdict: ")[-1] if "Verdict: " in claim else "no verdict yet"
    verdicts.append(f"{label}: {verdict.rstrip('.')}")
  return "; ".join(verdicts)


def check_harden(state: Path) -> str | None:
  result = read_json(state / "harden-ant" / "robustness.json")
  if result is None:
    return None
  lines = []
  for label, entry in result["policies"].items():
    if label == result["reference"]:
      continue
    goal = entry["goal"]
    retained, drop = goal["retained_fraction"], goal["return_drop_fraction"]
    kept = "?" if retained is None else _against(100 * retained, 100 * goal["required_retained"], True, " %")
    lost = "?" if drop is None else _against(100 * drop, 100 * goal["allowed_return_drop"], False, " %")
    lines.append(f"{label}: keeps {kept} under a fresh attack at ε = {goal['epsilon']}, nominal drop {lost}")
  return "; ".join(lines)


# --- rates and estimates ---------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Rate:
  """A measured rate of the evaluator at the paper's batch, and what a freshly jitted evaluator costs first.

  Attributes:
    compile_s: XLA's compile of the evaluator.
    first_call_s: how much longer its first call took than a steady one (MuJoCo Warp builds or loads its
      kernels and captures its CUDA graphs there; about nothing under JAX; 0 where not recorded).
  """

  env_steps_per_s: float
  compile_s: float
  impl: str
  source: str  # file, and whether committed or this queue's own
  first_call_s: float = 0.0

  @property
  def overhead_s(self) -> float:
    """Seconds a unit pays before its first steady call: the compile and the first call's excess."""
    return self.compile_s + self.first_call_s


def _physics_name(value) -> str:
  if isinstance(value, dict):
    return value.get("name", "brax")
  return value or "brax"  # results written before the physics was recorded ran Brax's solver options


def _impl(row: dict) -> str:
  physics = row.get("physics")
  return row.get("impl") or (physics.get("impl") if isinstance(physics, dict) else None) or "jax"


def _rates_in(paths: list[Path], origin: str) -> dict[tuple[str, str], Rate]:
  """Best rate per (robot, physics) over the GPU results among ``paths``."""
  found: dict[tuple[str, str], Rate] = {}

  def add(env, physics, steps_per_s, timing, impl, path):
    key = (env, _physics_name(physics))
    if key not in found or steps_per_s > found[key].env_steps_per_s:
      found[key] = Rate(steps_per_s, timing["compile_s"], impl, f"{path.name}, {origin}", _first_call_excess(timing))

  for path in paths:
    result = read_json(path)
    if result is None or result.get("quick") or result.get("device", {}).get("backend") != "gpu":
      continue
    if result.get("benchmark") == "physics_cost":
      for row in result["mjx"]:
        add(row["env"], row["physics"], row["env_steps_per_s"], row, _impl(row), path)
    elif result.get("benchmark") == "generation":
      engine = result["gpu_engine"]
      add(result["env"], result.get("physics"), result["env_steps_per_generation"] / engine["generation_s"],
          engine, _impl(result), path)
    elif result.get("benchmark") == "engine":
      for row in result["results"]:
        add(row["env"], row.get("physics"), row["evaluator_steps_per_s"], row["evaluator"], _impl(row), path)
  return found


def _first_call_excess(timing: dict) -> float:
  """First call less a steady one (``median_s``), from a ``benchmarks.common.time_compiled`` record."""
  if "first_call_s" not in timing or "median_s" not in timing:
    return 0.0
  return max(0.0, timing["first_call_s"] - timing["median_s"])


def measured_rates(state: Path | None) -> dict[tuple[str, str], Rate]:
  """Rates per (robot, physics): this queue's own measurements where it has any, else the committed ones."""
  names = ("physics_cost*.json", "generation.json", "engine.json")
  rates = _rates_in(sorted(p for name in names for p in RESULTS_DIR.glob(name)), "committed")
  if state is not None and (state / "bench").is_dir():
    rates.update(_rates_in(sorted(p for name in names for p in (state / "bench").rglob(name)), "this queue"))
  return rates


def victim_rate(env_name: str, rates: dict[tuple[str, str], Rate]) -> tuple[str, Rate]:
  """The victim's physics (its shipped seed 0's) and the best measured rate in it."""
  from mjx_attack.policies import policy_physics

  physics = policy_physics(f"{env_name}/seed0")
  if (env_name, physics) not in rates:
    raise ValueError(f"no GPU rate measured for {env_name} in {physics!r}: run the plan 'bench' first")
  return physics, rates[(env_name, physics)]


def reproduction_estimates(state: Path | None, env_names=("ant", "humanoid")) -> dict:
  """env -> (physics, rate, [UnitEstimate]) at the paper scale."""
  from mjx_attack.reproduce.plan import estimate_units
  from mjx_attack.reproduce.scale import SCALES

  rates = measured_rates(state)
  out = {}
  for env_name in env_names:
    physics, rate = victim_rate(env_name, rates)
    out[env_name] = (physics, rate, estimate_units(env_name, SCALES["paper"][env_name], rate.env_steps_per_s,
                                                   rate.overhead_s))
  return out


def reproduction_left_s(state: Path | None, env_names: tuple[str, ...], tiers: tuple[str, ...]) -> float:
  """GPU seconds of the units of ``tiers`` not yet in the state, run as the plan runs them (small compare
  units as lanes): from the rates of the units already run (:mod:`benchmarks.unit_rates`), else, for a
  robot with none, from the benchmarks' rates.

  From the units' rates, each robot with units left also pays one first launch (MuJoCo Warp's kernel build,
  :func:`benchmarks.unit_rates.launch_estimate`): this is the estimate of one stage, and a stage is assumed to
  start on a fresh call whose kernel cache is empty. A stage that spans several fresh calls pays a launch
  in each, which is not counted here."""
  from benchmarks.unit_rates import launch_estimate, measured_units, models, pick_key
  from mjx_attack.reproduce.plan import generation_rollouts, lane_groups, planned_units
  from mjx_attack.reproduce.scale import PAPER, SCALES, unit_env_steps

  units = measured_units(_unit_folders(state, env_names))
  fitted = models(units)
  total = 0.0
  for env_name in env_names:
    key = pick_key(fitted, env_name, None)
    if key is None:
      _, _, estimates = reproduction_estimates(state, (env_name,))[env_name]
      done = _done_units(state, env_name)
      total += sum(e.seconds for e in estimates if e.unit.tier in tiers and e.unit.name not in done)
      continue
    scale, actuators = SCALES["paper"][env_name], PAPER[env_name]["actuators"]
    done = _done_units(state, env_name)
    pending = [unit for unit in planned_units(scale) if unit.tier in tiers and unit.name not in done]
    model = fitted[key]
    for step in lane_groups(pending, scale, actuators):
      steps = sum(unit_env_steps(scale, unit.kind, actuators) for unit in step)
      total += model.seconds(steps, sum(generation_rollouts(unit, scale, actuators) for unit in step))
    if pending:
      total += launch_estimate(units, *key)[0]
  return total


def _unit_folders(state: Path | None, env_names) -> list[Path]:
  """Where the units already run are: the state's, else the committed reproduction's."""
  base = state / "reproduction" if state is not None and (state / "reproduction").is_dir() else RESULTS_DIR / "reproduction"
  return [base / env for env in env_names if (base / env).is_dir()]


def _done_units(state: Path | None, env_name: str) -> set[str]:
  folder = state / "reproduction" / env_name if state is not None else None
  return {path.stem for path in folder.glob("*.json")} if folder is not None and folder.is_dir() else set()


def estimate_check_lines(state: Path | None, env_names=("ant", "humanoid")) -> list[str]:
  """How well the unit-rate model predicts the units already run, each from the others, and the first-launch
  seconds (MuJoCo Warp's kernel build) found per robot and device kind."""
  from benchmarks.unit_rates import leave_one_out, measured_units, models

  units = measured_units(_unit_folders(state, env_names))
  checked = leave_one_out(units)
  if not checked:
    return ["Estimates: no measured units yet; the reproduction is estimated at the benchmarks' rates."]
  errors = [check.predicted / check.actual - 1 for check in checked]
  worst = max(zip(errors, checked), key=lambda pair: abs(pair[0]))[1]
  launched = [check for check in checked if check.launch_from]
  found = [f"{env} {device} {model.launch_s:.0f} s" for (env, device), model in models(units).items() if model.launch_s]
  return [f"Estimates from the units' own rates (rate against batch, per robot and device kind): each of "
          f"{len(checked)} units run, predicted from the others, within {100 * max(abs(e) for e in errors):.0f} % "
          f"(median |error| {100 * float(sorted(abs(e) for e in errors)[len(errors) // 2]):.0f} %; worst "
          f"{worst.name}: {worst.predicted:.0f} s predicted, {worst.actual:.0f} s run; {len(launched)} that paid a "
          "first launch predicted with the others' launch).",
          "First launch (Warp kernel build, in a fresh call's first chunk; out of the rates, once a stage and "
          "robot in what is left): " + ("; ".join(found) if found else "none found") + "."]


def estimate_beside_actual(entry: dict) -> str:
  """A stage's recorded estimate beside the GPU time it took after the estimate was made, and the error."""
  before = entry.get("spent_before_estimate_s", 0.0)
  after = entry["gpu_s"] - before
  error = f"{after / entry['estimate_s'] - 1:+.0%}" if entry["status"] == "done" else "not finished"
  if before:
    return (f"estimated {_minutes(entry['estimate_s'])} at a resume, {_minutes(before)} min in; "
            f"{_minutes(after)} min after it, {error}")
  return f"estimated {_minutes(entry['estimate_s'])}, {error}"


def harden_estimate_s(state: Path | None) -> float:
  """GPU seconds of ``make harden``'s plan: its PPO units at its own per-unit guess, its searches and
  re-scores in env steps at the measured rate of its physics, its MuJoCo C scoring at its guess."""
  from mjx_attack.harden.plan import make_plan
  from mjx_attack.reproduce.scale import EPSILONS

  plan = make_plan("paper", "ant", 0.3)
  rate = measured_rates(state).get(("ant", plan.robustness.physics))
  if rate is None:
    raise ValueError(f"no GPU rate measured for ant in {plan.robustness.physics!r}: run the plan 'bench' first")
  guess = plan.unit_estimates_s
  rounds, attack, fresh = plan.adversarial.max_rounds, plan.adversarial.attack, plan.robustness.attack
  policies = 1 + len(plan.defenses)
  steps = rounds * attack.generations * 2 * attack.population * attack.rollouts * attack.horizon
  steps += policies * fresh.generations * len(EPSILONS) * 2 * fresh.population * fresh.rollouts * fresh.horizon
  steps += policies * (1 + 2 * len(EPSILONS)) * fresh.rescore_rollouts * fresh.horizon
  return (1 + rounds) * guess["train"] + steps / rate.env_steps_per_s + policies * guess["mujoco"]


# --- status ----------------------------------------------------------------------------------------------


def _minutes(seconds: float) -> str:
  return f"{seconds / 60:.1f}"


def status_lines(plan: str, stages: list, state: Path | None, budget_s: float = 500, max_attempts: int = 2,
                 source: str | None = None) -> list[str]:
  """What a plan's ``stages`` (:class:`benchmarks.gpu_session.Stage`) have done in ``state``, what is next,
  each stage's GPU minutes, the targets and each result against its target, and the reproduction's budget.
  ``source`` names where the state came from (default: its folder)."""
  from mjx_attack.reproduce.plan import budget_lines

  record = (read_json(state / RECORD) if state is not None else None) or {}
  done = {name for name, entry in record.items() if entry["status"] == "done"}
  rows, left, next_stage = [], 0.0, None
  for number, stage in enumerate(stages, 1):
    entry = record.get(stage.name, {"status": "to run", "failures": 0, "gpu_s": 0.0})
    expected = stage.estimator(state) if stage.estimator is not None else stage.estimate_s
    status = entry["status"]
    if entry["failures"]:
      status += f", failed {entry['failures']}× (logs/{stage.name}-*.log)"
    given_up = entry["failures"] >= max_attempts
    if given_up:
      status = f"left after {entry['failures']} failures (logs/{stage.name}-*.log)"
    elif status != "done":
      left += expected
      if next_stage is None and all(name in done for name in stage.needs):
        next_stage, status = stage.name, f"next ({status})" if status != "to run" else "next"
    spent = f", {_minutes(entry['gpu_s'])} min spent" if entry["gpu_s"] else ""
    if entry["gpu_s"] and entry.get("estimate_s"):
      spent += f" ({estimate_beside_actual(entry)})"
    shown = "" if status == "done" or given_up else _minutes(expected)
    rows.append(f"{number:>3}  {stage.name:<28} {status + spent:<34} {shown:>7}")
    # A stage marked to run again (--redo) has a result of its earlier benchmark: not shown.
    measured = state is not None and entry["status"] != "to run"
    result = stage.check(state) if stage.check is not None and measured else None
    if result is not None:
      rows.append(f"{'':>5}result: {result}")
  rates = reproduction_estimates(state)
  where = source or state or "none (nothing run yet)"
  finished = sum(stage.name in done for stage in stages)
  lines = [f"GPU queue '{plan}': {finished} of {len(stages)} stages done; state: {where}",
           "Rates (best measured, the victims' physics): " + "; ".join(
               f"{env} {physics} {rate.env_steps_per_s / 1e6:.2f}M env-steps/s ({rate.impl}; {rate.source})"
               for env, (physics, rate, _) in rates.items()), "",
           f"{'#':>3}  {'stage':<28} {'status':<34} {'GPU min':>7}", *rows, "",
           f"Left: {_minutes(left)} GPU-min, at least {math.ceil(left / budget_s)} calls of {budget_s:.0f} s of work "
           "each.", *estimate_check_lines(state),
           "", "Targets:"]
  targets = {stage.target: stage.name for stage in reversed(stages) if stage.target}
  lines += [f"  {name}: {target}" for target, name in reversed(targets.items())]
  lines += ["", "Reproduction budget (mjx_attack/reproduce/scale.py):",
            *budget_lines({env: (physics, rate.env_steps_per_s, rate.overhead_s)
                           for env, (physics, rate, _) in rates.items()})]
  return lines
