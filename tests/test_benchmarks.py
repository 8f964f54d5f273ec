"""Smoke tests of the benchmark scripts in their ``--quick`` (toy, CPU) mode.

They check that each script runs end to end and writes the JSON and markdown
it promises, with provenance and internally consistent figures; the numbers
themselves mean nothing at these sizes.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.victims import victim, victim_physics
from mjx_attack.fitness import make_fitness
from mjx_attack.physics import get_physics
from mjx_attack.policies import policy_physics


def _load(path):
  result = json.loads(path.read_text())
  for field in ("versions", "device", "commit", "cpu", "created"):
    assert field in result, field
  table = path.with_suffix(".md").read_text()
  assert table.startswith("# ") and f"host CPU {result['cpu']['model']}" in table
  return result


@pytest.mark.slow  # ~1.5 min with a warm compile cache; the search race's quick run stays in CI
def test_generation_quick(tmp_path):
  from benchmarks import generation

  generation.main(["--quick", "--out", str(tmp_path)])
  result = _load(tmp_path / "generation_quick.json")
  steps = result["candidates_per_generation"] * result["M"] * result["T"]
  assert result["env_steps_per_generation"] == steps
  assert 0.0 < result["gpu_engine_living_step_fraction"] <= 1.0
  assert result["physics"]["name"] == victim_physics("ant")  # the engine's, and the CPU baselines'
  for name in ("cpu_one_core", "cpu_all_cores"):
    baseline = result[name]
    assert 1 <= baseline["mean_episode_steps"] <= result["T"]
    # Scaled linearly from the subset: seconds per rollout times the generation's rollouts.
    per_rollout = baseline["median_s"] / baseline["subset_rollouts"]
    assert baseline["scaled_generation_s"] == pytest.approx(per_rollout * steps / result["T"])
    assert result[f"speedup_vs_{name}"] == pytest.approx(baseline["scaled_generation_s"]
                                                         / result["gpu_engine"]["generation_s"])


@pytest.mark.slow
def test_engine_quick(tmp_path):
  from benchmarks import engine

  engine.main(["--quick", "--out", str(tmp_path)])
  result = _load(tmp_path / "engine_quick.json")
  assert {r["env"] for r in result["results"]} == {"ant", "humanoid"}
  for r in result["results"]:
    assert r["env_steps"] == r["P"] * r["M"] * r["T"] == r["batch"] * r["T"]
    assert r["physics"]["name"] == victim_physics(r["env"])
    for name in ("raw", "evaluator"):
      assert r[name]["compile_s"] > 0 and len(r[name]["seconds"]) == result["repeats"]
    assert r["evaluator_over_raw_time"] == pytest.approx(r["evaluator"]["median_s"] / r["raw"]["median_s"])


@pytest.mark.slow
def test_engine_raw_side_steps_the_evaluators_own_episodes():
  """The raw side replays the evaluator's episodes (same starts, same perturbed actions): where no robot fell,
  its unmasked reward sums are the evaluator's returns, so both sides pay for the same physics."""
  import jax
  import numpy as np
  from benchmarks import engine

  env, policy, _ = victim("hopper")
  key, horizon = jax.random.PRNGKey(3), 12
  deltas = jax.numpy.array([[0.0] * env.action_size, [0.2] * env.action_size])
  evaluation = make_fitness(env, policy, num_rollouts=3, horizon=horizon)(key, deltas)
  raw = np.asarray(jax.jit(engine.raw_stepping(env, policy, 3, horizon))(key, deltas)).reshape(2, 3)
  stood = np.asarray(evaluation.lengths) == horizon
  assert stood.sum() >= 3  # the comparison covers episodes of both candidates
  np.testing.assert_allclose(raw[stood], np.asarray(evaluation.returns)[stood], rtol=1e-5)
  assert not np.allclose(raw[0], raw[1])  # the perturbation reaches the raw side


@pytest.mark.slow
def test_scaling_quick(tmp_path):
  from benchmarks import scaling

  scaling.main(["--quick", "--out", str(tmp_path)])
  result = _load(tmp_path / "scaling_quick.json")
  sweep = [r for r in result["results"] if r["chunk_size"] is None]
  chunked = [r for r in result["results"] if r["chunk_size"] is not None]
  assert [r["rollouts"] for r in sweep] == sorted(r["rollouts"] for r in sweep) and len(sweep) >= 2
  assert len(chunked) == 1 and chunked[0]["rollouts"] == sweep[-1]["rollouts"]
  for r in result["results"]:
    assert r["env_steps"] == r["rollouts"] * result["T"]
    assert r["env_steps_per_s"] == pytest.approx(r["env_steps"] / r["median_s"])


def test_impl_quality_scores_a_policy_folder_as_its_metadata_names_it(tmp_path):
  from benchmarks import impl_quality
  from mjx_attack.policies import resolve_policy_path

  folder = resolve_policy_path("hopper/seed0")  # a folder path, as a freshly trained candidate is given
  impl_quality.main(["--quick", "--impls", "jax", "--policies", str(folder), "--out", str(tmp_path)])
  [row] = _load(tmp_path / "impl_quality_quick.json")["rows"]
  assert row["policy"] == str(folder) and row["impl"] == "jax" and row["physics"] == "native"
  assert row["episodes"] == 4 and row["horizon"] == 20 and 0.0 <= row["fraction_reaching_horizon"] <= 1.0


def test_a_victim_is_benchmarked_in_its_training_physics_unless_told_otherwise():
  assert victim_physics("ant") == policy_physics("ant") == "newton4"
  assert victim_physics("humanoid") == policy_physics("humanoid") == "brax"
  assert victim_physics("ant", "converged") == "converged"
  assert victim_physics("hopper") == policy_physics("hopper") == "native"  # a Brax robot's victim: its MJCF's solve
  assert victim_physics("humanoidstandup") == "brax"  # no shipped policy: the default setting
  env, _, description = victim("humanoidstandup", "newton4")
  assert env.physics.to_json() == get_physics("newton4").to_json() and description.startswith("untrained")


@pytest.mark.slow  # every contestant compiles its own search: `make race-quick` runs the same at toy sizes
def test_search_race_quick(tmp_path):
  from benchmarks import search_race

  # target 2 × unattacked: at T = 20 nothing falls, so only a loose target is reached (exercises the ratios).
  # engine_compacted is the engine contestant on the compacted evaluator (tests/test_compaction.py checks that
  # evaluator) and evosax_SNES / evosax_PSO run CMA-ES's path with another strategy
  # (tests/test_evosax_method.py checks them); leaving them out here saves CI compiles.
  raced = [name for name in search_race.CONTESTANTS if name not in ("engine_compacted", "evosax_SNES", "evosax_PSO")]
  search_race.main(["--quick", "--target", "2", "--out", str(tmp_path), "--contestants", ",".join(raced)])
  result = _load(tmp_path / "search_race_quick.json")
  assert result["config"]["physics"] == policy_physics("ant")  # the shipped victim's training physics
  assert (tmp_path / "search_race_quick.png").stat().st_size > 0
  held_out = result["held_out"]
  assert held_out["rollouts"] == result["config"]["held_out"] and held_out["candidates"] == len(held_out["deltas"])
  assert held_out["returns"][0] == held_out["unattacked_return"] and not any(held_out["deltas"][0])
  contestants = result["contestants"]
  assert list(contestants) == raced
  for name, contestant in contestants.items():
    assert contestant["config"] == result["config"], name
    curve = contestant["curve"]
    assert curve, name
    seconds = [point["seconds"] for point in curve]
    assert seconds == sorted(seconds) and seconds[0] > 0, name
    for point in curve:
      assert 0 < point["search_seconds"] <= point["seconds"], name
      # Every contestant's δ was scored in the one held-out batch (same rollouts for all).
      assert point["best_delta"] == pytest.approx(held_out["deltas"][point["held_out_index"]], abs=1e-6)
      assert point["held_out_return"] == held_out["returns"][point["held_out_index"]]
    assert contestant["time_to_target"]["seconds"] == seconds[0], name
  engine, one_core = contestants["engine"]["curve"], contestants["one_core"]["curve"]
  assert [p["best_delta"] for p in one_core] == [p["best_delta"] for p in engine]  # extrapolated, not searched
  assert contestants["evosax"]["setup_s"] > 0
  assert result["target_fractions"] == [0.5, 0.4, 0.35, 0.3] and "fraction" in result["headline"]  # None: at
  # T = 20 nothing falls, so no contestant gets below half the unattacked return
  assert "Headline: " in (tmp_path / "search_race_quick.md").read_text()
  race = contestants["de_race"]  # M = 4: 2 rollouts for every pair, 2 more for a tier of 1 or 4 (or none)
  steps = np.diff(race["rollouts"], prepend=0)
  assert race["method"] == "de-race" and set(steps) <= {2 * 4 * 2, 2 * (4 * 2 + 1 * 2), 2 * 4 * 4}


def test_side_by_side_compares_steady_rates_and_wall_clock(tmp_path):
  from benchmarks import side_by_side

  def policy(name, seconds, device):  # evaluations every 10M steps, the first one after 20 s of compilation
    folder = tmp_path / name
    folder.mkdir()
    evaluations = [{"phase": "brax", "step": 10_000_000 * i, "elapsed_s": 20.0 + seconds * i} for i in range(4)]
    evaluations.append({"phase": "finetune-newton4", "step": 40_000_000, "elapsed_s": 999.0})  # not this phase
    (folder / "metadata.json").write_text(json.dumps({
        "physics": "brax", "ppo_config": {"num_timesteps": 30_000_000, "num_envs": 4096},
        "device": {"kind": "cpu"}, "training_run": {"device_kind": device}, "evaluations": evaluations}))
    return str(folder)

  side_by_side.main(["--alone", policy("alone", 10.0, "H100"), "--together", policy("a", 20.0, "H100"),
                     policy("b", 25.0, "H100"), "--out", str(tmp_path / "out")])
  result = _load(tmp_path / "out" / "side_by_side.json")
  summary = result["summary"]
  assert result["alone"]["steady_env_steps_per_s"] == pytest.approx(1e6)  # 20M steps in 20 s
  assert summary["together_aggregate_steady_env_steps_per_s"] == pytest.approx(0.5e6 + 0.4e6)
  assert summary["together_wall_clock_s"] == 95.0 and summary["one_after_another_wall_clock_s"] == 100.0
  assert [t["device_kind"] for t in result["together"]] == ["H100", "H100"]
