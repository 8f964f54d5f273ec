"""The GPU queue on the CPU: its commands parse, its estimates add up as documented, a stage killed mid-call
is continued by the next call, the state survives the archive limits, and --status reads any state."""

import argparse
import dataclasses
import importlib
import json
import random
import statistics
import sys
from pathlib import Path

import pytest

from benchmarks import gpu_session, gpu_status

COMMANDS = {command: stage.name for stage in gpu_session.PLANS["queue"] for command in stage.commands}


class _Parsed(Exception):
  pass


@pytest.mark.parametrize("command", list(COMMANDS), ids=[f"{name}-{i}" for i, name in enumerate(COMMANDS.values())])
def test_every_command_of_every_plan_parses(command, tmp_path, monkeypatch, capsys):
  """A flag its module refuses would cost a GPU call: each command's arguments go through that module's own
  argparse (its main stops right after parsing; nothing runs)."""
  assert set(COMMANDS) == {c for stages in gpu_session.PLANS.values() for s in stages for c in s.commands}
  assert command[:2] == (sys.executable, "-m")
  argv = [gpu_session._fill(arg, tmp_path, 120.0) for arg in command[3:]]
  assert not any("{" in arg for arg in argv), argv
  name = command[2]
  package = importlib.util.find_spec(name).submodule_search_locations is not None  # `python -m` runs its __main__
  module = importlib.import_module(f"{name}.__main__" if package else name)
  original = argparse.ArgumentParser.parse_args

  def parse_then_stop(self, args=None, namespace=None):
    raise _Parsed(original(self, args, namespace))

  monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
  with pytest.raises((_Parsed, SystemExit)) as outcome:
    module.main(argv)
  if outcome.type is SystemExit:
    refused = capsys.readouterr().err
    pytest.fail(f"stage {COMMANDS[command]!r}: {name} refuses {' '.join(argv)}:\n{refused}")
  for arg in argv:  # what a stage writes lies in the state, which is carried, or in its scratch folder
    if arg.startswith("/"):
      assert Path(arg).is_relative_to(tmp_path), arg


def test_every_cold_contestant_of_the_deep_race_starts_alike(tmp_path):
  """Warp's kernels are built by the prime before any cold contestant; each compiles in a JAX cache of its own."""
  stages = {s.name: s for s in gpu_session.DEEP_RACE}
  cold = [f"race-deep-{c}" for c in gpu_session.DEEP_RACE_ENGINE]
  assert gpu_session.DEEP_RACE[0].name == "race-deep-prime"
  assert all("race-deep-prime" in stages[name].needs for name in cold)
  caches = {name: dict(stages[name].env)["JAX_COMPILATION_CACHE_DIR"] for name in cold + ["race-deep-prime"]}
  assert len(set(caches.values())) == len(caches)  # none shares another's, nor the carried one
  assert all(dict(stages[name].env)["MJX_ATTACK_CACHE"] == caches[name] for name in caches)
  assert all(gpu_session._fill(c, tmp_path, 1.0).startswith(str(tmp_path / gpu_session.SCRATCH)) for c in caches.values())
  assert all("WARP_CACHE_PATH" not in dict(stages[name].env) for name in caches)  # Warp's stays the carried one


def test_the_queue_runs_every_plan_in_order_and_the_reproduction_claims_first():
  plans = gpu_session.PLANS
  claims = [s for s in plans["reproduce"] if s.name in gpu_session.CLAIMS]
  assert claims and plans["queue"] == (plans["bench"] + plans["race"] + claims + gpu_session.DEEP_RACE
                                       + [s for s in plans["reproduce"] if s not in claims] + plans["harden"])
  assert all(set(gpu_session.CLAIMS) <= set(s.needs) or s.needs == ("race-deep-engine",) or s.name.endswith("merge")
             for s in gpu_session.DEEP_RACE)  # the race to a deep target comes after the claims
  assert [s.name for s in plans["bench"]] == ["physics-cost-ant", "physics-cost-humanoid", "generation", "engine",
                                              "compaction"]
  assert all(s.resumable for s in plans["reproduce"] + plans["harden"])
  assert all(s.estimate_s <= 500 for s in plans["bench"] + plans["race"] + gpu_session.DEEP_RACE)  # a one-shot stage fits one call
  names = [s.name for s in plans["queue"]]
  for stage in plans["queue"]:
    assert all(names.index(need) < names.index(stage.name) for need in stage.needs), stage.name
  from mjx_attack.reproduce.plan import planned_units
  from mjx_attack.reproduce.scale import SCALES

  units = planned_units(SCALES["paper"]["ant"])
  tiers = [u.tier for u in units]
  assert tiers == sorted(tiers, key=["claims", "joints", "seeds", "transfer"].index)
  claims = [u for u in units if u.tier == "claims"]
  assert {u.policy_seed for u in claims} == {0} and {u.search_seed for u in claims if u.search_seed is not None} == {0, 1, 2}
  assert claims[-1].name == "rescore-p0" and [u.name for u in units if u.tier == "joints"] == ["attribution-p0"]
  assert len(units) == 3 * (3 * 4 + 2) + 3


def test_the_reproduction_budget_is_printed_by_the_status_and_fits(capsys):
  """At the committed rates: ``--status`` prints the budget the code computes, F1–F3 of both robots fit ~40
  GPU-minutes and one more generation of any robot's sweep or comparison would not, the whole reproduction
  fits 3 GPU-hours, and every search gets the same budget."""
  from mjx_attack.reproduce import scale
  from mjx_attack.reproduce.plan import budget_lines, estimate_units

  robots = gpu_status.reproduction_estimates(None)
  rates = {env: (physics, rate.env_steps_per_s, rate.overhead_s) for env, (physics, rate, _) in robots.items()}
  assert {physics for physics, _, _ in rates.values()} == {"newton4", "brax"}
  assert gpu_session.main(["--plan", "reproduce", "--status"]) == 0
  printed = capsys.readouterr().out.splitlines()
  for line in budget_lines(rates):
    assert line in printed, line

  def minutes(scales, tiers):
    return sum(e.seconds for env, (_, rate, overhead) in rates.items()
               for e in estimate_units(env, scales[env], rate, overhead) if e.unit.tier in tiers) / 60

  paper = scale.SCALES["paper"]
  assert minutes(paper, ("claims",)) <= 1.01 * scale.CLAIMS_MINUTES
  assert minutes(paper, ("claims", "joints", "seeds", "transfer")) <= scale.TOTAL_MINUTES
  for env, robot in paper.items():
    one_generation = robot.generation_env_steps
    assert robot.compare_env_steps == robot.sweep_max_generations * one_generation  # as the paper: equal budgets
    for longer in (dataclasses.replace(robot, sweep_max_generations=robot.sweep_max_generations + 1),
                   dataclasses.replace(robot, compare_env_steps=robot.compare_env_steps + one_generation)):
      assert minutes({**paper, env: longer}, ("claims",)) > 1.01 * scale.CLAIMS_MINUTES, (env, longer)
  whole = next(line for line in budget_lines(rates) if line.startswith("| whole reproduction |"))
  assert float(whole.split("|")[3]) == pytest.approx(sum(e.seconds for e in robots["ant"][2]) / 60, abs=0.05)
  share = next(line for line in budget_lines(rates) if line.startswith("| per search at the caps"))
  assert share.split("|")[2:6] == [" 120M / 120M ", " 16.0 % / 16.0 % ", " 153M / 153M ", " 12.8 % / 12.8 % "]


def test_what_is_left_is_estimated_from_the_units_run_else_from_the_benchmarks(monkeypatch):
  from benchmarks import unit_rates
  from mjx_attack.reproduce.scale import SCALES

  robots = gpu_status.reproduction_estimates(None)
  with monkeypatch.context() as patch:  # no unit run yet: the benchmarks' rates
    patch.setattr(gpu_status, "_unit_folders", lambda state, envs: [])
    claims_ant = gpu_status.reproduction_left_s(None, ("ant",), ("claims", "joints"))
  assert claims_ant == pytest.approx(sum(e.seconds for e in robots["ant"][2] if e.unit.tier in ("claims", "joints")))
  # From the committed units: the Ant's FD units of the other policy seeds run as one lanes batch.
  model = unit_rates.pick_model(unit_rates.models(unit_rates.measured_units(
      gpu_status._unit_folders(None, ("ant",)))), "ant", None)
  scale = SCALES["paper"]["ant"]
  seeds = gpu_status.reproduction_left_s(None, ("ant",), ("seeds",))
  fd_alone = 6 * model.seconds(scale.compare_env_steps, 9 * scale.rollouts)
  fd_lanes = model.seconds(6 * scale.compare_env_steps, 6 * 9 * scale.rollouts)
  assert fd_lanes < fd_alone / 3
  assert seeds < sum(e.seconds for e in robots["ant"][2] if e.unit.tier == "seeds") + fd_lanes


def test_a_unit_overhead_is_the_measured_compile_and_first_call_excess():
  """The committed Warp rates: each unit pays its evaluator's compile and its first call's excess over a steady
  call, read from the same measurement as the rate."""
  rates = gpu_status.measured_rates(None)
  ant, humanoid = rates[("ant", "newton4")], rates[("humanoid", "brax")]
  generation = json.loads((gpu_status.RESULTS_DIR / "generation.json").read_text())["gpu_engine"]
  assert ant.source == "generation.json, committed" and ant.impl == "warp"
  assert ant.overhead_s == pytest.approx(generation["compile_s"] + generation["first_call_s"] - generation["median_s"])
  row = next(r for r in json.loads((gpu_status.RESULTS_DIR / "physics_cost_humanoid.json").read_text())["mjx"]
             if r["physics"] == "brax" and r["impl"] == "warp")
  assert humanoid.env_steps_per_s == row["env_steps_per_s"]
  assert humanoid.overhead_s == pytest.approx(row["compile_s"] + row["first_call_s"] - row["median_s"])
  assert gpu_status._first_call_excess({"compile_s": 3.0}) == 0.0  # results that did not time a first call
  assert gpu_status._first_call_excess({"first_call_s": 1.0, "median_s": 1.5}) == 0.0


# A resumable stand-in for a search: one step every 0.25 s, each appended to a file in the state; it
# continues from the steps already there, so only a carried state lets it finish.
COUNTER = ("import pathlib, sys, time\n"
           "path = pathlib.Path(sys.argv[1]); path.parent.mkdir(parents=True, exist_ok=True)\n"
           "done = len(path.read_text().split()) if path.exists() else 0\n"
           "for step in range(done, 10):\n"
           "  time.sleep(0.25)\n"
           "  with open(path, 'a') as f: f.write(f'{step} ')\n")


def _call(tmp_path, number, plan, **limits):
  state, out = tmp_path / f"state{number}", tmp_path / f"out{number}"
  argv = ["--plan", plan, "--state", str(state), "--out", str(out), "--budget-s", str(limits.get("budget", 0.5)),
          "--deadline-s", str(limits.get("deadline", 1.5)), "--grace-s", "0.2"]
  if number > 0:
    argv += ["--resume-from", str(tmp_path / f"out{number - 1}")]
  return gpu_session.main(argv), state


def test_a_stage_killed_mid_call_is_continued_by_the_next_call(tmp_path, monkeypatch):
  counter = gpu_session.Stage("count", ((sys.executable, "-c", COUNTER, "{state}/count/steps"),), resumable=True,
                              piece_s=0.1)
  after = gpu_session.Stage("after", ((sys.executable, "-c", "print('after')"),), estimate_s=0.1, needs=("count",))
  monkeypatch.setitem(gpu_session.PLANS, "fake", [counter, after])
  code, state = _call(tmp_path, 0, "fake")
  record = json.loads((state / "done.json").read_text())
  assert code == 0 and record["count"]["status"] == "in progress" and record["count"]["runs"][0]["codes"] == [None]
  first = (state / "count" / "steps").read_text().split()
  assert 0 < len(first) < 10  # killed mid-way
  for number in range(1, 8):
    code, state = _call(tmp_path, number, "fake")
    record = json.loads((state / "done.json").read_text())
    if record["count"]["status"] == "done":
      break
  assert code == 0 and record["count"]["status"] == "done" and record["count"]["failures"] == 0
  assert (state / "count" / "steps").read_text().split() == [str(i) for i in range(10)]  # continued, never restarted
  code, state = _call(tmp_path, number + 1, "fake", budget=5, deadline=5)
  assert json.loads((state / "done.json").read_text())["after"]["status"] == "done"
  assert "after" in (state / "logs" / "after-0.log").read_text()


def test_a_failing_stage_is_tried_again_then_left_while_later_stages_run(tmp_path, monkeypatch):
  fails = gpu_session.Stage("fails", ((sys.executable, "-c", "raise SystemExit(1)"),), estimate_s=0.1)
  works = gpu_session.Stage("works", ((sys.executable, "-c", "pass"),), estimate_s=0.1)
  monkeypatch.setitem(gpu_session.PLANS, "fake", [fails, works])
  for number in range(3):
    code, state = _call(tmp_path, number, "fake", budget=5, deadline=5)
    record = json.loads((state / "done.json").read_text())
    assert record["works"]["status"] == "done"
  assert code == 0 and record["fails"] == {**record["fails"], "status": "failed", "failures": 2}
  assert len(record["fails"]["runs"]) == 2 and len(record["works"]["runs"]) == 1


def test_redo_runs_a_changed_stage_again_and_keeps_its_history(tmp_path, monkeypatch, capsys):
  once = gpu_session.Stage("once", ((sys.executable, "-c", "print('ran')"),), estimate_s=0.1)
  monkeypatch.setitem(gpu_session.PLANS, "fake", [once])
  _call(tmp_path, 0, "fake", budget=5, deadline=5)
  redone = tmp_path / "redone"
  assert gpu_session.main(["--plan", "fake", "--redo", "once", "--resume-from", str(tmp_path / "out0"),
                           "--out", str(redone)]) == 0
  gpu_session.unpack_state(redone, tmp_path / "look")
  entry = json.loads((tmp_path / "look" / "done.json").read_text())["once"]
  assert entry["status"] == "to run" and len(entry["runs"]) == 1 and entry["gpu_s"] > 0
  assert "estimate_s" not in entry  # the run again makes its own estimate
  first_gpu_s = entry["gpu_s"]
  (tmp_path / "out1").mkdir()
  (redone / "state.tgz").rename(tmp_path / "out1" / "state.tgz")
  code, state = _call(tmp_path, 2, "fake", budget=5, deadline=5)
  entry = json.loads((state / "done.json").read_text())["once"]
  assert code == 0 and entry["status"] == "done" and len(entry["runs"]) == 2
  assert entry["estimate_s"] == 0.1 and entry["spent_before_estimate_s"] == first_gpu_s
  with pytest.raises(SystemExit) as refused:  # a name the plan lacks: argparse's one line, exit 2, nothing written
    gpu_session.main(["--plan", "fake", "--redo", "twice", "--resume-from", str(tmp_path / "out0"),
                      "--out", str(tmp_path / "nothing")])
  assert refused.value.code == 2 and "no stage 'twice'" in capsys.readouterr().err
  assert not (tmp_path / "nothing").exists()


def test_the_state_round_trips_under_the_archive_limits(tmp_path):
  rng = random.Random(0)
  state = tmp_path / "state"
  files = {"done.json": "{}", "logs/a-0.log": "step 0", "bench/engine.json": "[]",
           "reproduction/ant/checkpoints/sweep-p0-s0/search.json": "x" * 3000,
           **{f"big/{i}.bin": bytes(rng.randrange(256) for _ in range(20_000)).hex() for i in range(3)}}
  for name, text in {**files, "scratch/jax-cache/entry": "not carried"}.items():
    (state / name).parent.mkdir(parents=True, exist_ok=True)
    (state / name).write_text(text)

  archives, left_out = gpu_session.pack_state(state, tmp_path / "out", max_archives=8, max_archive_bytes=16_000,
                                              max_total_bytes=10**6)
  assert left_out == [] and len(archives) > 1 and all(a.stat().st_size <= 16_000 for a in archives)
  gpu_session.unpack_state(tmp_path / "out", tmp_path / "next")
  unpacked = {str(p.relative_to(tmp_path / "next")): p.read_text() for p in (tmp_path / "next").rglob("*") if p.is_file()}
  assert unpacked == files

  # Too large for the limits: the largest files stay behind (and are named), the record and the rest travel.
  archives, left_out = gpu_session.pack_state(state, tmp_path / "small", max_archives=2, max_archive_bytes=40_000,
                                              max_total_bytes=60_000)
  assert len(archives) <= 2 and sum(a.stat().st_size for a in archives) <= 60_000
  assert left_out and set(left_out) <= {f"big/{i}.bin" for i in range(3)}
  gpu_session.unpack_state(tmp_path / "small", tmp_path / "after")
  kept = {str(p.relative_to(tmp_path / "after")) for p in (tmp_path / "after").rglob("*") if p.is_file()}
  assert kept == (set(files) - set(left_out)) | {"left_out.json"}
  assert json.loads((tmp_path / "after" / "left_out.json").read_text()) == {"left_out": left_out}
  (tmp_path / "empty").mkdir()
  with pytest.raises(FileNotFoundError, match="no state.tgz"):
    gpu_session.unpack_state(tmp_path / "empty", tmp_path / "next")


def test_status_of_an_empty_and_of_a_partly_done_state(tmp_path, capsys):
  empty = gpu_status.status_lines("queue", gpu_session.PLANS["queue"], None)
  text = "\n".join(empty)
  assert f"0 of {len(gpu_session.PLANS['queue'])} stages done" in text and "committed" in text
  rows = [line for line in empty if line[:3].strip().isdigit()]
  assert rows[0].split()[1:3] == ["physics-cost-ant", "next"] and all(" to run " in row for row in rows[1:])
  assert "≥ 30× MuJoCo C on all cores" in text and "≤ 2 %" in text and "< 10 s" in text and "≥ 80 %" in text
  assert "| whole reproduction |" in text and "| paper: per search (one ε or method) | 750M |" in text

  state = tmp_path / "state"
  (state / "bench").mkdir(parents=True)
  record = {name: {"status": "done", "failures": 0, "gpu_s": 120.0, "runs": []}
            for name in ("physics-cost-ant", "physics-cost-humanoid", "generation")}
  record["reproduce-claims-ant"] = {"status": "in progress", "failures": 0, "gpu_s": 400.0, "runs": []}
  (state / "done.json").write_text(json.dumps(record))
  # This queue's own generation measurement: a faster ant newton4 rate than the committed one, and its verdict.
  (state / "bench" / "generation.json").write_text(json.dumps({
      "benchmark": "generation", "quick": False, "env": "ant", "physics": {"name": "newton4"}, "cpu_count": 16,
      "env_steps_per_generation": 24_000_000,
      "gpu_engine": {"generation_s": 6.0, "median_s": 6.0, "compile_s": 10.0, "first_call_s": 7.5},
      "speedup_vs_cpu_all_cores": 20.0, "speedup_vs_cpu_one_core": 330.0, "device": {"backend": "gpu"}}))
  (state / "reproduction" / "ant").mkdir(parents=True)
  (state / "reproduction" / "ant" / "sweep-p0-s0.json").write_text("{}")
  lines = gpu_status.status_lines("queue", gpu_session.PLANS["queue"], state)
  text = "\n".join(lines)
  stages = len(gpu_session.PLANS["queue"])
  assert f"3 of {stages} stages done" in text and "ant newton4 4.00M env-steps/s (jax; generation.json, this queue)" in text
  assert "all 16 cores 20× (target ≥ 30×: missed by 1.5×); one core 330× (target ≥ 300×: met)" in text
  assert next(line for line in lines if " engine " in line).split()[2] == "next"
  claims = next(line for line in lines if "reproduce-claims-ant" in line)
  assert "in progress, 6.7 min spent" in claims
  overhead = 10 + 1.5  # the compile and the first call's excess
  sweep, compare = (5 * 5 * 24e6 + 100e3) / 4e6 + overhead, 5 * 24e6 / 4e6 + overhead  # Ant: 5 generations each
  left = 2 * sweep + 9 * compare + (25e6 / 4e6 + overhead) + (26e6 / 4e6 + overhead)  # one sweep of the claims exists
  assert float(claims.split()[-1]) == pytest.approx(left / 60, abs=0.051)
  # The same from a call's archives, as `make gpu-status RESUME=<archives>` reads them.
  gpu_session.pack_state(state, tmp_path / "archives")
  assert gpu_session.main(["--status", "--resume-from", str(tmp_path / "archives")]) == 0
  printed = capsys.readouterr().out
  assert f"3 of {len(gpu_session.PLANS['queue'])} stages done; state: {tmp_path / 'archives'}" in printed and claims in printed
  # The archive itself (benchmarks/results/gpu_queue/state.tgz) reads the same as its folder.
  assert gpu_session.main(["--status", "--resume-from", str(tmp_path / "archives" / "state.tgz")]) == 0
  assert claims in capsys.readouterr().out


@pytest.mark.parametrize("bad", ["missing", "not-a-tgz"])
def test_a_missing_or_broken_state_is_one_line_and_exit_2(tmp_path, capsys, bad):
  (tmp_path / "not-a-tgz").write_text("hello")
  with pytest.raises(SystemExit) as exit_info:
    gpu_session.main(["--status", "--resume-from", str(tmp_path / bad)])
  assert exit_info.value.code == 2
  error = capsys.readouterr().err.strip().splitlines()[-1]
  assert "error: --resume-from: " in error and str(tmp_path / bad) in error


def test_the_reproduction_stage_resumes_unit_by_unit_and_its_result_says_what_is_left(tmp_path, monkeypatch):
  """What a reproduce stage leaves after a call: the units that exist, assembled with those still to run (tier
  by tier, the claims first); a claim without its units gets no verdict; the next call does only the rest."""
  import types

  import numpy as np

  from mjx_attack.experiments import units
  from mjx_attack.experiments.sizes import COMPARE_METHODS, EPSILONS
  from mjx_attack.reproduce import plan, report
  from mjx_attack.reproduce.scale import SCALES

  scale = SCALES["cpu"]["ant"]
  ran, stop_at = [], {"sweep-p0-s1"}  # the deadline stops this search in the first call

  def search(name, delta):
    ran.append(name)
    if name in stop_at:
      stop_at.discard(name)
      return None
    return {"best_delta": delta, "wall_s": 1.0}

  def scored(name, deltas, **extra):
    ran.append(name)
    scores = {label: {"mean_return": 100.0 - 10 * abs(float(np.max(d))), "delta": d} for label, d in deltas.items()}
    return {"scores": {"none": {"mean_return": 100.0}, **scores}, "policy": "ant/seed0", "physics": "brax",
            "wall_s": 1.0, **extra}

  def sweep(victim, scale, search_seed, checkpoints, deadline, **stop):
    found = search(f"sweep-p{victim.seed}-s{search_seed}", [[eps, -eps] for eps in EPSILONS])
    return found and {**found, "unit": "sweep"}

  monkeypatch.setattr(units, "load_victim", lambda env, seed, policy=None, impl=None: types.SimpleNamespace(
      seed=seed, actuators=["a", "b"], env=types.SimpleNamespace(action_size=2)))
  monkeypatch.setattr(plan, "LANE_BATCH", 0)  # one unit a step: lanes are tested in test_reproduce.py
  monkeypatch.setattr(units, "sweep", sweep)
  monkeypatch.setattr(units, "compare", lambda v, sc, s, m, ck, dl, **stop: search(f"compare-{m}-p{v.seed}-s{s}", [0.5, 0.5]))
  monkeypatch.setattr(units, "rescore", lambda v, sc, deltas, **stop: scored(f"rescore-p{v.seed}", deltas,
                                                                              unit="rescore"))
  monkeypatch.setattr(units, "transfer", lambda v, sc, deltas, **stop: scored(f"transfer-p{v.seed}", deltas,
                                                                                unit="transfer"))
  monkeypatch.setattr(units, "attribution", lambda v, sc, delta, **stop: scored(
      f"attribution-p{v.seed}", {"best": delta}, unit="attribution", actuators=["a", "b"]))

  assert not plan.run_robot("ant", scale, tmp_path)
  names = [u.name for u in plan.planned_units(scale)]
  assert ran == names[:names.index("sweep-p0-s1") + 1]
  partial = json.loads((tmp_path / "ant.json").read_text())
  assert not partial["complete"] and partial["units"]["done"] == names[:names.index("sweep-p0-s1")]
  assert partial["units"]["to_run"][0] == "sweep-p0-s1" and partial["units"]["tiers"]["transfer-p1"] == "transfer"
  assert partial["policies"]["0"]["rescore"] is None and partial["policies"]["0"]["sweeps"]["1"] is None
  assert "no verdict yet" in report.claim_methods(partial) and "no verdict yet" in report.claim_joints(partial, {})
  assert "- claims: sweep-p0-s1, " in "\n".join(report.units_status(partial))

  ran.clear()
  assert plan.run_robot("ant", scale, tmp_path)
  assert ran == names[names.index("sweep-p0-s1"):]  # only what was left, in plan order
  result = json.loads((tmp_path / "ant.json").read_text())
  assert result["complete"] and result["units"]["to_run"] == []
  transfer = result["policies"]["1"]["transfer"]["scores"]
  assert transfer["transfer_from_p0"]["delta"] == result["policies"]["0"]["rescore"]["scores"][
      f"de_eps_{EPSILONS[-1]}_s0"]["delta"] and transfer.keys() == {"none", "transfer_from_p0"}
  assert len(COMPARE_METHODS) * 2 * 2 == sum(name.startswith("compare-") for name in names)


def test_the_compile_cache_travels_with_the_state_and_is_left_out_first(tmp_path):
  rng = random.Random(1)
  state = tmp_path / "state"
  files = {"done.json": "{}", "big/result.bin": bytes(rng.randrange(256) for _ in range(20_000)).hex(),
           f"{gpu_session.COMPILE_CACHE}/jax/entry": bytes(rng.randrange(256) for _ in range(20_000)).hex()}
  for name, text in files.items():
    (state / name).parent.mkdir(parents=True, exist_ok=True)
    (state / name).write_text(text)
  _, left_out = gpu_session.pack_state(state, tmp_path / "roomy")
  assert left_out == []  # carried while it fits
  _, left_out = gpu_session.pack_state(state, tmp_path / "tight", max_total_bytes=30_000)
  assert left_out == [f"{gpu_session.COMPILE_CACHE}/jax/entry"]  # the cache goes before a larger result


def test_a_stage_records_its_estimate_and_its_commands_compile_into_the_carried_cache(tmp_path, monkeypatch):
  show = "import os; print(os.environ['MJX_ATTACK_CACHE'], os.environ['WARP_CACHE_PATH'])"
  stage = gpu_session.Stage("show", ((sys.executable, "-c", show),), estimate_s=0.1)
  monkeypatch.setitem(gpu_session.PLANS, "fake", [stage])
  code, state = _call(tmp_path, 0, "fake", budget=5, deadline=5)
  entry = json.loads((state / "done.json").read_text())["show"]
  assert code == 0 and entry["estimate_s"] == 0.1 and entry["gpu_s"] > 0 and entry["spent_before_estimate_s"] == 0
  printed = (state / "logs" / "show-0.log").read_text().split()
  assert printed[0].endswith(f"{gpu_session.COMPILE_CACHE}/jax") and printed[1].endswith(f"{gpu_session.COMPILE_CACHE}/warp")


def test_an_estimate_made_at_a_resume_is_set_beside_the_time_after_it():
  fresh = {"status": "done", "gpu_s": 330.0, "estimate_s": 300.0}
  assert gpu_status.estimate_beside_actual(fresh) == "estimated 5.0, +10%"
  resumed = {"status": "done", "gpu_s": 1200.0, "estimate_s": 300.0, "spent_before_estimate_s": 900.0}
  assert gpu_status.estimate_beside_actual(resumed) == "estimated 5.0 at a resume, 15.0 min in; 5.0 min after it, +0%"
  running = {"status": "in progress", "gpu_s": 100.0, "estimate_s": 300.0}
  assert gpu_status.estimate_beside_actual(running) == "estimated 5.0, not finished"


def test_unit_rates_follow_the_batch_and_predict_the_units_run(tmp_path):
  from benchmarks import unit_rates

  top, half = 5e6, 12_000.0
  folder = tmp_path / "ant"
  folder.mkdir()
  for name, batch, generations in (("compare-de-p0-s0", 24_000, 5), ("compare-fd-p0-s0", 900, 134),
                                   ("sweep-p0-s0", 120_000, 5), ("compare-de-p0-s1", 24_000, 5)):
    steps = batch * 1000 * generations
    history = {"generation": list(range(1, generations + 1)),
               "env_steps": [batch * 1000 * g for g in range(1, generations + 1)],
               "rollouts": [batch * g for g in range(1, generations + 1)]}
    unit = {"unit": name.split("-")[0], "history": history, "device": {"kind": "GPU X"}, "compile_s": 4.0,
            "search_s": steps / (top * batch / (batch + half))}
    (folder / f"{name}.json").write_text(json.dumps(unit))
  measured = unit_rates.measured_units([folder])
  assert sorted(u.batch for u in measured) == [900, 24_000, 24_000, 120_000]
  model = unit_rates.fit(measured)
  assert model.top == pytest.approx(top, rel=0.02) and model.half == pytest.approx(half, rel=0.05)
  for check in unit_rates.leave_one_out(measured):
    assert check.predicted == pytest.approx(check.actual, rel=0.05) and check.launch_s == 0


def _unit_with_durations(folder: Path, name: str, batch: int, durations: list[float], device: str = "GPU X") -> None:
  """A compare unit of ``batch`` rollouts a generation, T 1000, whose generations took ``durations``."""
  generations = len(durations)
  history = {"generation": list(range(1, generations + 1)),
             "env_steps": [batch * 1000 * g for g in range(1, generations + 1)],
             "rollouts": [batch * g for g in range(1, generations + 1)],
             "elapsed_s": [float(sum(durations[:g])) for g in range(1, generations + 1)]}
  unit = {"unit": "compare", "history": history, "device": {"kind": device}, "compile_s": 6.0,
          "search_s": float(sum(durations))}
  (folder / f"{name}.json").write_text(json.dumps(unit))


def test_a_first_launch_is_out_of_the_rate_and_predicted_once_from_the_others(tmp_path):
  from benchmarks import unit_rates

  folder = tmp_path / "humanoid"
  folder.mkdir()
  steady = [16.4, 16.5, 16.3, 16.45, 16.4]  # s/generation at 24 000 rollouts: 1.46M env-steps/s
  launches = {"compare-de-p0-s1": 80.0, "compare-de-p0-s3": 82.0}  # two units that started a fresh call
  for seed in range(5):
    name = f"compare-de-p0-s{seed}"
    durations = [steady[0] + launches.get(name, 0.0)] + steady[1:]
    _unit_with_durations(folder, name, 24_000, durations)
  measured = {u.name: u for u in unit_rates.measured_units([folder])}
  steady_s = statistics.median(steady[1:])
  for name, unit in measured.items():
    paid = launches.get(name, 0.0)
    assert unit.launches == (1 if paid else 0)
    assert unit.launch_s == pytest.approx(paid + steady[0] - steady_s if paid else 0.0, abs=1e-9)
  rates = [u.env_steps / (u.search_s - u.launch_s) for u in measured.values()]
  assert max(rates) / min(rates) == pytest.approx(1.0, abs=0.005)  # the slow first generations are out of it
  model = unit_rates.fit(list(measured.values()))
  assert model.launch_s == pytest.approx(81.0 + steady[0] - steady_s, abs=1e-9)  # the median of the two
  assert model.seconds(1e6, 24_000) == pytest.approx(6.0 + 1e6 / model.rate(24_000))  # the steady cost only
  for check in unit_rates.leave_one_out(list(measured.values())):
    assert check.predicted == pytest.approx(check.actual, rel=0.03)
    paid = check.name.split("/")[1] in launches
    assert (check.launch_from == "measured") == paid and (check.launch_s > 0) == paid
  # Without the launch the slow units would be predicted some 50 % short.
  slow = measured["compare-de-p0-s1"]
  assert model.seconds(slow.env_steps, slow.batch) < 0.6 * (slow.search_s + slow.compile_s)


def test_launch_excess_reads_chunks_and_separates_nothing_it_cannot_tell():
  from benchmarks.unit_rates import launch_excess

  def elapsed(durations):
    return [float(sum(durations[:g])) for g in range(1, len(durations) + 1)]

  assert launch_excess(elapsed([98.4, 16.4, 16.3])) == (pytest.approx(82.05), 1)
  assert launch_excess(elapsed([16.4, 16.5, 16.3, 16.4])) == (0.0, 0)  # no slow first generation
  assert launch_excess(elapsed([22.0, 16.4, 16.6])) == (0.0, 0)  # 1.3 × steady: noise, not a launch
  assert launch_excess(elapsed([98.4, 16.4])) == (0.0, 0)  # < 3 generations: no separation
  assert launch_excess([]) == (0.0, 0)
  # FD-like chunks of 26 generations (their durations interpolated), a resume in a fresh call paying 60 s
  # at its first chunk of 4 generations, and a last chunk of one generation with a second of fixed overhead.
  chunks = [2.35] * 26 + [2.36] * 26 + [(4 * 2.36 + 60.0) / 4] * 4 + [2.355] * 26 + [3.36]
  seconds, count = launch_excess(elapsed(chunks))
  assert count == 1 and seconds == pytest.approx(60.0, abs=0.05)
  assert launch_excess(elapsed([2.35 + 3.0 / 26] * 26 + [2.36] * 26 + [2.355] * 26)) == (0.0, 0)  # 3 s in a 61 s chunk


def test_what_is_left_pays_one_launch_per_robot_a_stage_runs(monkeypatch):
  from benchmarks import unit_rates

  without = {}
  for launch_s in (0.0, 100.0):
    monkeypatch.setattr(unit_rates, "launch_estimate", lambda units, env, device, s=launch_s: (s, "measured"))
    without[launch_s] = gpu_status.reproduction_left_s(None, ("ant", "humanoid"), ("seeds",))
  assert without[100.0] - without[0.0] == pytest.approx(200.0)  # both robots have units of that tier left
