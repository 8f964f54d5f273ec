"""Each robot family end to end at tiny sizes, on its shipped victim: the paper's robots (the Ant) and Brax's
(the Hopper). For each: the audit's ε verdicts have the sign of R0 − Rδ recomputed from its own fresh
returns, one video frame renders, and an attack killed after its first chunk and resumed ends where the
uninterrupted attack ends."""

import json

import numpy as np
import pytest

from mjx_attack import job
from mjx_attack.policies import shipped_policy_names
from mjx_attack.experiments.sizes import RobotScale
from mjx_attack.spec import VideoSpec, attack_spec

TINY_AUDIT = RobotScale(population=4, rollouts=2, horizon=20, sweep_max_generations=2, stall_window=2,
                        stall_tolerance=0.01, compare_env_steps=1, rescore_rollouts=6, attribution_rollouts=2,
                        policy_seeds=(0,), search_seeds=(0,), chunk_generations=1)
# Slow: each family end to end. Their parts run in CI on the Ant (tests/test_audit.py, tests/test_reliability.py)
# and the Hopper's engine against MuJoCo C (tests/test_reference.py).
FAMILIES = [pytest.param(name, marks=pytest.mark.slow) for name in ("ant", "hopper")]


def _victim(env_name: str):
  name = f"{env_name}/seed0"
  if name not in shipped_policy_names():
    pytest.fail(f"no shipped victim {name}")
  return attack_spec(env_name, policy=name, preset="cpu", population=4, rollouts=2, horizon=20, generations=2,
                     chunk=1, rescore_rollouts=4, impl="jax")


@pytest.mark.parametrize("env_name", FAMILIES)
def test_audit_verdict_has_the_sign_of_the_drop_and_a_frame_renders(env_name, tmp_path):
  from mjx_attack import rendering
  from mjx_attack.audit.pipeline import load_audit_victim, run_audit
  from mjx_attack.stats import paired_t_test

  spec = _victim(env_name)
  victim = load_audit_victim(env_name, spec.victim.policy, spec.victim.physics, "jax")
  audit = run_audit(victim, TINY_AUDIT, tmp_path / "audit", scale_name="tiny", video=False)
  from mjx_attack.audit.summary import epsilon_label

  fresh = audit["policies"]["0"]["rescore"]["scores"]
  for row in audit["epsilon_summary"]:
    label = epsilon_label(audit, row["epsilon"])
    baseline, attacked = np.asarray(fresh["none"]["returns"]), np.asarray(fresh[label]["returns"])
    drop = baseline.mean() - attacked.mean()  # R0 − Rδ, independently of the audit's own arithmetic
    test = row["paired_test"]
    assert test["direction"] == ("fell" if drop > 0 else "rose" if drop < 0 else "unchanged")
    assert np.sign(test["mean_drop"]) == np.sign(drop) == np.sign(test["relative_drop"])
    assert test == paired_t_test(baseline, attacked)
  try:
    rendering.select_gl_backend()
  except RuntimeError as error:
    pytest.skip(f"no headless OpenGL backend renders on this machine: {error}")
  best = np.asarray(fresh[audit["strongest"]]["delta"])
  video = job.make_video(tmp_path / "attack.mp4", victim, best, VideoSpec(horizon=1, seed=0))
  assert video.get("frames", 0) >= 1 and (tmp_path / "attack.mp4").stat().st_size > 0, video


@pytest.mark.parametrize("env_name", FAMILIES)
def test_attack_killed_after_a_chunk_resumes_to_the_uninterrupted_result(env_name, tmp_path):
  spec = _victim(env_name)
  victim = job.load_victim(spec.victim)
  for folder in ("whole", "killed"):
    (tmp_path / folder).mkdir()
  whole = job.run_attack(spec, tmp_path / "whole", victim=victim)
  chunks = []
  killed = job.run_attack(spec, tmp_path / "killed", victim=victim, on_progress=chunks.append,
                          should_stop=lambda: len(chunks) >= 1)  # stopped as a SIGTERM stops it: after a chunk
  assert killed["status"] == "interrupted" and len(killed["history"]["generation"]) == 1
  assert json.loads((tmp_path / "killed" / "result.json").read_text())["status"] == "interrupted"
  resumed = job.run_attack(spec, tmp_path / "killed", victim=victim, resume=True)
  assert resumed["status"] == "complete"
  assert resumed["history"]["best_fitness"] == whole["history"]["best_fitness"]
  assert resumed["best_delta"] == whole["best_delta"]
  assert resumed["rescore"]["paired_test"] == whole["rescore"]["paired_test"]
