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
  result = json.loads((out / "result.json").read_text())
  assert result["spec"]["victim"]["env"] == 'gymnasium:Hopper-v5{"ctrl_cost_weight":0.002}'
  confirmation = result["confirmation"]
  assert confirmation["kwargs"]["ctrl_cost_weight"] == 0.002 and confirmation["episodes"] == 6
  for side in ("gymnasium_drop", "mjx_drop"):
    assert len(confirmation[side]["drop_ci95"]) == 2 and confirmation[side]["num_rollouts"] >= 4
  assert len(confirmation["attacked"]["returns"]) == 6
  assert np.isfinite(confirmation["baseline"]["mean_return"])
