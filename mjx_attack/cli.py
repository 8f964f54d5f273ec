"""What every command line here shares: exit codes, flags, error messages, output folders, signals.

Exit codes, the same for every CLI (``run``, ``audit``, ``reproduce``, ``harden``, ``train``):

* 0 (:data:`DONE`): the job is complete and every file it promises is written;
* 1 (:data:`OUTPUT_FAILED`): the job is complete but a secondary output is not (the video), said in one line;
* 2 (:data:`BAD_INPUT`): bad input, one line on stderr; nothing was written or created;
* 3 (:data:`PAUSED`): stopped at its time limit with work left; the same command with ``--resume`` continues;
* 130 (:data:`INTERRUPTED`): Ctrl-C or SIGTERM; the same command with ``--resume`` continues.

One resume convention: a job's folder (``--out``) holding earlier work is refused unless ``--resume``
(continue it) or ``--overwrite`` (replace it) is given. A folder is created only once the inputs are
checked (:func:`create_folder`), so a refused input leaves nothing behind.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
from pathlib import Path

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
    "the generation budget": "--generations",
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


def parser(prog: str, description: str) -> argparse.ArgumentParser:
  return argparse.ArgumentParser(prog=prog, description=description, formatter_class=HelpFormatter)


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
                 "folder, sb3:<model.zip> or onnx:<file> (default: the robot's shipped <env>/seed0)")
  p.add_argument("--policy-normalize", help="with --policy sb3: or onnx:, VecNormalize statistics to apply to the "
                 "observations (default for sb3: vecnormalize.pkl beside the zip, if there)")
  p.add_argument("--physics", help="solver setting: brax, newton4, converged, or native (the Brax env's own, its "
                 "MJCF's) (default: the physics the policy was trained in, from its metadata, else brax)")
  p.add_argument("--impl", default="auto", choices=("auto", *IMPLS),
                 help="MJX implementation: jax, warp (MuJoCo Warp: each rollout's solver stops at its own "
                 "tolerance; needs warp-lang), or auto (warp on a CUDA GPU when warp-lang is installed, else jax)")


def victim_spec(args: argparse.Namespace):
  """The :class:`~mjx_attack.spec.VictimSpec` of --env (--env-kwargs), --policy (--policy-normalize), --physics,
  --impl; UsageError if wrong."""
  from mjx_attack.defaults import policy_argument, shipped_policy
  from mjx_attack.envs import env_names
  from mjx_attack.envs.gymnasium_source import env_argument
  from mjx_attack.envs.registry import is_env_name
  from mjx_attack.external_policies import policy_with_normalize
  from mjx_attack.physics import resolve_impl
  from mjx_attack.policies import policy_physics
  from mjx_attack.spec import VictimSpec

  if not is_env_name(args.env):
    raise UsageError(f"unknown env {args.env!r}; choose one of {', '.join(env_names())}, or gymnasium:<id>")
  try:
    env = env_argument(args.env, args.env_kwargs)
    policy = policy_argument(policy_with_normalize(args.policy or shipped_policy(env), args.policy_normalize))
  except ValueError as error:
    raise UsageError(flag_message(error)) from None
  try:
    impl = resolve_impl(None if args.impl == "auto" else args.impl)
  except ValueError as error:
    raise UsageError(f"--impl {args.impl}: {error}") from None
  try:
    physics = args.physics if args.physics is not None else policy_physics(policy)
    return VictimSpec(env, policy, physics, impl)
  except ValueError as error:
    source = "--physics" if args.physics is not None else f"policy {policy}'s metadata physics"
    raise UsageError(flag_message(error).replace("--physics", source, 1)) from None


def add_output_flags(p: argparse.ArgumentParser, default_help: str) -> None:
  """--out, --overwrite and --resume."""
  p.add_argument("--out", type=Path, help=f"result folder (default: {default_help})")
  p.add_argument("--overwrite", action="store_true", help="replace an earlier result in --out")
  p.add_argument("--resume", action="store_true", help="continue the job in --out (an interrupted or paused one, "
                 "or a finished one given a larger budget)")


def check_folder(out: Path, *, holds: str, resume: bool, overwrite: bool | None, resumable: str | None = None) -> None:
  """Refuses ``out`` when it is a file, or holds earlier work (a file named ``holds``) without --resume or
  --overwrite (None: the CLI has no --overwrite); with --resume, ``resumable`` (a file inside it) must exist.
  Creates nothing."""
  if resume and overwrite:
    raise UsageError("--resume and --overwrite exclude each other")
  if out.exists() and not out.is_dir():
    raise UsageError(f"--out {out} exists and is not a folder")
  if (out / holds).exists() and not (resume or overwrite):
    instead = "or choose another --out" if overwrite is None else "or --overwrite to replace it"
    raise UsageError(f"{out / holds} exists; pass --resume to continue it {instead}")
  if resume and resumable is not None and not (out / resumable).exists():
    raise UsageError(f"--resume: no checkpoint in {out} to continue ({resumable} is missing)")
  parent = next((folder for folder in (out, *out.parents) if folder.exists()), Path("."))
  if not os.access(parent, os.W_OK):
    raise UsageError(f"--out {out} is not writable: permission denied")


def create_folder(out: Path, *, clear: tuple[str, ...] = ()) -> Path:
  """``out`` created, the job's own entries named in ``clear`` removed from it first (--overwrite: never
  anything else of the folder); call only once the inputs are checked."""
  for name in clear:
    path = out / name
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


class StopFlag:
  """Set by SIGINT/SIGTERM inside its ``with`` block; a job stops at its next chunk boundary. Leaving the block
  gives the caller's handlers back (a library call of ``main()`` leaves no handler of its own behind)."""

  def __init__(self):
    self.stopped = False
    self._saved = {}

  def __call__(self, signum, frame):
    del frame
    if self.stopped:  # a second Ctrl-C means now
      raise KeyboardInterrupt
    self.stopped = True
    print(f"\n{signal.Signals(signum).name}: finishing this chunk, then checkpointing…", file=sys.stderr, flush=True)

  def __enter__(self) -> "StopFlag":
    self._saved = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    for signum in self._saved:
      signal.signal(signum, self)
    return self

  def __exit__(self, *exc_info) -> None:
    for signum, handler in self._saved.items():
      signal.signal(signum, handler)


def report_error(error: Exception) -> int:
  """Prints one line for bad input; returns :data:`BAD_INPUT`."""
  print(f"error: {flag_message(error)}", file=sys.stderr)
  return BAD_INPUT
