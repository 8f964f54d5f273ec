"""Real signals to real CLI processes: the first stops at the next chunk of any phase and keeps what is done
(a partial result, a resumable folder), a second exits at once; every exit is one line, never a traceback.

The robot is the README's Cart (``tests/cart_robot.py``), given to the CLIs as ``--policy cart_robot:policy``:
no MJX compile, so a process takes seconds. The hardening and the reproduction are driven through their CLIs
with a stand-in for their long pipeline (what is tested is the CLI's signal handling, not PPO).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mjx_attack import cli

TESTS = Path(__file__).resolve().parent
CART = ["--env", "cart", "--policy", "cart_robot:policy"]
RUN = [*CART, "--population", "3", "--rollouts", "2", "--horizon", "50", "--chunk", "1", "--seed", "1"]
AUDIT = [*CART, "--preset", "cpu"]


def _environment() -> dict:
  return {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get(
      "PYTHONPATH", "")])}


def _start(args: list[str]) -> subprocess.Popen:
  return subprocess.Popen([sys.executable, "-W", "ignore", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, env=_environment(), cwd=TESTS.parent)


def _run(args: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
  return subprocess.run([sys.executable, "-W", "ignore", *args], check=False, capture_output=True, text=True,
                        env=_environment(), cwd=TESTS.parent, timeout=timeout)


def _wait_for(process: subprocess.Popen, marker: str, timeout: float = 300) -> list[str]:
  """The stderr lines up to the first that holds ``marker`` (the process still running)."""
  lines, deadline = [], time.monotonic() + timeout
  while time.monotonic() < deadline:
    line = process.stderr.readline()
    if not line:
      pytest.fail(f"the process ended before {marker!r}: {''.join(lines)[-3000:]}")
    lines.append(line)
    if marker in line:
      return lines
  pytest.fail(f"no {marker!r} within {timeout} s")


def _interrupt(process: subprocess.Popen, marker: str, signals=(signal.SIGINT,), timeout: float = 120):
  """Sends ``signals`` (20 ms apart: a signal still pending merges with a second of its kind) once ``marker``
  is on stderr; (exit code, stdout, stderr, seconds from the last signal to the exit)."""
  before = _wait_for(process, marker)
  for number in signals:
    process.send_signal(number)
    time.sleep(0.02)
  sent = time.monotonic()
  out, err = process.communicate(timeout=timeout)
  return process.returncode, out, "".join(before) + err, time.monotonic() - sent


def _assert_one_line_exit(code: int, err: str) -> None:
  assert code == cli.INTERRUPTED, err[-3000:]
  assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
  assert err.strip().splitlines()[-1].endswith(cli.RESUME_HINT), err[-3000:]


def _stable(result: dict) -> dict:
  """A result without what differs between runs (when, how long, where)."""
  return {key: value for key, value in result.items() if key not in ("timing", "created", "history", "host", "wall_s", "commit")}


# --------------------------------------------------------------------------- the stop flag itself


def test_a_second_signal_exits_at_once_even_inside_a_long_native_call():
  """The signals are read by a thread: while the main thread is in one long call into C (as in an XLA compile
  or run), the first is acknowledged and the second exits 130 with the hint, without waiting for the call."""
  script = ("import sys, numpy as np; from mjx_attack import cli\n"
            "with cli.StopFlag():\n"
            "  print('ready', file=sys.stderr, flush=True)\n"
            "  np.linalg.svd(np.random.default_rng(0).random((3000, 3000)))\n"
            "print('the call ended', flush=True)\n")
  process = _start(["-c", script])
  code, out, err, seconds = _interrupt(process, "ready", (signal.SIGINT, signal.SIGTERM))
  _assert_one_line_exit(code, err)
  assert ": stopping after this chunk" in err and " again: stopping now" in err
  assert "the call ended" not in out and seconds < 5


# --------------------------------------------------------------------------- run


def test_run_double_signal_exits_at_once_then_its_checkpoint_is_refused_then_resumed(tmp_path):
  out = tmp_path / "run"
  argv = ["-m", "mjx_attack.run", *RUN, "--generations", "60", "--out", str(out)]
  code, _, err, seconds = _interrupt(_start(argv), "generation 2/60", (signal.SIGINT, signal.SIGTERM))
  _assert_one_line_exit(code, err)
  assert seconds < 10 and (out / "checkpoint" / "search.json").is_file() and not (out / "result.json").exists()
  refused = _run(argv)
  assert refused.returncode == 2 and refused.stderr.strip().count("\n") == 0, refused.stderr
  assert "holds an interrupted attack's search checkpoint (checkpoint); pass --resume" in refused.stderr
  resumed = _run([*argv, "--resume"])
  assert resumed.returncode == 0, resumed.stderr[-3000:]
  result = json.loads((out / "result.json").read_text())
  assert result["status"] == "complete" and len(result["history"]["generation"]) == 60
  assert result["spec"]["victim"]["policy"] == "cart_robot:policy" and result["physics"] is None
  assert result["timing"]["total_s"] >= result["timing"]["search_s"] + result["timing"]["compile_s"]


@pytest.mark.slow
@pytest.mark.parametrize("phase,marker", [("search", "generation 1/"), ("re-score", "re-scored 6/")])
def test_run_stopped_in_any_phase_writes_a_partial_result_and_resumes_to_the_uninterrupted_one(tmp_path, phase,
                                                                                                 marker):
  argv = ["-m", "mjx_attack.run", *RUN, "--generations", "20", "--rescore-rollouts", "600"]
  reference = _run([*argv, "--out", str(tmp_path / "reference")])
  assert reference.returncode == 0, reference.stderr[-3000:]
  out = tmp_path / "stopped"
  code, stdout, err, seconds = _interrupt(_start([*argv, "--out", str(out)]), marker)
  _assert_one_line_exit(code, err)
  assert seconds < 10, f"the stop took {seconds:.1f} s"
  partial = json.loads((out / "result.json").read_text())
  assert partial["status"] == "interrupted" and partial["rescore"] is None
  assert stdout.startswith("interrupted") and "not re-scored yet" in stdout
  if phase == "search":
    assert 1 <= len(partial["history"]["generation"]) < 20
  else:
    assert len(partial["history"]["generation"]) == 20 and (out / "checkpoint" / "rescore.npz").is_file()
  resumed = _run([*argv, "--out", str(out), "--resume"])
  assert resumed.returncode == 0, resumed.stderr[-3000:]
  expected = json.loads((tmp_path / "reference" / "result.json").read_text())
  got = json.loads((out / "result.json").read_text())
  assert _stable(got) == _stable(expected)
  assert got["history"]["best_fitness"] == expected["history"]["best_fitness"]
  assert got["timing"]["total_s"] >= got["timing"]["this_run_s"] + partial["timing"]["this_run_s"] - 1e-6


# --------------------------------------------------------------------------- audit


@pytest.mark.slow
def test_audit_stopped_again_and_again_never_crashes_and_resumes_to_the_uninterrupted_audit(tmp_path):
  """Stops in the sweep's compile, its chunks and after it, each exit one line (no segfault), then a resume.
  A stop acts within a chunk once compiled; a signal in a compile waits for it (XLA's compile cannot be cut)."""
  reference = _run(["-m", "mjx_attack.audit", *AUDIT, "--out", str(tmp_path / "reference")])
  assert reference.returncode == 0, reference.stderr[-3000:]
  out = tmp_path / "stopped"
  argv = ["-m", "mjx_attack.audit", *AUDIT, "--out", str(out)]
  for attempt, marker in enumerate(("ε sweep", "generation ", "re-scoring", "joint attribution")):
    code, _, err, seconds = _interrupt(_start([*argv, *(["--resume"] if attempt else [])]), marker)
    _assert_one_line_exit(code, err)  # never 139 (the segfault) nor a traceback
    assert seconds < (10 if marker == "generation " else 120) and not (out / "audit.json").exists()
    assert (out / "checkpoints").is_dir() == (attempt > 0)  # stopped once compiled, the first did nothing
  refused = _run(argv)
  assert refused.returncode == 2 and "holds an interrupted audit's sweep checkpoint" in refused.stderr
  resumed = _run([*argv, "--resume"])
  assert resumed.returncode == 0, resumed.stderr[-3000:]
  got, expected = (json.loads((folder / "audit.json").read_text()) for folder in (out, tmp_path / "reference"))
  assert got["epsilon_summary"] == expected["epsilon_summary"]
  assert got["policies"]["0"]["attribution"] == {**expected["policies"]["0"]["attribution"],
                                                 "wall_s": got["policies"]["0"]["attribution"]["wall_s"]}
  assert not (out / "checkpoints").exists()


def test_audit_double_signal_exits_at_once_with_one_line(tmp_path):
  out = tmp_path / "audit"
  code, _, err, seconds = _interrupt(_start(["-m", "mjx_attack.audit", *AUDIT, "--out", str(out)]), "ε sweep",
                                     (signal.SIGTERM, signal.SIGTERM))
  _assert_one_line_exit(code, err)
  assert seconds < 10 and not (out / "audit.json").exists()


# --------------------------------------------------------------------------- harden and reproduce

# Each CLI with its long pipeline replaced by a loop that waits for the stop it is given.
HARDEN = """
import sys, time
from mjx_attack import cli
from mjx_attack.harden import pipeline
from mjx_attack.harden.__main__ import main

def waiting(plan, out, pacer, log):
  log("training…")
  while not pacer.stopped:
    time.sleep(0.05)
  return {"status": "paused", "next": "randomized-gains training"}

pipeline.run_pipeline = waiting
cli.exit_process(main(["--env", "ant", "--preset", "cpu", "--out", sys.argv[1]]))
"""
REPRODUCE = """
import sys, time
from mjx_attack import cli
from mjx_attack.reproduce import plan
from mjx_attack.reproduce.__main__ import main

def waiting(env_name, scale, out, *, policies, deadline, log, should_stop, impl=None):
  (out / env_name / "checkpoints").mkdir(parents=True, exist_ok=True)  # as the real one starts
  log("sweep-p0-s0: running")
  while not should_stop():
    time.sleep(0.05)
  return False

plan.run_robot = waiting
cli.exit_process(main(["run", "--env", "ant", "--preset", "cpu", "--out", sys.argv[1]]))
"""


@pytest.mark.parametrize("script,marker", [(HARDEN, "training…"), (REPRODUCE, "sweep-p0-s0: running")],
                         ids=["harden", "reproduce"])
# A second signal's exit at once is run's (test_run_double_signal_…); the same handler serves every CLI.
@pytest.mark.parametrize("signals", [(signal.SIGINT,), pytest.param((signal.SIGTERM, signal.SIGINT), marks=pytest.mark.slow)],
                         ids=["single", "double"])
def test_harden_and_reproduce_stop_on_a_signal_with_one_line(tmp_path, script, marker, signals):
  out = tmp_path / "out"
  code, _, err, seconds = _interrupt(_start(["-c", script, str(out)]), marker, signals)
  _assert_one_line_exit(code, err)
  assert seconds < 10
  again = _run(["-c", script, str(out)])  # the same command without --resume: the folder is refused
  assert again.returncode == 2 and "pass --resume to continue it" in again.stderr, again.stderr[-2000:]
