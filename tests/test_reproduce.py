"""The reproduction: the whole pipeline at toy sizes on CPU (slow), and its report from a toy JSON (fast)."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mjx_attack.policies import load_policy
from mjx_attack.experiments import units
from mjx_attack.experiments.units import Stalled, attribution_candidates
from mjx_attack.reproduce import report
from mjx_attack.reproduce.__main__ import main
from mjx_attack.reproduce.plan import lane_groups, planned_units
from mjx_attack.reproduce.scale import SCALES

TOY = Path(__file__).with_name("data") / "reproduction_toy"  # `make reproduce-quick`'s ant.json, committed


def test_stall_rule_needs_every_lane_flat_over_the_window():
  rule = Stalled(window=2, tolerance=1.0)
  assert not rule([[5.0, 5.0], [4.0, 5.0]])  # shorter than the window
  assert not rule([[5.0, 5.0], [4.0, 5.0], [3.5, 4.5]])  # lane 0 improved by 1.5 over two generations
  assert rule([[5.0, 5.0], [4.6, 4.9], [4.5, 4.5]])  # both improved by < 1


def test_attribution_candidates():
  candidates = attribution_candidates(np.array([0.5, -0.2]), 0.5)
  assert list(candidates) == ["best", "only_0+", "only_0-", "without_0", "only_1+", "only_1-", "without_1"]
  np.testing.assert_array_equal(candidates["only_1-"], [0.0, -0.5])
  np.testing.assert_array_equal(candidates["without_0"], [0.0, -0.2])


@pytest.mark.skipif(not (TOY / "ant.json").is_file(), reason="no toy reproduction JSON")
def test_report_from_the_toy_run_recomputes_a_verdict(tmp_path):
  result = json.loads((TOY / "ant.json").read_text())
  path = report.write_report({"ant": result}, tmp_path, render=False)
  text = path.read_text()
  for figure in ("ant_comparison.png", "ant_sweep.png", "ant_epsilon_boxplot.png", "ant_population_p0.png"):
    assert (tmp_path / figure).stat().st_size > 10_000 and f"]({figure})" in text
  assert "**Not run yet: humanoid**" in text
  claims = text.split("### Claims")[1]
  assert claims.count("Verdict: **") == 3
  # F1 from the numbers: DE's mean fresh return is the lowest of the three methods on every policy seed.
  holds = []
  for entry in result["policies"].values():
    scores = entry["rescore"]["scores"]
    fresh = {m: np.mean([scores[k]["mean_return"] for k in scores if k.startswith(f"compare_{m}_s")])
             for m in result["methods"]}
    holds.append(min(fresh, key=fresh.get) == "de")
  assert ("Verdict: **reproduced**" in claims.split("\n- ")[1]) == all(holds)
  for table in ("| actuator | best δ_i | alone at +ε |", "δ found on \\ scored on", "of which accounting"):
    assert table in text
  # The ε table's change of the mean fresh return against δ = 0's, by hand: (R0 − Rδ) / |R0|, in words.
  for p, entry in result["policies"].items():
    scores = entry["rescore"]["scores"]
    r0 = scores["none"]["mean_return"]
    for eps in result["epsilons"]:
      r_delta = np.mean([scores[k]["mean_return"] for k in scores if k.startswith(f"de_eps_{eps}_s")])
      words = f"{'dropped' if r0 > r_delta else 'rose'} by {100 * abs(r0 - r_delta) / abs(r0):.1f} %"
      row = text.split(f"| {p} | {eps} | ")[1].splitlines()[0]  # this policy seed's row at ε
      assert f" | {words} | " in row, row


def test_report_refuses_missing_or_old_results(tmp_path, capsys):
  assert main(["report", "--out", str(tmp_path), "--no-render"]) == 2
  assert "no <env>.json" in capsys.readouterr().err
  (tmp_path / "ant.json").write_text(json.dumps({"env": "ant"}))
  assert main(["report", "--out", str(tmp_path), "--no-render"]) == 2
  assert "schema version 1" in capsys.readouterr().err


@pytest.mark.slow
def test_whole_pipeline_at_toy_sizes_resumes_after_a_deadline(tmp_path):
  shipped = str(load_policy("ant").path.parent)
  args = ["run", "--preset", "cpu", "--env", "ant", "--out", str(tmp_path), "--policy", f"0={shipped}",
          "--policy", f"1={shipped}"]
  assert main(args + ["--deadline-s", "1"]) == 3  # stops after its first search chunk, checkpointed
  assert not (tmp_path / "ant.json").exists()
  assert main(args) == 0
  result = json.loads((tmp_path / "ant.json").read_text())
  assert set(result["policies"]) == {"0", "1"} and result["schema_version"] == 2
  for entry in result["policies"].values():
    for sweep in entry["sweeps"].values():
      for eps, delta in zip(result["epsilons"], sweep["best_delta"]):
        assert max(abs(d) for d in delta) <= eps + 1e-6
    for method in result["methods"]:
      for run in entry["compare"][method].values():
        assert run["env_steps"] <= run["env_step_budget"] + run["candidates_per_generation"] * 2 * 20
  assert main(["report", "--out", str(tmp_path), "--no-render"]) == 0
  assert "### Claims" in (tmp_path / "report.md").read_text()


TOY_SCALE = dataclasses.replace(SCALES["cpu"]["ant"], rollouts=2, horizon=10, compare_env_steps=9 * 2 * 10 * 4,
                          chunk_generations=1)


@pytest.fixture(scope="module")
def ant_victims():
  return {seed: units.load_victim("ant", seed, impl="jax") for seed in (0, 1)}


def test_lanes_of_two_victims_give_each_unit_as_it_runs_alone(ant_victims):
  lanes = units.compare_lanes([(ant_victims[0], 0), (ant_victims[1], 1)], TOY_SCALE, "fd")
  alone = units.compare(ant_victims[1], TOY_SCALE, 1, "fd")
  assert [lane["search_seed"] for lane in lanes] == [0, 1] and lanes[1]["policy_seed"] == 1
  np.testing.assert_allclose(lanes[1]["best_delta"], alone["best_delta"], rtol=1e-4, atol=1e-5)
  np.testing.assert_allclose(lanes[1]["in_search_fitness"], alone["in_search_fitness"], rtol=1e-4)
  for name in ("generation", "env_steps", "rollouts"):
    np.testing.assert_array_equal(lanes[1]["history"][name], alone["history"][name])
  np.testing.assert_allclose(lanes[1]["history"]["best_fitness"], alone["history"]["best_fitness"], rtol=1e-4)
  batch = lanes[0]["lanes"]
  assert batch["units"] == ["compare-fd-p0-s0", "compare-fd-p1-s1"]
  assert batch["env_steps"] == lanes[0]["env_steps"] + lanes[1]["env_steps"]
  assert sum(lane["search_s"] for lane in lanes) == pytest.approx(batch["search_s"])


def test_transfers_as_lanes_give_each_unit_as_it_runs_alone(ant_victims):
  scale = dataclasses.replace(TOY_SCALE, rescore_rollouts=3)
  rng = np.random.default_rng(0)
  found = {p: {f"transfer_from_p{1 - p}": rng.uniform(-0.5, 0.5, 8)} for p in (0, 1)}
  lanes = units.transfer_lanes([(ant_victims[p], found[p]) for p in (0, 1)], scale)
  alone = units.rescore(ant_victims[1], scale, found[1])  # the same δ on victim 1's re-score rollouts
  assert [lane["policy_seed"] for lane in lanes] == [0, 1] and lanes[1]["unit"] == "transfer"
  assert list(lanes[1]["scores"]) == list(alone["scores"]) == ["none", "transfer_from_p0"]
  for label, row in alone["scores"].items():
    np.testing.assert_allclose(lanes[1]["scores"][label]["returns"], row["returns"], rtol=1e-4, atol=1e-3)
  assert not np.allclose(lanes[0]["scores"]["none"]["returns"], lanes[1]["scores"]["none"]["returns"])
  batch = lanes[0]["lanes"]
  assert batch["units"] == ["transfer-p0", "transfer-p1"] and batch["env_steps"] == 4 * 3 * scale.horizon
  assert 0 < batch["compile_s"] < batch["wall_s"] and lanes[1]["env_steps"] == 2 * 3 * scale.horizon
  assert sum(lane["score_s"] for lane in lanes) == pytest.approx(batch["score_s"])


def test_the_plan_runs_small_compare_units_as_lanes():
  pending = [unit for unit in planned_units(SCALES["paper"]["ant"]) if unit.policy_seed > 0]
  steps = lane_groups(pending, SCALES["paper"]["ant"], actuators=8)
  fd = [step for step in steps if step[0].method == "fd"]
  assert len(fd) == 1 and [u.name for u in fd[0]] == [f"compare-fd-p{p}-s{s}" for p in (1, 2) for s in (0, 1, 2)]
  transfer = [step for step in steps if step[0].kind == "transfer"]
  assert len(transfer) == 1 and [u.name for u in transfer[0]] == [f"transfer-p{p}" for p in (1, 2)]
  # DE and random search fill a batch on their own at the paper's sizes: one unit a step, in plan order.
  assert all(len(step) == 1 for step in steps if step[0].method != "fd" and step[0].kind != "transfer")
  flat = [unit.name for step in steps for unit in step]
  assert sorted(flat) == sorted(unit.name for unit in pending)
  assert flat.index("compare-fd-p2-s2") < flat.index("rescore-p1")  # the group runs before what reads it


def test_a_unit_resumed_under_the_other_implementation_is_refused(tmp_path, ant_victims, capsys):
  scale = dataclasses.replace(SCALES["cpu"]["ant"], policy_seeds=(0,))  # what the command below runs
  folder = tmp_path / "ant" / "checkpoints" / "sweep-p0-s0"
  assert units.sweep(ant_victims[0], scale, 0, folder, deadline=0.0) is None  # stopped after a chunk
  assert (folder / "search.json").is_file()
  warp = units.load_victim("ant", 0, impl="warp")
  with pytest.raises(ValueError, match="impl: 'jax' there, 'warp' here"):
    units.sweep(warp, scale, 0, folder)
  capsys.readouterr()
  code = main(["run", "--preset", "cpu", "--env", "ant", "--policy-seeds", "0", "--out", str(tmp_path), "--resume", "--quiet",
               "--impl", "warp"])
  err = capsys.readouterr().err
  assert code == 2 and len(err.strip().splitlines()) == 1 and "impl: 'jax' there, 'warp' here" in err
