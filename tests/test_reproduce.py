"""The reproduction: the whole pipeline at toy sizes on CPU (slow), and its report from a toy JSON (fast)."""

import json
from pathlib import Path

import numpy as np
import pytest

from mjx_attack.policies import load_policy
from mjx_attack.reproduce import report
from mjx_attack.reproduce.__main__ import main
from mjx_attack.reproduce.units import Stalled, attribution_candidates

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
