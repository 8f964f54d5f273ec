"""The MuJoCo C cross-check: its core against run_episodes, resume and refusals, the drops' intervals, and
the report's sections from synthetic units; the paper record's every entry located and quoted from the tex."""

import copy
import json
import re
from pathlib import Path

import numpy as np
import pytest

from mjx_attack import reference
from mjx_attack.policies import load_policy
from mjx_attack.reproduce import agreement, crosscheck, report
from mjx_attack.reproduce.__main__ import main
from mjx_attack.reproduce.paper import PAPER, paper_value, table_1_by_actuator

TOY = Path(__file__).with_name("data") / "reproduction_toy"
TEX = Path(__file__).resolve().parents[1].parent / "shared" / "paper" / "adversarial-joint-attacks-on-legged-robots.tex"
DELTA = [0.5, -0.5, 0.3, 0.0, -0.2, 0.5, 0.1, -0.4]


def _rescore(deltas: dict[str, list[float]], means: dict[str, float]) -> dict:
  scores = {"none": {"delta": [0.0] * 8, "mean_return": 900.0}}
  scores.update({label: {"delta": d, "mean_return": means[label]} for label, d in deltas.items()})
  return {"unit": "rescore", "policy": "ant/seed0", "physics": "newton4", "rollouts": 4, "commit": "c",
          "created": "t", "scores": scores}


def test_deltas_to_check_put_each_groups_strongest_first():
  rescore = _rescore({"de_eps_0.1_s0": [0.1] * 8, "de_eps_0.1_s1": [-0.1] * 8, "compare_fd_s0": [0.5] * 8,
                      "compare_fd_s1": [-0.5] * 8},
                     {"de_eps_0.1_s0": 800.0, "de_eps_0.1_s1": 700.0, "compare_fd_s0": 300.0, "compare_fd_s1": 400.0})
  deltas = crosscheck.deltas_to_check(rescore)
  assert list(deltas) == ["none", "de_eps_0.1_s1", "compare_fd_s0", "de_eps_0.1_s0", "compare_fd_s1"]
  np.testing.assert_array_equal(deltas["none"], np.zeros(8))
  with pytest.raises(ValueError, match="no 'none'"):
    crosscheck.deltas_to_check({"scores": {"compare_fd_s0": {"delta": [0.0], "mean_return": 1.0}}})
  with pytest.raises(ValueError, match="no attacked δ"):
    crosscheck.deltas_to_check(_rescore({}, {}))


def test_crosscheck_matches_run_episodes_and_resumes(tmp_path, monkeypatch):
  """Three episodes of 15 steps, one δ: the same returns as run_episodes called directly on those seeds."""
  config = crosscheck.CrosscheckConfig("ant", 0, "ant/seed0", episodes=3, horizon=15, first_seed=7)
  rescore = _rescore({"de_eps_0.5_s0": DELTA}, {"de_eps_0.5_s0": 500.0})
  path = tmp_path / "crosscheck" / "ant-p0.json"
  assert not crosscheck.run_crosscheck(config, rescore, path, deadline=0.0)["complete"]
  assert not path.exists()  # stopped before its first δ: nothing written
  record = crosscheck.run_crosscheck(config, rescore, path)
  assert record["complete"] and list(record["scores"]) == ["none", "de_eps_0.5_s0"]
  assert record["identity"]["policy_sha256"] == load_policy("ant/seed0").fingerprint

  robot = reference.make_reference("ant", "converged")
  assert (robot.model.opt.iterations, robot.model.opt.ls_iterations) == (100, 50)
  policy = reference.numpy_policy(load_policy("ant/seed0").params)
  for label, delta in (("none", np.zeros(8)), ("de_eps_0.5_s0", np.asarray(DELTA))):
    direct = reference.run_episodes(robot, policy, np.tile(delta, (3, 1)), [7, 8, 9], 15)
    np.testing.assert_allclose(record["scores"][label]["returns"], direct.returns, rtol=1e-12)
    assert record["scores"][label]["lengths"] == direct.lengths.tolist()
  assert record["scores"]["none"]["returns"] != record["scores"]["de_eps_0.5_s0"]["returns"]

  monkeypatch.setattr(crosscheck, "score_delta", lambda *args: pytest.fail("a scored δ was scored again"))
  assert crosscheck.run_crosscheck(config, rescore, path)["scores"] == record["scores"]
  other = crosscheck.CrosscheckConfig("ant", 0, "ant/seed0", episodes=4, horizon=15, first_seed=7)
  with pytest.raises(ValueError, match="differs in: episodes, seeds"):
    crosscheck.run_crosscheck(other, rescore, path)
  changed = _rescore({"de_eps_0.5_s0": [0.0] * 8}, {"de_eps_0.5_s0": 500.0})
  with pytest.raises(ValueError, match="'de_eps_0.5_s0' is not the re-score's"):
    crosscheck.run_crosscheck(config, changed, path)


def test_crosscheck_cli_refuses_in_one_line(tmp_path, capsys):
  assert main(["crosscheck", "--env", "humanoid", "--out", str(tmp_path)]) == 2
  assert "no re-score of humanoid policy seed 0" in capsys.readouterr().err
  (tmp_path / "ant").mkdir()
  (tmp_path / "ant" / "rescore-p0.json").write_text(json.dumps(_rescore({}, {})))
  assert main(["crosscheck", "--out", str(tmp_path), "--episodes", "1"]) == 2
  assert capsys.readouterr().err.strip() == "error: --episodes must be >= 2 (a paired interval needs two), got 1"
  assert not (tmp_path / "crosscheck").exists()


def test_drop_interval_against_the_delta_method():
  rng = np.random.default_rng(3)
  baseline = rng.normal(1000.0, 100.0, 4000)
  attacked = 0.8 * baseline + rng.normal(0.0, 50.0, 4000)
  drop = agreement.drop_with_interval(baseline, attacked)
  assert drop["relative_drop"] == pytest.approx((baseline.mean() - attacked.mean()) / baseline.mean())
  # Delta method for r = 1 − mean(a) / mean(b): the ratio's variance from the pairs' covariance.
  ratio = attacked.mean() / baseline.mean()
  residual = (attacked - ratio * baseline) / baseline.mean()
  expected_se = residual.std(ddof=1) / np.sqrt(baseline.size)
  assert drop["standard_error"] == pytest.approx(expected_se, rel=0.15)
  assert drop["low"] < drop["relative_drop"] < drop["high"]
  assert drop["high"] - drop["low"] == pytest.approx(2 * 1.96 * expected_se, rel=0.2)
  shifted = agreement.drop_with_interval(baseline, baseline - 100.0)  # no spread: a zero-width interval
  assert shifted["low"] == shifted["high"] == pytest.approx(100.0 / baseline.mean())
  with pytest.raises(ValueError, match="two equal-length"):
    agreement.drop_with_interval(baseline, attacked[:-1])


def test_difference_judges_its_interval_against_the_margin():
  a = {"relative_drop": 0.30, "standard_error": 0.01}
  near = agreement.difference(a, {"relative_drop": 0.28, "standard_error": 0.01})
  assert near["verdict"] == "agree" and not near["significant"]  # 0.02 ± 0.028: within ±0.05
  far = agreement.difference(a, {"relative_drop": 0.10, "standard_error": 0.01})
  assert far["verdict"] == "disagree" and far["significant"] and far["low"] > agreement.MARGIN
  assert far["estimate"] == pytest.approx(0.20)
  # A tiny but certain difference (narrow intervals, as when every robot falls at the same step) agrees.
  tight = agreement.difference({"relative_drop": 0.993, "standard_error": 1e-4},
                               {"relative_drop": 0.992, "standard_error": 1e-4})
  assert tight["significant"] and tight["verdict"] == "agree"
  straddle = agreement.difference(a, {"relative_drop": 0.25, "standard_error": 0.01})  # 0.05 ± 0.028
  assert straddle["verdict"] == "unclear" and straddle["significant"]


def _synthetic_check(entry: dict, shift_label: str) -> dict:
  """A cross-check record from a toy re-score: MuJoCo C returns = MJX's, but ``shift_label`` loses 90 %."""
  scores = copy.deepcopy(entry["rescore"]["scores"])
  scores[shift_label]["returns"] = [0.1 * r for r in scores[shift_label]["returns"]]
  scores[shift_label]["mean_return"] = float(np.mean(scores[shift_label]["returns"]))
  return {"unit": "crosscheck", "schema_version": crosscheck.SCHEMA_VERSION, "complete": True,
          "labels": list(scores), "scores": scores, "commit": "abc", "cpu": {"model": "test CPU"},
          "identity": {"policy_seed": 0, "episodes": len(scores["none"]["returns"]), "horizon": 1000,
                       "seeds": [0, 7], "physics": {"name": "converged", "description": "the reference solve"}}}


@pytest.mark.skipif(not (TOY / "ant.json").is_file(), reason="no toy reproduction JSON")
def test_report_sets_the_engines_side_by_side_and_names_a_disagreement(tmp_path):
  result = json.loads((TOY / "ant.json").read_text())
  entry = result["policies"]["0"]
  checks = {"ant": {"0": _synthetic_check(entry, "de_eps_0.5_s1")}}
  humanoid = {**copy.deepcopy(result), "env": "humanoid"}
  for e in humanoid["policies"].values():
    e["rescore"] = None
  text = report.write_report({"ant": result, "humanoid": humanoid}, tmp_path, render=False,
                             crosschecks=checks).read_text()
  ant = text.split("## humanoid")[0]
  section = ant.split("### The claims cross-checked in MuJoCo C")[1].split("### The paper beside us")[0]
  rows = [line for line in section.splitlines() if line.startswith("| DE ε") or line.startswith("| random")
          or line.startswith("| differential") or line.startswith("| gradient")]
  assert len(rows) == len(entry["rescore"]["scores"]) - 1
  assert "of 16 drops agree within ±5.0 points" in section  # 8 episodes: the rest are agree or unclear
  assert "1 disagree by more than ±5.0 points: DE ε = 0.5, search seed 1 (MJX" in section
  assert sum("**disagree**" in row for row in rows) == 1
  assert "Policy seed 1: not cross-checked yet" in section
  assert "The same rules on the MuJoCo C returns" in section and section.count("Verdict: **") == 2
  beside = ant.split("### The paper beside us")[1]
  assert "“the attacks to Ant-v2 with ε = 0.3 and greater significantly reduce the cumulative rewards”" in beside
  assert "| paper, Table I | -0.010 |" not in ant and "| paper, Table I | +0.490 | +0.470 | -0.010 |" in ant
  assert "Nothing to cross-check yet: no policy seed of humanoid" in text.split("## humanoid")[1]


def _normalized(text: str) -> str:
  text = text.replace("\\epsilon", "ε").replace("$", "").replace("~", " ")
  text = re.sub(r"\\[a-zA-Z]+\{([^}]*)\}", r"\1", text)
  return re.sub(r"\s+", "", text)


def test_every_paper_value_has_a_location_and_its_words_are_the_papers():
  tex = _normalized(TEX.read_text()) if TEX.is_file() else None
  for env_name, values in PAPER.items():
    for key, value in values.items():
      assert value.location.strip() and re.search(r"§|Table|Fig", value.location), (env_name, key)
      assert value.approximate is False  # no figure of the paper states its values
      if tex is not None and key != "reward":  # the rewards are equations, quoted in Unicode
        for fragment in value.quote.split(" ... "):
          assert _normalized(fragment) in tex, (env_name, key, fragment)
  table = table_1_by_actuator(["hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3"])
  assert table["hip_1"] == -0.01 and table["ankle_4"] == 0.47 and len(table) == 8
  with pytest.raises(ValueError, match="no 'table_1' for 'humanoid'"):
    paper_value("humanoid", "table_1")


def test_the_robustness_row_names_the_single_faults_that_fell_the_victim():
  from mjx_attack.reproduce import beside

  names = ["hip", "knee"]
  scores = {"none": {"mean_return": 1000.0}, "only_0+": {"mean_return": 990.0}, "only_0-": {"mean_return": 600.0},
            "only_1+": {"mean_return": 950.0}, "only_1-": {"mean_return": 120.0}}
  result = {"env": "humanoid", "actuators": names}
  row = beside._robust_row(result, {"attribution": {"epsilon": 0.5, "scores": scores}})
  assert "1 of 4 single faults cost over half the unattacked return 1000 (knee at −ε: 120)" in row
  assert row.endswith("| **differs** |")
  scores["only_1-"]["mean_return"] = 700.0
  assert beside._robust_row(result, {"attribution": {"epsilon": 0.5, "scores": scores}}).endswith("| same |")
  assert "not tested yet" in beside._robust_row(result, {"attribution": None})


@pytest.mark.skipif(not (TOY / "ant.json").is_file(), reason="no toy reproduction JSON")
def test_a_disagreement_is_set_beside_the_same_delta_in_another_solve(tmp_path):
  result = json.loads((TOY / "ant.json").read_text())
  entry = result["policies"]["0"]
  converged = _synthetic_check(entry, "de_eps_0.5_s1")  # MuJoCo C converged loses 90 % on one δ
  training = copy.deepcopy(_synthetic_check(entry, "de_eps_0.5_s1"))
  training["scores"] = copy.deepcopy(entry["rescore"]["scores"])  # ... the training solve matches MJX exactly
  training["identity"]["physics"] = {"name": "brax", "description": "the victims' training solve"}
  text = report.write_report({"ant": result}, tmp_path, render=False, crosschecks={"ant": {"0": converged}},
                             other_solves={"ant": {"0": [training]}}).read_text()
  section = text.split("### The claims cross-checked in MuJoCo C")[1].split("### The paper beside us")[0]
  line = next(line for line in section.splitlines() if line.startswith("The same δ in MuJoCo C under `brax`"))
  seed_1 = line.split("DE ε = 0.5, search seed 1: ")[1]
  assert seed_1.split(" %, falls")[0] == agreement._interval(  # the training solve's drop of that δ, then MJX − it: 0
      agreement.drop_with_interval(entry["rescore"]["scores"]["none"]["returns"],
                                   entry["rescore"]["scores"]["de_eps_0.5_s1"]["returns"]))
  assert "(MJX − it: 0.0 [" in seed_1
  rows = agreement.side_by_side(entry["rescore"]["scores"], converged["scores"])
  flagged = [r for r in rows if r["difference"]["verdict"] != "agree"]
  assert line.count("search seed") == len(flagged)  # only the δ that do not agree


def test_a_crosscheck_in_another_solve_has_its_own_file(tmp_path):
  assert crosscheck.output_path(tmp_path, "ant", 0).name == "ant-p0.json"
  assert crosscheck.output_path(tmp_path, "ant", 0, "brax").name == "ant-p0-brax.json"
