"""The reproduction: report from the committed GPU JSON (fast), the whole pipeline at toy sizes (slow)."""

import json

import pytest

from mjx_attack.reproduce import report
from mjx_attack.reproduce.__main__ import DEFAULT_OUT, main

COMMITTED = DEFAULT_OUT / "ant.json"


@pytest.mark.skipif(not COMMITTED.is_file(), reason="no committed reproduction JSON")
def test_report_from_the_committed_ant_run(tmp_path):
  result = json.loads(COMMITTED.read_text())
  path = report.write_report({"ant": result}, tmp_path, render=False)
  text = path.read_text()
  for figure in ("ant_comparison.png", "ant_epsilon_boxplot.png", "ant_population.png"):
    assert (tmp_path / figure).stat().st_size > 10_000 and f"]({figure})" in text
  assert "**Not run yet: humanoid**" in text
  claims = text.split("### Claims")[1]
  assert claims.count("Verdict: **") == 3
  # The verdicts follow from the numbers: recompute the Ant vulnerability rule here.
  none = result["rescored"]["none"]["mean_return"]
  strong = all(1 - result["rescored"][f"de_eps_{e}"]["mean_return"] / none >= report.SIGNIFICANT_DROP
               for e in (0.3, 0.4, 0.5))
  assert ("Verdict: **reproduced**." in claims.split("\n- ")[1]) == strong
  assert "| hip_4 | ankle_4 | hip_1 |" in text  # Table 1 by actuator name


def test_report_without_results_is_refused(tmp_path, capsys):
  assert main(["report", "--out", str(tmp_path), "--no-render"]) == 2
  assert "no <env>.json" in capsys.readouterr().err


@pytest.mark.slow
def test_whole_pipeline_at_toy_sizes(tmp_path):
  assert main(["run", "--scale", "cpu", "--env", "ant", "--out", str(tmp_path)]) == 0
  result = json.loads((tmp_path / "ant.json").read_text())
  assert len(result["rescored"]) == 9 and len(result["sweep"]["best_delta"]) == 5
  for eps, delta in zip(result["epsilons"], result["sweep"]["best_delta"]):
    assert max(abs(d) for d in delta) <= eps + 1e-6
  assert main(["report", "--out", str(tmp_path), "--no-render"]) == 0
  assert "### Claims" in (tmp_path / "report.md").read_text()
