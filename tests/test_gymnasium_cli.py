"""The command line for Gymnasium robots and SB3 / ONNX policies: bad input in one line (exit 2), the extra
named when it is missing, and (slow) an attack confirmed in Gymnasium's own env."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mjx_attack import external_policies, run
from mjx_attack.envs import gymnasium_source


def one_error_line(capsys) -> str:
  lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
  assert len(lines) == 1, lines
  return lines[0]


@pytest.mark.parametrize("argv, message", [
    (["--env", "gymnasium:Hopper-v5", "--env-kwargs", "[1, 2]"], "--env-kwargs must be a JSON object"),
    (["--env", "gymnasium:Hopper-v5", "--env-kwargs", "{bad"], "--env-kwargs is not JSON"),
    (["--env", "ant", "--env-kwargs", "{}"], "--env-kwargs applies to --env gymnasium:<id> only"),
    (["--env", "ant", "--policy-normalize", "x.pkl"], "--policy-normalize applies to --policy sb3:"),
    (["--env", "ant", "--confirm-episodes", "10"], "--confirm-episodes applies with --env gymnasium:<id> only"),
    (["--env", "gymnasium:Walker2d-v5"], "has no shipped policy"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
  assert run.main([*argv, "--out", str(tmp_path / "out")]) == 2
  assert message in one_error_line(capsys)
  assert not (tmp_path / "out").exists()


def test_without_the_extra_gymnasium_env_names_it(tmp_path, capsys, monkeypatch):
  monkeypatch.setattr(gymnasium_source, "gymnasium_installed", lambda: False)
  argv = ["--env", "gymnasium:Hopper-v5", "--policy", "sb3:model.zip", "--out", str(tmp_path / "out")]
  assert run.main(argv) == 2
  line = one_error_line(capsys)
  assert "needs the gymnasium extra" in line and gymnasium_source.EXTRA in line


@pytest.mark.parametrize("policy", ["sb3:model.zip", "onnx:policy.onnx"])
def test_without_the_extra_sb3_and_onnx_policies_name_it(tmp_path, capsys, monkeypatch, policy):
  monkeypatch.setattr(external_policies, "installed", lambda module: False)
  argv = ["--env", "hopper", "--policy", policy, "--out", str(tmp_path / "out")]
  assert run.main(argv) == 2
  line = one_error_line(capsys)
  assert "needs the gymnasium extra" in line and gymnasium_source.EXTRA in line


@pytest.mark.slow
def test_attack_confirmed_in_gymnasium(tmp_path, capsys):
  """A tiny search on an untrained SB3 PPO, its best δ re-scored in Gymnasium's Hopper-v5 beside MJX's re-score."""
  gymnasium = pytest.importorskip("gymnasium")
  sb3 = pytest.importorskip("stable_baselines3")
  sb3.PPO("MlpPolicy", gymnasium.make("Hopper-v5"), seed=0, device="cpu").save(tmp_path / "model.zip")
  out = tmp_path / "out"
  argv = ["--env", "gymnasium:Hopper-v5", "--env-kwargs", '{"ctrl_cost_weight": 0.002}',
          "--policy", f"sb3:{tmp_path / 'model.zip'}", "--population", "4", "--rollouts", "4", "--horizon", "40",
          "--generations", "2", "--confirm-episodes", "6", "--out", str(out)]
  assert run.main(argv) == 0
  printed = capsys.readouterr().out
  assert "confirmed in Gymnasium Hopper-v5 (MuJoCo C, 6 episodes): drop" in printed and "in MJX" in printed
  assert "from Gymnasium's own starts MJX drops" in printed
  result = json.loads((out / "result.json").read_text())
  assert result["spec"]["victim"]["env"] == 'gymnasium:Hopper-v5{"ctrl_cost_weight":0.002}'
  confirmation = result["confirmation"]
  assert confirmation["kwargs"]["ctrl_cost_weight"] == 0.002 and confirmation["episodes"] == 6
  for side in ("gymnasium_drop", "mjx_drop"):
    assert len(confirmation[side]["drop_ci95"]) == 2 and confirmation[side]["num_rollouts"] >= 4
  assert len(confirmation["attacked"]["returns"]) == 6
  assert np.isfinite(confirmation["baseline"]["mean_return"])


def test_audit_confirm_episodes_for_a_robot_not_gymnasiums_is_one_line(tmp_path, capsys):
  from mjx_attack.audit.__main__ import main as audit_main

  assert audit_main(["--env", "ant", "--confirm-episodes", "4", "--out", str(tmp_path / "out")]) == 2
  assert "--confirm-episodes applies with --env gymnasium:<id> only" in one_error_line(capsys)
  assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_audit_confirms_its_attributed_delta_in_gymnasium(tmp_path):
  """A tiny audit of an untrained SB3 PPO: its attributed δ and δ = 0 re-scored in Gymnasium's Hopper-v5. The
  first attacked episode is replayed with SB3's own predict, the fault applied by hand (an independent loop)."""
  gymnasium = pytest.importorskip("gymnasium")
  sb3 = pytest.importorskip("stable_baselines3")
  from mjx_attack import confirm
  from mjx_attack.audit.pipeline import load_audit_victim, run_audit
  from mjx_attack.experiments.sizes import RobotScale

  model = sb3.PPO("MlpPolicy", gymnasium.make("Hopper-v5"), seed=0, device="cpu")
  model.save(tmp_path / "model.zip")
  victim = load_audit_victim("gymnasium:Hopper-v5", f"sb3:{tmp_path / 'model.zip'}", "native")
  scale = RobotScale(population=4, rollouts=2, horizon=30, sweep_max_generations=1, stall_window=1,
                     stall_tolerance=0.01, compare_env_steps=1, rescore_rollouts=4, attribution_rollouts=2,
                     policy_seeds=(0,), search_seeds=(0,), chunk_generations=1)
  audit = run_audit(victim, scale, tmp_path / "audit", video=False, confirm_episodes=3)
  confirmation = audit["confirmation"]
  attacked = audit["policies"]["0"]["rescore"]["scores"][audit["strongest"]]
  assert confirmation["episodes"] == 3 and confirmation["horizon"] == 30
  assert confirmation["mjx_drop"]["num_rollouts"] == 4 and len(confirmation["gymnasium_drop"]["drop_ci95"]) == 2
  assert confirmation["mjx_drop"]["attacked_mean"] == pytest.approx(attacked["mean_return"])

  env = gymnasium.make("Hopper-v5")
  obs, _ = env.reset(seed=confirm.CONFIRM_STREAM + 0)
  delta, total = np.asarray(attacked["delta"]), 0.0
  for _ in range(30):
    action, _ = model.predict(obs, deterministic=True)
    obs, reward, terminated, truncated, _ = env.step(action + delta * action)
    total += reward
    if terminated or truncated:
      break
  assert confirmation["attacked"]["returns"][0] == pytest.approx(total, rel=1e-3)
  same = confirmation["same_starts"]  # MJX from those very starts: the same episodes, so the same drop
  assert (same["falls_agree"], same["episodes_compared"]) == (6, 6) and same["max_abs_return_difference"] < 0.05
  assert same["mjx_drop"]["mean_drop"] == pytest.approx(confirmation["gymnasium_drop"]["mean_drop"], abs=0.05)
  assert same["drop_difference"]["mean"] == pytest.approx(
      same["mjx_drop"]["mean_drop"] - confirmation["gymnasium_drop"]["mean_drop"], abs=1e-9)


def test_the_confirmation_line_gives_the_same_starts_difference_of_drops():
  """The difference of drops is taken start by start, and the CLI's line gives it with its interval."""
  from mjx_attack import confirm

  twin = np.array([[10.0, 12.0, 11.0], [4.0, 5.0, 7.0]])  # MJX from Gymnasium's starts: δ = 0, then δ
  baseline, attacked = np.array([10.0, 12.0, 11.5]), np.array([5.0, 5.0, 7.5])
  difference = confirm._difference_of_drops(twin, baseline, attacked)
  assert difference["mean"] == pytest.approx(np.mean([6 - 5, 7 - 7, 4 - 4]))
  assert difference["ci95"][0] < difference["mean"] < difference["ci95"][1]
  test = {"mean_drop": 5.0, "drop_ci95": [4.0, 6.0], "baseline_mean": 11.0, "attacked_mean": 6.0}
  line = confirm.summary_line({"env_id": "Hopper-v5", "episodes": 3, "gymnasium_drop": test, "mjx_drop": test,
                               "drop_intervals_overlap": True,
                               "same_starts": {"mjx_drop": {"mean_drop": 5.3}, "drop_difference": difference,
                                               "falls_agree": 6, "episodes_compared": 6}})
  low, high = difference["ci95"]
  assert line.endswith(f"from Gymnasium's own starts MJX drops 5.3 (MJX − Gymnasium 0.3 [{low:.1f}, {high:.1f}]), "
                       "falls alike in 6 of 6 episodes")
