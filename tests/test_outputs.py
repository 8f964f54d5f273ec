"""What the CLIs say and leave: one-line argparse errors, a refused folder of any earlier work, --overwrite that
leaves nothing of the old job, p-values that underflow, figures that hold their titles, a function policy
attacked through ``main(argv, policy=fn)``."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mjx_attack import cli
from mjx_attack.stats import format_p, paired_t_test

CLIS = {"run": "mjx_attack.run", "audit": "mjx_attack.audit.__main__", "harden": "mjx_attack.harden.__main__",
        "reproduce": "mjx_attack.reproduce.__main__", "train": "mjx_attack.train.__main__"}


def _main(name: str):
  import importlib

  module = importlib.import_module(CLIS[name])
  return module.main


@pytest.mark.parametrize("name,argv,message", [
    ("run", ["--epsilon", "abc"], "python -m mjx_attack.run: error: argument --epsilon: invalid float value: 'abc'"),
    ("run", ["--no-such-flag"], "python -m mjx_attack.run: error: unrecognized arguments: --no-such-flag"),
    ("audit", [], "python -m mjx_attack.audit: error: the following arguments are required: --env"),
    ("harden", ["--preset", "huge"], "python -m mjx_attack.harden: error: argument --preset: invalid choice"),
    ("reproduce", [], "python -m mjx_attack.reproduce: error: the following arguments are required: command"),
    ("reproduce", ["run", "--env", "cart"], "python -m mjx_attack.reproduce run: error: argument --env: invalid"),
    ("train", ["--steps", "x"], "python -m mjx_attack.train: error: "),
])
def test_argparse_errors_are_one_line_with_exit_2(capsys, name, argv, message):
  with pytest.raises(SystemExit) as exit_info:
    _main(name)(argv)
  error = capsys.readouterr().err
  assert exit_info.value.code == cli.BAD_INPUT and error.startswith(message), error
  assert error.count("\n") == 1 and "usage:" not in error


@pytest.mark.parametrize("entry,words", [
    ("result.json", "an attack's result"), ("checkpoint/search.json", "an interrupted attack's search checkpoint"),
    ("audit.json", "an audit"), ("checkpoints/sweep/search.json", "an interrupted audit's sweep checkpoint"),
    ("harden.json", "a hardening run"), ("ant.json", "a reproduction"),
    ("humanoid/checkpoints/sweep-p0-s0/search.json", "an interrupted reproduction's units"),
])
@pytest.mark.parametrize("command", ["run", "audit", "harden", "reproduce"])
def test_every_cli_refuses_any_earlier_work_in_one_line_and_touches_nothing(tmp_path, capsys, command, entry, words):
  out = tmp_path / "out"
  (out / entry).parent.mkdir(parents=True, exist_ok=True)
  (out / entry).write_text("{}")
  argv = {"run": ["--out", str(out)], "audit": ["--env", "ant", "--out", str(out)],
          "harden": ["--out", str(out)], "reproduce": ["run", "--out", str(out)]}[command]
  assert _main(command)(argv) == cli.BAD_INPUT
  error = capsys.readouterr().err.strip()
  assert "\n" not in error and f"--out {out} holds {words} (" in error and "pass --resume to continue it" in error
  assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [entry]


def test_resume_refuses_another_commands_work(tmp_path):
  out = tmp_path / "out"
  out.mkdir()
  (out / "audit.json").write_text("{}")
  with pytest.raises(cli.UsageError, match="holds an audit .audit.json., not an attack"):
    cli.check_folder(out, command="run", resume=True, overwrite=False)


def test_overwrite_leaves_nothing_of_the_old_job_and_nothing_else_is_touched(tmp_path):
  out = tmp_path / "out"
  old = ["audit.json", "report.md", "ant_sweep.png", "ant_epsilon_boxplot.png", "checkpoints/sweep/search.json",
         "result.json", "checkpoint/rescore.npz", "history.png", "attack.mp4"]
  for name in old + ["notes.txt", "data/mine.csv", "my_plot.png"]:
    (out / name).parent.mkdir(parents=True, exist_ok=True)
    (out / name).write_text("old")
  cli.check_folder(out, command="audit", resume=False, overwrite=True)
  cli.create_folder(out, overwrite=True)
  assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [
      "data/mine.csv", "my_plot.png", "notes.txt"]


def test_p_values_that_underflow_are_said_as_below_the_floor():
  baseline, attacked = np.linspace(1000.0, 1001.0, 200), np.linspace(1000.0, 1001.0, 200) - 500.0
  attacked = attacked + np.sin(np.arange(200)) * 1e-3  # a drop far beyond what a double's p-value can show
  test = paired_t_test(baseline, attacked)
  assert test["p_value"] == 0.0 and format_p(test["p_value"]) == "p < 1e-300"
  assert [format_p(p) for p in (5e-324, 1e-300, 3.2e-5, 0.5, None)] == ["p < 1e-300", "p = 1.0e-300", "p = 3.2e-05",
                                                                        "p = 0.5", "p n/a"]


def test_the_sweep_figure_holds_its_title(tmp_path):
  """One policy seed: a 4.2-inch-wide figure whose title is longer; nothing may touch the image's border."""
  import matplotlib.image

  from mjx_attack.experiments import figures

  history = {"generation": [1, 2, 3], "best_fitness": np.linspace(0, -1, 15).reshape(3, 5).tolist()}
  result = {"env": "halfcheetah", "epsilons": [0.1, 0.2, 0.3, 0.4, 0.5],
            "policies": {"0": {"sweeps": {"0": {"history": history}}}}}
  image = matplotlib.image.imread(figures.sweep_curves(result, tmp_path))[..., :3]
  border = np.concatenate([image[0], image[-1], image[:, 0], image[:, -1]])
  assert np.all(border > 0.99), "something is drawn over the image's edge (a title cut off)"


def test_a_registered_robot_with_a_function_policy_runs_from_the_cli(tmp_path, capsys):
  """The README's Cart and its policy function, through ``main(argv, policy=fn)``; its return on the fresh
  rollouts of the re-score against a plain Python loop from the same reset keys."""
  import cart_robot
  import jax
  import jax.numpy as jnp

  from mjx_attack.job import RESCORE_STREAM
  from mjx_attack.run import main

  out = tmp_path / "cart"
  argv = ["--env", "cart", "--population", "3", "--rollouts", "2", "--horizon", "40", "--generations", "2",
          "--chunk", "1", "--rescore-rollouts", "5", "--quiet", "--out", str(out)]
  assert main(argv, policy=cart_robot.policy) == cli.DONE
  printed = capsys.readouterr()
  assert printed.err == "" and printed.out.startswith("complete: best δ scores")  # --quiet: the outcome only
  result = json.loads((out / "result.json").read_text())
  assert result["spec"]["victim"]["policy"] == "cart_robot:policy" and result["policy"]["algorithm"] == "function"
  env, delta = cart_robot.Cart(), np.asarray(list(result["best_delta"].values()), np.float32)
  keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(0), RESCORE_STREAM), 5)
  for m, key in enumerate(keys):
    state, total = env.reset(key), 0.0
    for _ in range(40):
      action = cart_robot.policy(state.obs)
      state = env.step(state, action + jnp.asarray(delta) * action)
      total += float(state.reward)
      if float(state.done):
        break
    np.testing.assert_allclose(result["rescore"]["attacked"]["returns"][m], total, rtol=1e-5)
  assert main(argv, policy=cart_robot.policy) == cli.BAD_INPUT  # its folder now holds a result
  assert main([*argv[:-3], "--policy", "cart", "--out", str(tmp_path / "x")], policy=cart_robot.policy) == 2
  assert "exclude each other" in capsys.readouterr().err


def test_policy_module_function_that_cannot_be_imported_is_one_line(tmp_path):
  shown = subprocess.run([sys.executable, "-m", "mjx_attack.run", "--env", "cart", "--policy", "no_such_module:f",
                          "--out", str(tmp_path / "x")], capture_output=True, text=True, check=False)
  assert shown.returncode == 2 and shown.stderr.strip().count("\n") == 0, shown.stderr
  assert "--policy no_such_module:f: cannot import no_such_module" in shown.stderr


def test_a_rescore_in_pieces_is_the_whole_rescore_and_a_stopped_one_continues_to_it(tmp_path):
  """Pieces of 3 of 8 rollouts against one evaluate_perturbations call over all 8 (the same starts); a piece
  stop, then a second call that continues from the saved rollouts, gives the uninterrupted pieces exactly."""
  import cart_robot
  import jax

  from mjx_attack import job
  from mjx_attack.evaluate import evaluate_perturbations
  from mjx_attack.policies import load_policy
  from mjx_attack.spec import VictimSpec

  env = cart_robot.Cart()
  victim = job.Victim(VictimSpec("cart", "cart_robot:policy", "brax", "jax"), env, load_policy(cart_robot.policy, env))
  deltas, key = np.array([[0.4, -0.3], [0.0, 0.0]]), jax.random.PRNGKey(5)
  sizes = {"num_rollouts": 8, "horizon": 30, "key": key, "rollouts_per_chunk": 3}
  whole = evaluate_perturbations(key, env, victim.loaded.policy, deltas, num_rollouts=8, horizon=30)
  pieces = job.rescore_in_chunks(victim, deltas, **sizes)
  np.testing.assert_allclose(pieces.returns, whole.returns, rtol=1e-6)
  np.testing.assert_array_equal(pieces.lengths, whole.lengths)
  np.testing.assert_allclose(pieces.mean_return, whole.mean_return, rtol=1e-6)
  polls = []
  stopped = job.rescore_in_chunks(victim, deltas, **sizes, folder=tmp_path, identity={"run": 1},
                                  should_stop=lambda: polls.append(1) or len(polls) > 1)
  assert stopped is None and (tmp_path / job.RESCORE_FILE).is_file()
  continued = job.rescore_in_chunks(victim, deltas, **sizes, folder=tmp_path, identity={"run": 1},
                                    on_chunk=polls.append)
  assert polls[-2:] == [6, 8]  # the first piece came from the file: two more were scored
  for name in ("returns", "lengths", "diverged", "fell", "mean_return"):
    np.testing.assert_array_equal(getattr(continued, name), getattr(pieces, name))
  other = job.rescore_in_chunks(victim, deltas, **sizes, folder=tmp_path, identity={"run": 2}, on_chunk=polls.append)
  assert polls[-3:] == [3, 6, 8]  # another job's saved rollouts are not used
  assert np.array_equal(other.returns, pieces.returns)


def test_a_video_stopped_before_it_starts_writes_nothing(tmp_path):
  from mjx_attack import job, rendering
  from mjx_attack.spec import VideoSpec, attack_spec

  try:
    rendering.select_gl_backend()
  except RuntimeError as error:
    pytest.skip(f"no headless OpenGL backend renders on this machine: {error}")
  victim = job.load_victim(attack_spec("ant", preset="cpu").victim)
  video = job.make_video(tmp_path / "attack.mp4", victim, np.zeros(8), VideoSpec(horizon=4), should_stop=lambda: True)
  assert video == {"skipped": job.VIDEO_INTERRUPTED} and list(tmp_path.iterdir()) == []
