"""What every command line here shares: exit codes, flags, error messages, output folders, signals.

Exit codes, the same for every CLI (``run``, ``audit``, ``reproduce``, ``harden``, ``train``):

* 0 (:data:`DONE`): the job is complete and every file it promises is written;
* 1 (:data:`OUTPUT_FAILED`): the job is complete but a secondary output is not (the video), said in one line;
* 2 (:data:`BAD_INPUT`): bad input, one line on stderr; nothing was written or created;
* 3 (:data:`PAUSED`): stopped at its time limit with work left; the same command with ``--resume`` continues;
* 130 (:data:`INTERRUPTED`): Ctrl-C or SIGTERM; the same command with ``--resume`` continues.

One resume convention: a job's folder (``--out``) holding earlier work of any command (a checkpoint alone, a
result, an audit, a hardening, a reproduction: :data:`EARLIER_WORK`) is refused unless ``--resume`` (continue
it) or ``--overwrite`` (replace it: everything any command writes there goes first, :data:`JOB_ENTRIES`) is
given (:func:`check_folder`). A folder is created only once the inputs are checked (:func:`create_folder`),
so a refused input leaves nothing behind.

One interruption convention (:class:`StopFlag`): the first SIGINT/SIGTERM lets the running chunk finish, then
the job keeps what it did, writes a partial result and exits 130; a second one exits 130 at once. Both end
with the one line :data:`RESUME_HINT`, never a traceback.

Every parser is a :class:`Parser`: an argparse error is one line, ``prog: error: …``, exit 2.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Self

DONE, OUTPUT_FAILED, BAD_INPUT, PAUSED, INTERRUPTED = 0, 1, 2, 3, 130

# The library's names in its error messages -> the flags that set them (messages start with these).
FLAG_OF = {
    "VictimSpec.physics": "--physics", "VictimSpec.impl": "--impl", "VictimSpec.policy": "--policy",
    "EvaluatorSpec.rollouts": "--rollouts", "EvaluatorSpec.horizon": "--horizon",
    "EvaluatorSpec.rollout_chunk": "--rollout-chunk", "EvaluatorSpec.compaction_threshold": "--compaction-threshold",
    "AttackSpec.generations": "--generations", "AttackSpec.seconds": "--seconds", "AttackSpec.chunk": "--chunk",
    "AttackSpec.rescore_rollouts": "--rescore-rollouts", "AttackSpec.seed": "--seed",
    "VideoSpec.horizon": "--video-horizon", "VideoSpec.seed": "--video-seed",
    "epsilon": "--epsilon", "population": "--population", "crossover_rate (CR)": "--cr",
    "F range": "--f-min and --f-max", "DEConfig.base": "--de-base", "finite-difference step h": "--fd-step",
    "learning_rate α": "--fd-learning-rate", "compaction segment": "--compaction-segment",
    "compaction levels": "--compaction-levels", "compaction threshold": "--compaction-threshold",
    "the generation budget": "--generations", "method options": "--method-options",
}


class UsageError(ValueError):
  """Bad command-line input; reported as one line with exit status 2."""


def flag_message(error: Exception) -> str:
  """The first line of a library error, the library's name of the field replaced by its flag."""
  message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
  for name in sorted(FLAG_OF, key=len, reverse=True):
    if message.startswith(name):
      return FLAG_OF[name] + message[len(name):]
  return message


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
  """Shows real defaults only: a flag whose default is None or False says its default in its own help."""

  def _get_help_string(self, action):
    if action.default is None or action.default is False or action.default is argparse.SUPPRESS:
      return action.help
    return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
  """An ArgumentParser whose errors are one line, ``prog: error: message``, with exit status 2 (no usage
  block); its subcommands' parsers are of the same class."""

  def error(self, message: str):
    first = str(message).strip().splitlines()[0] if str(message).strip() else "bad arguments"
    self.exit(BAD_INPUT, f"{self.prog}: error: {first}\n")


def parser(prog: str, description: str) -> Parser:
  """The parser of one command line (:class:`Parser`, real defaults shown in --help)."""
  return Parser(prog=prog, description=description, formatter_class=HelpFormatter)


def add_quiet_flag(p: argparse.ArgumentParser) -> None:
  p.add_argument("--quiet", action="store_true", help="print no progress lines, only the outcome and errors")


class Progress:
  """The stage lines a person reads while a job runs (``[  12 s] re-scoring 64 rollouts…``), timed from its
  start, on stderr; silent when ``quiet``. Pass :meth:`line` as a library's ``log`` callback."""

  def __init__(self, quiet: bool = False, prefix: str = ""):
    self.quiet, self.prefix, self.started = quiet, prefix, time.perf_counter()

  def line(self, text: str) -> None:
    if not self.quiet:
      print(f"[{time.perf_counter() - self.started:5.0f} s] {self.prefix}{text}", file=sys.stderr, flush=True)


def add_victim_flags(p: argparse.ArgumentParser, *, env_default: str | None = "ant", policy_required: bool = False):
  """--env, --policy, --physics and --impl: what is attacked and how it is stepped."""
  from mjx_attack.envs import ENV_NAMES
  from mjx_attack.physics import IMPLS
  from mjx_attack.policies import shipped_policy_names

  p.add_argument("--env", default=env_default, required=env_default is None,
                 help=f"robot: {', '.join(ENV_NAMES)}, one registered with mjx_attack.envs.register_env, or "
                 "Gymnasium's gymnasium:<id> (Hopper-v5, Walker2d-v5, HalfCheetah-v5, Ant-v5, Humanoid-v5)")
  p.add_argument("--env-kwargs", help="with --env gymnasium:<id>: constructor keyword arguments as gymnasium.make "
                 "takes them, a JSON object, e.g. '{\"ctrl_cost_weight\": 0.01}'")
  p.add_argument("--policy", required=policy_required,
                 help=f"a shipped policy ({', '.join(shipped_policy_names())}), a Brax PPO or SAC checkpoint "
                 "folder, sb3:<model.zip>, onnx:<file>, or module:function, a JAX function obs -> action imported "
                 "from an importable module (which may register --env) (default: the robot's shipped <env>/seed0)")
  p.add_argument("--policy-normalize", help="with --policy sb3: or onnx:, VecNormalize statistics to apply to the "
                 "observations (default for sb3: vecnormalize.pkl beside the zip, if there)")
  p.add_argument("--physics", help="solver setting: brax, newton4, converged, or native (the Brax env's own, its "
                 "MJCF's) (default: the physics the policy was trained in, from its metadata, else brax)")
  p.add_argument("--impl", default="auto", choices=("auto", *IMPLS),
                 help="MJX implementation: jax, warp (MuJoCo Warp: each rollout's solver stops at its own "
                 "tolerance; needs warp-lang), or auto (warp on a CUDA GPU when warp-lang is installed, else jax)")


def function_name(function) -> str:
  """How a policy function is named in a spec and a result: ``module:qualname``."""
  return f"{getattr(function, '__module__', None) or 'function'}:{getattr(function, '__qualname__', 'policy')}"


def victim_spec(args: argparse.Namespace, policy_function=None):
  """The :class:`~mjx_attack.spec.VictimSpec` of --env (--env-kwargs), --policy (--policy-normalize), --physics,
  --impl (``policy_function``: a JAX function instead of --policy, named by :func:`function_name`, stepped in
  --physics or 'brax'); UsageError if wrong."""
  from mjx_attack.envs import env_names
  from mjx_attack.envs.gymnasium_source import env_argument
  from mjx_attack.envs.registry import is_env_name
  from mjx_attack.external_policies import policy_with_normalize
  from mjx_attack.physics import resolve_impl
  from mjx_attack.policies import policy_argument, policy_physics
  from mjx_attack.robots import shipped_policy
  from mjx_attack.spec import VictimSpec

  if not is_env_name(args.env):
    raise UsageError(f"unknown env {args.env!r}; choose one of {', '.join(env_names())}, or gymnasium:<id>")
  try:
    env = env_argument(args.env, args.env_kwargs)
    policy = (function_name(policy_function) if policy_function is not None
              else policy_argument(policy_with_normalize(args.policy or shipped_policy(env), args.policy_normalize)))
  except ValueError as error:
    raise UsageError(flag_message(error)) from None
  try:
    impl = resolve_impl(None if args.impl == "auto" else args.impl)
  except ValueError as error:
    raise UsageError(f"--impl {args.impl}: {error}") from None
  try:
    physics = (args.physics if args.physics is not None else "brax" if policy_function is not None
               else policy_physics(policy))
    return VictimSpec(env, policy, physics, impl)
  except ValueError as error:
    source = "--physics" if args.physics is not None else f"policy {policy}'s metadata physics"
    raise UsageError(flag_message(error).replace("--physics", source, 1)) from None


def policy_function(text: str | None):
  """The JAX function ``module:function`` names (imported: the user asked for it), or None when ``text`` is no
  such name (a shipped policy, a folder); UsageError if the module or the function cannot be found."""
  import importlib
  import re

  if text is None or Path(text).expanduser().exists() or not re.fullmatch(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*", text):
    return None
  module_name, name = text.split(":")
  try:
    module = importlib.import_module(module_name)
  except Exception as error:  # noqa: BLE001 (the user's module: not found, or failing as it is imported)
    raise UsageError(f"--policy {text}: cannot import {module_name}: {type(error).__name__}: {error}") from None
  function = getattr(module, name, None)
  if not callable(function):
    raise UsageError(f"--policy {text}: {module_name} has no function {name}")
  return function


def add_output_flags(p: argparse.ArgumentParser, default_help: str) -> None:
  """--out, --overwrite and --resume."""
  p.add_argument("--out", type=Path, help=f"result folder (default: {default_help})")
  p.add_argument("--overwrite", action="store_true", help="replace the earlier work in --out (everything a "
                 "command of this package wrote there goes first)")
  p.add_argument("--resume", action="store_true", help="continue the job in --out (an interrupted or paused one, "
                 "or a finished one given a larger budget)")


# Earlier work a folder may hold, in the order it is named: (entry or glob in --out, the command that made it,
# what it is in words). Any of them refuses a new job there without --resume or --overwrite.
EARLIER_WORK = (
    ("result.json", "run", "an attack's result"),
    ("checkpoint", "run", "an interrupted attack's search checkpoint"),
    ("audit.json", "audit", "an audit"),
    ("checkpoints", "audit", "an interrupted audit's sweep checkpoint"),
    ("harden.json", "harden", "a hardening run"),
    ("ant.json", "reproduce", "a reproduction"),
    ("humanoid.json", "reproduce", "a reproduction"),
    ("*/checkpoints", "reproduce", "an interrupted reproduction's units"),
)
# Everything each command writes into its --out; --overwrite removes all of it (any command's), so nothing of
# an earlier job stays (an audit of another robot leaves none of its figures), and nothing else.
FIGURES = ("*_comparison.png", "*_sweep.png", "*_epsilon_boxplot.png", "*_population_p*.png", "*_locomotion.png")
JOB_ENTRIES = {
    "run": ("result.json", "checkpoint", "history.png", "attack.mp4", "attack.gif"),
    "audit": ("audit.json", "checkpoints", "report.md", "attack.mp4", "attack.gif", "figures", *FIGURES),
    "harden": ("harden.json", "random_gains", "adversarial", "evaluation", "robustness.json", "report.md",
               "robustness_curves.png", "training_curves.png"),
    "reproduce": ("ant", "humanoid", "ant.json", "humanoid.json", "report.md", *FIGURES),
}
COMMAND_WORDS = {"run": "an attack", "audit": "an audit", "harden": "a hardening run", "reproduce": "a reproduction"}


def earlier_work(out: Path) -> tuple[str, str, str] | None:
  """(entry, command, words) of the first earlier work ``out`` holds (:data:`EARLIER_WORK`), or None."""
  if not out.is_dir():
    return None
  for pattern, command, words in EARLIER_WORK:
    found = sorted(out.glob(pattern))
    if found:
      return found[0].relative_to(out).as_posix(), command, words
  return None


def check_folder(out: Path, *, command: str, resume: bool, overwrite: bool,
                 resumable: tuple[str, ...] = ()) -> None:
  """Refuses ``out`` (UsageError, one line) when it is a file, is not writable, or holds earlier work
  (:func:`earlier_work`) without ``resume`` or ``overwrite``; with ``resume``, the work there must be
  ``command``'s and one of ``resumable`` (files inside it, if given) must exist. Creates nothing."""
  if resume and overwrite:
    raise UsageError("--resume and --overwrite exclude each other")
  if out.exists() and not out.is_dir():
    raise UsageError(f"--out {out} exists and is not a folder")
  found = earlier_work(out)
  if found is not None and not (resume or overwrite):
    entry, _, words = found
    raise UsageError(f"--out {out} holds {words} ({entry}); pass --resume to continue it or --overwrite to "
                     "replace it, or choose another --out")
  if resume and found is not None and found[1] != command:
    raise UsageError(f"--resume: --out {out} holds {found[2]} ({found[0]}), not {COMMAND_WORDS[command]}; "
                     "choose another --out, or --overwrite to replace it")
  if resume and resumable and not any((out / name).exists() for name in resumable):
    raise UsageError(f"--resume: nothing in {out} to continue (no {' or '.join(resumable)})")
  parent = next((folder for folder in (out, *out.parents) if folder.exists()), Path("."))
  if not os.access(parent, os.W_OK):
    raise UsageError(f"--out {out} is not writable: permission denied")


def create_folder(out: Path, *, overwrite: bool = False) -> Path:
  """``out`` created; with ``overwrite`` everything any command writes there (:data:`JOB_ENTRIES`) removed
  first, never anything else of the folder. Call only once the inputs are checked."""
  if overwrite and out.is_dir():
    patterns = dict.fromkeys(pattern for entries in JOB_ENTRIES.values() for pattern in entries)
    for pattern in patterns:
      for path in out.glob(pattern):
        if path.is_dir() and not path.is_symlink():
          shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
          path.unlink()
  try:
    out.mkdir(parents=True, exist_ok=True)
  except OSError as error:
    raise UsageError(f"--out {out} is not writable: {error.strerror or error}") from None
  return out


def add_cache_flag(p: argparse.ArgumentParser) -> None:
  from mjx_attack.cache import DEFAULT_DIR, ENV_VAR

  p.add_argument("--cache-dir", help=f"JAX's persistent compilation cache, or 'off' (default: ${ENV_VAR}, else "
                 f"{str(DEFAULT_DIR).replace(str(Path.home()), '~')}); a second launch then skips most compiles")


def enable_cache(cache_dir: str | None) -> Path | None:
  """The persistent compilation cache on: ``--cache-dir``, else ``$MJX_ATTACK_CACHE``, else a folder the host
  program already gave JAX (a test suite's), else the default; 'off': none. Returns the folder used."""
  import jax

  from mjx_attack.cache import ENV_VAR, enable_compilation_cache

  configured = jax.config.jax_compilation_cache_dir
  if cache_dir is None and ENV_VAR not in os.environ and configured:
    return Path(configured)
  return enable_compilation_cache(cache_dir)


RESUME_HINT = "interrupted: run the same command with --resume to continue"


def _say(text: str) -> None:
  """One line on stderr straight to its file descriptor: safe from a thread while the main thread prints."""
  try:
    sys.stdout.flush()
  except (OSError, ValueError, RuntimeError):  # a closed or busy stream: the line below still goes out
    pass
  os.write(2, (text + "\n").encode())


class StopFlag:
  """SIGINT/SIGTERM inside its ``with`` block: the first sets :attr:`stopped` (a job stops at its next chunk
  boundary, keeps its work and writes a partial result); a second prints :data:`RESUME_HINT` and exits 130
  at once.

  A thread reads the signals from a wakeup file descriptor (:func:`signal.set_wakeup_fd`), so both act
  even while the main thread waits in a long XLA call, where Python's own handlers would wait for it. The
  second exits through ``os._exit`` after flushing: no interpreter teardown runs while XLA's threads or a
  renderer still work (checkpoints and results are written atomically, so nothing written is lost). No
  ``KeyboardInterrupt`` is ever raised. Leaving the block gives the caller's handlers back (a library call of
  ``main()`` leaves nothing of its own behind), unless a signal came: the process is then on its way out, and
  a later SIGINT/SIGTERM exits 130 at once with the hint. Off the main thread it installs nothing.
  """

  SIGNALS = (signal.SIGINT, signal.SIGTERM)

  def __init__(self, hint: str = RESUME_HINT, on_stop=None):
    self.hint, self.on_stop = hint, on_stop  # on_stop(): called (from the watcher thread) at the first signal
    self.stopped = False
    self._saved: dict = {}
    self._pipe: tuple[int, int] | None = None
    self._saved_fd = -1
    self._thread: threading.Thread | None = None

  def _signalled(self, signum: int) -> None:
    name = signal.Signals(signum).name
    if self.stopped:
      _say(f"{name} again: stopping now. {self.hint}")
      os._exit(INTERRUPTED)
    self.stopped = True
    if self.on_stop is not None:
      self.on_stop()
    _say(f"{name}: stopping after this chunk, keeping what is done (a second {name} stops at once)")

  def _exit_now(self, signum: int, frame) -> None:
    del frame
    _say(f"{signal.Signals(signum).name} again: stopping now. {self.hint}")
    os._exit(INTERRUPTED)

  def _watch(self, read_fd: int) -> None:
    while True:
      try:
        data = os.read(read_fd, 64)
      except OSError:
        return
      if not data:
        return
      for signum in data:
        if signum in self.SIGNALS:
          self._signalled(signum)

  def __enter__(self) -> Self:
    if threading.current_thread() is not threading.main_thread():
      return self
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    self._pipe = (read_fd, write_fd)
    self._saved = {signum: signal.signal(signum, lambda *_: None) for signum in self.SIGNALS}
    self._saved_fd = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    self._thread = threading.Thread(target=self._watch, args=(read_fd,), name="mjx_attack-stop-flag", daemon=True)
    self._thread.start()
    return self

  def __exit__(self, *exc_info) -> None:
    if self._pipe is None:
      return
    signal.set_wakeup_fd(self._saved_fd)
    for signum, handler in self._saved.items():  # after a stop, a second signal still means now
      signal.signal(signum, self._exit_now if self.stopped else handler)
    read_fd, write_fd = self._pipe
    os.close(write_fd)  # the watcher reads the end of the pipe and returns
    self._thread.join(timeout=5)
    os.close(read_fd)
    self._pipe = None


def exit_process(code: int) -> None:
  """Ends a CLI process with ``code``: ``sys.exit``, except after an interruption, which flushes and leaves by
  ``os._exit``, skipping the interpreter's teardown (XLA's thread pools and a renderer are not torn down
  under a process being stopped, and a second signal in that window cannot meet a half-finalized one)."""
  if code != INTERRUPTED:
    sys.exit(code)
  for stream in (sys.stdout, sys.stderr):
    try:
      stream.flush()
    except (OSError, ValueError):
      pass
  os._exit(code)


def interrupted() -> int:
  """Prints :data:`RESUME_HINT`; returns :data:`INTERRUPTED`."""
  print(RESUME_HINT, file=sys.stderr, flush=True)
  return INTERRUPTED


def report_error(error: Exception) -> int:
  """Prints one line for bad input; returns :data:`BAD_INPUT`."""
  print(f"error: {flag_message(error)}", file=sys.stderr)
  return BAD_INPUT
