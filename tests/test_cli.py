"""The CLI: help, a tiny real run, and bad input that exits non-zero and leaves files untouched."""

import json
import os
import signal
import subprocess
import sys
import time

import jax
import pytest

from mjx_attack.run import main

TINY = ["--population", "3", "--rollouts", "2", "--horizon", "10", "--chunk", "1"]


def test_help(capsys):
  with pytest.raises(SystemExit) as exit_info:
    main(["--help"])
  assert exit_info.value.code == 0
  assert "--epsilon" in capsys.readouterr().out


def test_cli_prints_nothing_about_mjx_optional_warp_backend():
  """mujoco-mjx prints two 'Failed to import warp' lines when Warp is absent; the package keeps them out."""
  shown = subprocess.run([sys.executable, "-m", "mjx_attack.run", "--help"], capture_output=True, text=True,
                         check=True, env={**os.environ, "JAX_PLATFORMS": "cpu"})
  assert "--epsilon" in shown.stdout
  assert "Failed to import" not in shown.stdout + shown.stderr


@pytest.mark.parametrize("argv,message", [
    (["--epsilon", "-0.1"], "--epsilon must be a finite number >= 0"),
    (["--epsilon", "nan"], "--epsilon must be a finite number >= 0"),
    (["--population", "2"], "population too small"),
    (["--rollouts", "0"], "--rollouts must be >= 1"),
    (["--horizon", "0"], "--horizon must be >= 1"),
    (["--generations", "0"], "--generations must be >= 1"),
    (["--seconds", "-5"], "--seconds must be > 0"),
    (["--env", "swimmer"], "unknown env 'swimmer'"),
    (["--method", "cma"], "unknown method 'cma'"),
    (["--policy", "/no/such/checkpoint"], "policy checkpoint not found"),
    (["--env", "humanoid", "--policy", "ant"], "but the env has 244 and 17"),
    (["--resume"], "--resume: nothing in"),
])
def test_bad_arguments_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, argv, message):
  out = tmp_path / "out"
  assert main([*argv, "--out", str(out)]) == 2
  error = capsys.readouterr().err.strip()
  assert message in error and "\n" not in error
  assert not out.exists()  # a refused input creates no folder, even one found wrong after --out was chosen


def test_existing_results_and_unwritable_out_are_refused(tmp_path, capsys):
  out = tmp_path / "out"
  out.mkdir()
  (out / "result.json").write_text('{"keep": true}')
  assert main(["--out", str(out)]) == 2
  assert "or --overwrite to replace it" in capsys.readouterr().err
  assert json.loads((out / "result.json").read_text()) == {"keep": True}
  a_file = tmp_path / "file"
  a_file.write_text("")
  assert main(["--out", str(a_file)]) == 2
  assert "not a folder" in capsys.readouterr().err
  read_only = tmp_path / "ro"
  read_only.mkdir(mode=0o500)
  if os.geteuid() != 0:  # root can write anywhere
    assert main(["--out", str(read_only / "x")]) == 2


def test_cpu_default_attack_lowers_the_shipped_ant_return(tmp_path, capsys, optimized_compiles):
  """The CPU default (`make demo`'s sizes: DE, NP = 8, M = 8, T = 300, 64 fresh rollouts) with 2 generations.

  Compiled optimized: its run dominates (unoptimized, a cold run took 370 s instead of 224 s)."""
  import numpy as np
  from scipy import stats

  out = tmp_path / "run"
  assert main(["--generations", "2", "--out", str(out)]) == 0
  result = json.loads((out / "result.json").read_text())
  spec = result["spec"]
  assert result["status"] == "complete" and spec["search"]["method"] == "de"
  assert spec["preset"] == "cpu"  # 'auto' on a CPU backend
  assert (spec["search"]["population_size"], spec["evaluator"]["rollouts"], spec["evaluator"]["horizon"]) == (8, 8, 300)
  assert set(result["best_delta"]) == {"hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3"}
  assert max(abs(v) for v in result["best_delta"].values()) <= 0.5
  assert len(result["history"]["best_fitness"]) == 2
  assert {"versions", "device", "commit", "cpu"} <= set(result)
  assert result["cpu"]["cores"] >= 1 and result["cpu"]["model"]  # CPU digits can differ by host: which one ran
  assert result["rescore"]["attacked"]["num_diverged"] == 0
  # The found δ lowers the mean return on fresh rollouts the search never saw, against δ = 0 on the same.
  assert result["fitness"]["rescored_attacked"] < result["fitness"]["rescored_baseline"], result["fitness"]
  assert (out / "history.png").stat().st_size > 0
  # The drop's paired t-test, recorded and printed, is scipy's on the same per-rollout returns.
  rescore = result["rescore"]
  test = rescore["paired_test"]
  expected = stats.ttest_rel(rescore["baseline"]["returns"], rescore["attacked"]["returns"])
  assert test["num_rollouts"] == 64 and test["df"] == 63
  assert abs(test["p_value"] - expected.pvalue) <= 1e-6 * expected.pvalue
  r0, r_delta = np.mean(rescore["baseline"]["returns"]), np.mean(rescore["attacked"]["returns"])
  assert test["direction"] == "fell" and abs(test["relative_drop"] - (r0 - r_delta) / abs(r0)) < 1e-6
  assert (f"on 64 fresh rollouts the mean return dropped by {100 * (r0 - r_delta) / abs(r0):.1f} % "
          f"({r0:.2f} → {r_delta:.2f}, paired t-test p = ") in capsys.readouterr().out


def _cli(*argv):
  return [sys.executable, "-W", "ignore", "-m", "mjx_attack.run", *TINY, *argv]


@pytest.mark.slow
def test_killed_search_resumes_to_the_uninterrupted_result(tmp_path):
  """A real SIGINT to a real process, a resume, and the same answer as a run never stopped."""
  # 40 one-generation chunks, each checkpointed (~0.1 s apiece): long enough that the signal, sent once
  # generation 2 is saved, lands mid-run even with a warm compilation cache (6 raced to the end).
  args = ["--generations", "40", "--seed", "3"]
  reference, interrupted = tmp_path / "reference", tmp_path / "interrupted"
  subprocess.run(_cli(*args, "--out", str(reference)), check=True, capture_output=True)

  process = subprocess.Popen(_cli(*args, "--out", str(interrupted)), stderr=subprocess.PIPE)
  marker = interrupted / "checkpoint" / "search.json"
  while not (marker.exists() and json.loads(marker.read_text())["generation"] >= 2):
    assert process.poll() is None, process.stderr.read().decode()[-2000:]
    time.sleep(0.2)
  process.send_signal(signal.SIGINT)
  assert process.wait(timeout=300) == 130
  partial = json.loads((interrupted / "result.json").read_text())
  assert partial["status"] == "interrupted" and len(partial["history"]["best_fitness"]) < 40

  subprocess.run(_cli(*args, "--out", str(interrupted), "--resume"), check=True, capture_output=True)
  resumed = json.loads((interrupted / "result.json").read_text())
  expected = json.loads((reference / "result.json").read_text())
  assert resumed["status"] == "complete"
  assert resumed["best_delta"] == expected["best_delta"]
  assert resumed["fitness"] == expected["fitness"]
  assert resumed["history"]["best_fitness"] == expected["history"]["best_fitness"]


def test_hopper_attack_end_to_end_with_an_untrained_checkpoint(tmp_path, capsys, monkeypatch):
  """Brax's Hopper, a tiny untrained PPO checkpoint in Brax's format given by a relative path, and the new
  flags, through the CLI."""
  from mjx_attack.envs import make_env
  from mjx_attack.policies import save_random_checkpoint
  from mjx_attack.results import TOP_LEVEL_KEYS

  save_random_checkpoint(tmp_path / "policy", jax.random.PRNGKey(0), make_env("hopper"), (8, 8), (8,))
  monkeypatch.chdir(tmp_path)
  out = tmp_path / "hopper"
  argv = ["--env", "hopper", "--policy", "policy", "--physics", "native", "--population", "4", "--rollouts", "2",
          "--horizon", "5", "--generations", "1", "--chunk", "1", "--cr", "0.9", "--f-min", "0.4", "--f-max", "0.8",
          "--de-base", "population_best", "--rollout-chunk", "4", "--epsilon", "0.3", "--out", str(out)]
  assert main(argv) == 0
  assert "wrote" in capsys.readouterr().out
  result = json.loads((out / "result.json").read_text())
  assert set(result) == set(TOP_LEVEL_KEYS) and result["schema_version"] == 5
  assert result["physics"]["name"] == "native" and result["physics"]["ls_iterations"] == 50  # hopper.xml's own
  spec = result["spec"]
  assert (spec["victim"]["physics"], spec["search"]["crossover_rate"], spec["search"]["f_low"], spec["search"]["f_high"],
          spec["search"]["base"], spec["evaluator"]["rollout_chunk"], spec["evaluator"]["compaction"]) == (
              "native", 0.9, 0.4, 0.8, "population_best", 4, None)
  assert result["actuators"] == ["thigh_joint", "leg_joint", "foot_joint"]
  assert result["policy"]["algorithm"] == "ppo" and result["policy"]["trained_physics"] is None
  assert spec["victim"]["policy"] == str((tmp_path / "policy").resolve())  # absolute, whatever the cwd
  assert max(abs(v) for v in result["best_delta"].values()) <= 0.3
  assert len(result["history"]["best_fitness"]) == 1 and result["history"]["env_steps"] == [8 * 2 * 5]
  assert len(result["final_population"]) == 4 and result["video"] is None
  baseline = result["rescore"]["baseline"]
  assert set(baseline["reward_terms"]) == {"reward_forward", "reward_ctrl", "reward_survive", "reward_ctrl_applied"}
  assert baseline["mean_forward_speed_m_per_s"] is not None  # hopper reports x_velocity
  terms = sum(baseline["reward_terms"][name] for name in ("reward_forward", "reward_ctrl", "reward_survive"))
  assert abs(terms - baseline["mean_return"]) < 1e-4 * max(1.0, abs(baseline["mean_return"]))


@pytest.mark.parametrize("baseline,attacked,said", [
    ([-10.0, -10.92], [-11.5, -12.46], "dropped by 14.5 % (-10.46 → -11.98, paired t-test p = "),
    ([-11.5, -12.46], [-10.0, -10.92], "rose by 12.7 % (-11.98 → -10.46, paired t-test p = "),
    ([99.0, 101.0], [84.0, 87.0], "dropped by 14.5 % (100.00 → 85.50, paired t-test p = "),
    ([84.0, 87.0], [99.0, 101.0], "rose by 17.0 % (85.50 → 100.00, paired t-test p = "),
], ids=["negative-fell", "negative-rose", "positive-fell", "positive-rose"])
def test_summary_line_says_whether_the_return_fell_or_rose(tmp_path, baseline, attacked, said):
  """Returns of either sign: the printed line has the sign of R0 − Rδ (the return fell from −10.46 to −11.98:
  'dropped by 14.5 %'), with scipy's paired p."""
  import numpy as np
  from scipy import stats

  from mjx_attack.run import summary_line
  from mjx_attack.stats import paired_t_test

  falls = {"baseline": {"fall_rate": 0.0625}, "attacked": {"fall_rate": 0.109375}}
  result = {"status": "complete", "fitness": {"search_best": -20.0, "rescored_attacked": float(np.mean(attacked)),
                                               "rescored_baseline": float(np.mean(baseline))},
            "rescore": {"num_rollouts": 2, "paired_test": paired_t_test(baseline, attacked), **falls}}
  line = summary_line(result, tmp_path)
  p = stats.ttest_rel(baseline, attacked).pvalue
  assert f"on 2 fresh rollouts the mean return {said}{p:.2g}) against δ = 0;" in line, line
  assert "; episodes ending in a fall 6.2 % → 10.9 %;" in line and " fell" not in line  # falls are the robots'
  diverged = {**result, "fitness": {**result["fitness"], "rescored_attacked": None},
              "rescore": {"num_rollouts": 2, "paired_test": paired_t_test(baseline, [np.nan, 1.0]), **falls}}
  assert "fresh rollouts n/a (diverged) vs " in summary_line(diverged, tmp_path)
  interrupted = {**result, "status": "interrupted", "rescore": None}
  assert summary_line(interrupted, tmp_path) == (f"interrupted: best δ scores -20.00 in search; not re-scored yet; "
                                                 f"wrote {tmp_path}/result.json")


# Keys written but not yet documented in mjx_attack/results.py (none: the schema test below must see them all).
PENDING_IN_RESULTS_SCHEMA: set[str] = set()


def test_result_schema_documents_every_key():
  import dataclasses

  from mjx_attack import results, spec

  documented = results.__doc__
  assert f"version {results.SCHEMA_VERSION}" in documented
  missing = [key for key in results.TOP_LEVEL_KEYS if f"``{key}``" not in documented]
  for part in (spec.AttackSpec, spec.VictimSpec, spec.EvaluatorSpec):
    missing += [f"spec.{field.name}" for field in dataclasses.fields(part) if field.name not in documented]
  missing += ["rescore.paired_test"] if "paired_test" not in documented else []
  assert not set(missing) - PENDING_IN_RESULTS_SCHEMA, missing


def _spec(argv):
  from mjx_attack.run import build_parser, spec_from_args

  return spec_from_args(build_parser().parse_args(argv))


def test_auto_preset_is_cpu_on_a_cpu_and_the_papers_on_a_gpu(monkeypatch):
  from mjx_attack.presets import PRESETS

  spec = _spec([])
  cpu = PRESETS["cpu"].attack
  assert spec.preset == "cpu" and spec.rescore_rollouts == cpu.rescore_rollouts == 64
  assert _spec(["--rollouts", "5"]).rescore_rollouts == 5  # an M of one's own: re-scored on as many
  assert (spec.search.population_size, spec.evaluator.rollouts, spec.evaluator.horizon, spec.generations,
          spec.chunk) == (cpu.population, cpu.rollouts, cpu.horizon, cpu.generations, cpu.chunk)
  paper = _spec(["--preset", "paper"])
  assert paper.search.population_size == 120 and paper.preset == "paper"
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  on_gpu = _spec(["--env", "humanoid", "--impl", "jax"])
  assert (on_gpu.preset, on_gpu.search.population_size, on_gpu.evaluator.rollouts, on_gpu.evaluator.horizon,
          on_gpu.generations, on_gpu.rescore_rollouts) == ("paper", 255, 100, 1000, 30, 1000)
  assert _spec(["--preset", "cpu", "--impl", "jax"]).preset == "cpu"  # an explicit preset is kept on a GPU


def test_compaction_modes_resolve_to_spec_fields():
  from mjx_attack.compaction import Compaction, measured_crossover

  off, on = _spec([]).evaluator, _spec(["--compaction"]).evaluator
  assert (off.compaction, off.compaction_threshold) == (None, None)
  assert (on.compaction, on.compaction_threshold) == (Compaction(50, 3), None)
  auto = _spec(["--compaction", "auto", "--compaction-levels", "2"]).evaluator
  assert auto.compaction == Compaction(50, 2) and auto.compaction_threshold == measured_crossover().living_fraction
  assert _spec(["--compaction", "auto", "--compaction-threshold", "0.4"]).evaluator.compaction_threshold == 0.4


def test_the_spec_round_trips_through_json_and_keys_the_checkpoint():
  from mjx_attack.spec import from_json

  spec = _spec(["--compaction", "auto", "--video", "--video-seed", "3", "--method", "de", "--cr", "0.5"])
  assert from_json(spec.to_json()) == spec
  identity = spec.search_identity()
  assert "chunk" in identity  # automatic compaction picks its evaluator per chunk
  assert "generations" not in identity and "video" not in identity and "rescore_rollouts" not in identity
  assert "chunk" not in _spec([]).search_identity()


def test_distributed_initializes_jax_before_anything_else(tmp_path, capsys, monkeypatch):
  calls = []

  def initialize(**kwargs):
    calls.append(kwargs)

  monkeypatch.setattr(jax.distributed, "initialize", initialize)
  # Bad input is found after the initialization: it did run first, with the flags given.
  assert main(["--distributed", "--coordinator-address", "10.0.0.1:1234", "--num-processes", "2", "--process-id",
               "0", "--epsilon", "-1", "--out", str(tmp_path / "out")]) == 2
  assert calls == [{"coordinator_address": "10.0.0.1:1234", "num_processes": 2, "process_id": 0}]
  assert "--epsilon must be" in capsys.readouterr().err

  def fails(**kwargs):
    raise RuntimeError("no cluster found\nsecond line")

  monkeypatch.setattr(jax.distributed, "initialize", fails)
  assert main(["--distributed", "--out", str(tmp_path / "out")]) == 2
  assert capsys.readouterr().err.strip() == (
      "error: --distributed: jax.distributed.initialize() failed: RuntimeError: no cluster found")
  assert main(["--process-id", "1", "--out", str(tmp_path / "out")]) == 2
  assert "--process-id applies with --distributed only" in capsys.readouterr().err
  assert not (tmp_path / "out" / "result.json").exists()


def test_compilation_cache_is_on_by_default_and_configurable(tmp_path, monkeypatch):
  from mjx_attack import cache

  chosen = []
  monkeypatch.setattr(cache, "enable_compilation_cache", lambda path=None: chosen.append(path))
  monkeypatch.delenv(cache.ENV_VAR, raising=False)
  bad = ["--epsilon", "-1", "--out", str(tmp_path / "out")]  # the cache is set up before input is checked
  assert main(["--cache-dir", str(tmp_path / "cache"), *bad]) == 2
  assert main(["--cache-dir", "off", *bad]) == 2
  monkeypatch.setenv(cache.ENV_VAR, str(tmp_path / "from-env"))
  assert main(bad) == 2  # no flag: cache.py reads $MJX_ATTACK_CACHE (else ~/.cache/mjx_attack/jax)
  assert chosen == [str(tmp_path / "cache"), "off", None]
  monkeypatch.delenv(cache.ENV_VAR)
  saved = jax.config.jax_compilation_cache_dir
  try:
    for host_choice, expected in ((str(tmp_path / "host"), []), (None, [None])):
      jax.config.update("jax_compilation_cache_dir", host_choice)
      chosen.clear()
      # Neither flag nor variable: a folder the host program (this test suite) gave JAX is kept; with none,
      # the cache goes on in cache.py's default folder.
      assert main(bad) == 2 and chosen == expected
  finally:
    jax.config.update("jax_compilation_cache_dir", saved)


def test_failed_video_keeps_the_result_and_exits_1(tmp_path, capsys, monkeypatch):
  from mjx_attack import video

  def no_gl(*args, **kwargs):
    raise RuntimeError("no headless OpenGL backend renders here")

  monkeypatch.setattr(video, "write_attack_video", no_gl)
  out = tmp_path / "run"
  assert main([*TINY, "--epsilon", "10", "--generations", "1", "--video", "--out", str(out)]) == 1
  errors = capsys.readouterr().err.strip().splitlines()
  assert [line for line in errors if line.startswith("error: ")] == [
      "error: video not written: RuntimeError: no headless OpenGL backend renders here"]
  result = json.loads((out / "result.json").read_text())
  assert result["status"] == "complete" and result["video"] == {
      "error": "RuntimeError: no headless OpenGL backend renders here"}
  assert result["spec"]["video"] == {"seed": 0, "horizon": 300}


@pytest.mark.slow  # the video itself: tests/test_video.py; the flag's failure path: test_failed_video_keeps_the_result…
def test_video_flag_writes_the_attack_video(tmp_path, capsys):
  from mjx_attack import rendering

  try:
    rendering.select_gl_backend()
  except RuntimeError as error:
    pytest.skip(f"no headless OpenGL backend renders on this machine: {error}")
  out = tmp_path / "run"
  assert main([*TINY, "--epsilon", "10", "--generations", "1", "--video", "--video-horizon", "4", "--video-seed", "3",
               "--out", str(out)]) == 0
  result = json.loads((out / "result.json").read_text())
  video = result["video"]
  assert video["path"] in (str(out / "attack.mp4"), str(out / "attack.gif")) and os.path.getsize(video["path"]) > 0
  assert (video["horizon"], video["seed"], video["env"]) == (4, 3, "ant")
  assert video["delta"] == list(result["best_delta"].values())  # the attack the search found
  assert f"wrote {video['path']}" in capsys.readouterr().out
  # Extended without --video, the run keeps the video it has: a resume never writes less than the folder had,
  # and says it wrote only what it wrote.
  assert main([*TINY, "--epsilon", "10", "--generations", "2", "--out", str(out), "--resume"]) == 0
  extended = json.loads((out / "result.json").read_text())
  assert len(extended["history"]["generation"]) == 2 and extended["video"] == {**video, "from_earlier_run": True}
  assert "attack.mp4" not in capsys.readouterr().out


def test_a_second_run_into_the_same_folder_replaces_the_first_with_overwrite(tmp_path, capsys):
  """`make demo` twice in a row: the second run must not fail on the first one's result and checkpoint."""
  out = tmp_path / "demo"
  # test_failed_video's search and re-score (the video aside), compiled before this runs: cached already
  argv = [*TINY, "--epsilon", "10", "--generations", "1", "--out", str(out), "--overwrite"]
  assert main(argv) == 0
  first = json.loads((out / "result.json").read_text())["created"]
  assert main(argv) == 0
  assert json.loads((out / "result.json").read_text())["created"] >= first
  assert capsys.readouterr().out.count("complete (newton4 physics, MJX jax): ") == 2


def test_impl_warp_on_a_device_warp_does_not_run_on_exits_2(tmp_path, capsys, monkeypatch):
  monkeypatch.setattr(jax, "default_backend", lambda: "tpu")
  out = tmp_path / "out"
  assert main(["--impl", "warp", "--out", str(out)]) == 2
  error = capsys.readouterr().err.strip()
  assert "runs on a CUDA GPU or the CPU, not on JAX's 'tpu' backend" in error and "\n" not in error
  assert not out.exists()


def test_impl_warp_without_warp_lang_exits_2_naming_the_install(tmp_path, capsys, monkeypatch):
  from mjx_attack import physics

  monkeypatch.setattr(physics, "warp_installed", lambda: False)
  out = tmp_path / "out"
  assert main(["--impl", "warp", "--out", str(out)]) == 2
  error = capsys.readouterr().err.strip()
  assert "warp-lang" in error and "pip install -e '.[warp]'" in error and "\n" not in error
  assert not out.exists()


@pytest.mark.skipif(not __import__("mjx_attack.physics").physics.warp_installed(), reason="warp-lang not installed")
def test_attack_end_to_end_in_mujoco_warp(tmp_path, capsys):
  """A tiny attack of the shipped Ant stepped by MuJoCo Warp (on the CPU here): the result says which ran."""
  out = tmp_path / "out"
  assert main([*TINY, "--impl", "warp", "--generations", "1", "--rescore-rollouts", "2", "--out", str(out)]) == 0
  result = json.loads((out / "result.json").read_text())
  assert result["spec"]["victim"]["impl"] == "warp" and result["physics"]["impl"] == "warp"
  assert result["physics"]["name"] == "newton4"  # the shipped Ant's training physics
  assert result["fitness"]["rescored_baseline"] is not None
  assert "MJX warp" in capsys.readouterr().out
