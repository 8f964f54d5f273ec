"""Regenerates the paper's evidence: experiments on the GPU in resumable pieces, figures and report anywhere.

    python -m mjx_attack.reproduce run [--env ant humanoid] [--preset auto|cpu|paper] [--deadline-s S] [--out DIR]
                                       [--resume]
    python -m mjx_attack.reproduce report [--out DIR]
    python -m mjx_attack.reproduce crosscheck [--env ant] [--policy-seed 0] [--episodes 200] [--physics converged]
                                              [--out DIR] [--resume]

``run`` executes the units of :mod:`mjx_attack.reproduce.plan` that are not in
``DIR/<env>/`` yet, until the deadline (searches checkpoint and resume), and
assembles ``DIR/<env>.json`` once a robot is complete. Exit codes
(:mod:`mjx_attack.cli`): 0 every robot is complete, 2 bad input, 3 work is left
(the same command with ``--resume`` continues), 130 Ctrl-C or SIGTERM (the
running search stops after its chunk, checkpointed; ``--resume`` continues). ``report`` reads the assembled
JSON, renders Fig. 8 with MuJoCo offscreen (EGL), draws the figures and writes
``DIR/report.md``; it reports the units that exist and gives a claim a verdict
only from them. ``crosscheck`` runs every re-scored δ of a policy seed again in
MuJoCo C on the CPU (:mod:`mjx_attack.reproduce.crosscheck`), into
``DIR/crosscheck/<env>-p<k>.json``, which ``report`` sets beside the MJX drops; with ``--physics`` another
solve (the victims' training solve, say) into ``<env>-p<k>-<physics>.json``, which ``report`` sets beside
the drops that do not agree, to tell the solve's part of a difference from the engine's.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from mjx_attack import cli

DEFAULT_OUT = Path("runs/reproduction")  # the committed reproduction is benchmarks/results/reproduction (--out)


def main(argv: list[str] | None = None) -> int:
  from mjx_attack.physics import PHYSICS_NAMES
  from mjx_attack.presets import PRESET_NAMES
  from mjx_attack.robots import robot_names

  robots = list(robot_names("reproduction"))
  parser = cli.parser("python -m mjx_attack.reproduce", __doc__.splitlines()[0])
  commands = parser.add_subparsers(dest="command", required=True)
  run = commands.add_parser("run", help="run the experiments (meant for a GPU)", formatter_class=cli.HelpFormatter)
  run.add_argument("--env", nargs="+", default=robots, choices=robots,
                   help="the paper's robots to reproduce")
  run.add_argument("--preset", default="auto", choices=PRESET_NAMES,
                   help="sizes (see reproduce/scale.py): cpu, paper, or auto (cpu on a CPU backend, else paper)")
  run.add_argument("--deadline-s", type=float, help="stop starting work after this many seconds (resume later)")
  run.add_argument("--policy-seeds", type=int, nargs="+", help="only these policy seeds (default: the scale's)")
  run.add_argument("--policy", action="append", default=None, metavar="SEED=POLICY",
                   help="attack this policy (name or folder) as policy seed SEED (default: the shipped '<env>/seed<SEED>')")
  cli.add_output_flags(run, str(DEFAULT_OUT))
  cli.add_quiet_flag(run)
  run.add_argument("--impl", choices=["jax", "warp"], default=None,
                   help="MJX implementation the victims step in (default: warp where warp-lang runs, else jax)")
  report = commands.add_parser("report", help="figures, Fig. 8 frames and report.md from the JSON",
                               formatter_class=cli.HelpFormatter)
  report.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder of the assembled <env>.json")
  report.add_argument("--no-render", action="store_true", help="skip Fig. 8 (no OpenGL)")
  check = commands.add_parser("crosscheck", help="re-score the re-score's δ in MuJoCo C (CPU)",
                               formatter_class=cli.HelpFormatter)
  check.add_argument("--env", default=robots[0], choices=robots, help="the robot whose units to check")
  check.add_argument("--policy-seed", type=int, default=0, help="the policy seed whose re-score to check")
  check.add_argument("--episodes", type=int, default=200, help="MuJoCo C episodes per δ (the same for every δ)")
  check.add_argument("--horizon", type=int, default=1000, help="T, env steps per episode")
  check.add_argument("--first-seed", type=int, default=0, help="numpy seed of the first episode's initial state")
  check.add_argument("--physics", default="converged", choices=PHYSICS_NAMES,
                     help="MuJoCo C's solve: the converged one the report judges by, or another (the victims' "
                          "training solve, to tell the solve's part of a difference from the engine's)")
  check.add_argument("--deadline-s", type=float, help="stop starting δ after this many seconds (resume later)")
  check.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder of the units (reads <env>/rescore-p<k>.json)")
  check.add_argument("--resume", action="store_true", help="continue the cross-check already in --out")
  args = parser.parse_args(argv)

  if args.command == "crosscheck":
    return _crosscheck(args)
  if args.command == "run":
    return _run(parser, args)

  if not args.no_render and "MUJOCO_GL" not in os.environ:
    print("error: Fig. 8 renders offscreen: set MUJOCO_GL=egl (or osmesa) before Python starts, "
          "or pass --no-render", file=sys.stderr)
    return 2
  from mjx_attack.reproduce import report as report_module
  from mjx_attack.reproduce.plan import SCHEMA_VERSION
  from mjx_attack.reproduce.scale import REPRODUCED_ROBOTS

  results = {}
  for env_name in REPRODUCED_ROBOTS:
    path = args.out / f"{env_name}.json"
    if path.is_file():
      results[env_name] = json.loads(path.read_text())
      if results[env_name].get("schema_version") != SCHEMA_VERSION:
        print(f"error: {path} has schema version {results[env_name].get('schema_version', 1)}, this report reads "
              f"{SCHEMA_VERSION}; rerun `python -m mjx_attack.reproduce run`", file=sys.stderr)
        return 2
  if not results:
    print(f"error: no <env>.json in {args.out}; run `python -m mjx_attack.reproduce run` first", file=sys.stderr)
    return 2
  try:
    found = {env_name: _crosschecks(args.out, env_name) for env_name in results}
  except ValueError as error:
    return cli.report_error(error)
  path = report_module.write_report(results, args.out, render=not args.no_render,
                                    crosschecks={env_name: checks for env_name, (checks, _) in found.items()},
                                    other_solves={env_name: solves for env_name, (_, solves) in found.items()})
  print(f"wrote {path}")
  return 0


def _run(parser, args) -> int:
  """``reproduce run``: the units not yet in ``--out``, robot by robot, until the deadline or a signal."""
  import dataclasses

  from mjx_attack.reproduce.plan import run_robot
  from mjx_attack.presets import resolve_preset
  from mjx_attack.reproduce.scale import SCALES

  out = args.out or DEFAULT_OUT
  policies = {}
  for item in args.policy or ():
    seed, _, policy = item.partition("=")
    if not seed.isdigit() or not policy:
      parser.error(f"--policy takes SEED=POLICY, got {item!r}")
    policies[int(seed)] = policy
  if args.deadline_s is not None and args.deadline_s <= 0:
    parser.error(f"--deadline-s must be > 0, got {args.deadline_s}")
  try:
    cli.check_folder(out, command="reproduce", resume=args.resume, overwrite=args.overwrite)
  except ValueError as error:
    return cli.report_error(error)
  cli.enable_cache(None)
  preset = resolve_preset(args.preset)
  deadline = time.time() + args.deadline_s if args.deadline_s else None
  cli.create_folder(out, overwrite=args.overwrite)
  progress = cli.Progress(args.quiet)
  complete = True
  with cli.StopFlag() as stop:
    for env_name in args.env:
      scale = SCALES[preset][env_name]
      if args.policy_seeds:
        scale = dataclasses.replace(scale, policy_seeds=tuple(args.policy_seeds))
      try:
        complete &= run_robot(env_name, scale, out, policies=policies, deadline=deadline, impl=args.impl,
                              log=progress.line, should_stop=lambda: stop.stopped)
      except (ValueError, FileNotFoundError) as error:  # a refused resume, an unknown policy or implementation
        return cli.report_error(error)
      if not complete:
        break
  if stop.stopped:
    return cli.interrupted()
  return cli.DONE if complete else cli.PAUSED


def _crosschecks(out: Path, env_name: str) -> tuple[dict[str, dict], dict[str, list[dict]]]:
  """The MuJoCo C cross-checks of a robot in ``out``: policy seed -> the converged solve's record, and policy
  seed -> the records in other solves (ValueError for one of another schema)."""
  from mjx_attack.reproduce import crosscheck

  found, others = {}, {}
  for path in sorted((out / "crosscheck").glob(f"{env_name}-p*.json")):
    record = json.loads(path.read_text())
    if record.get("schema_version") != crosscheck.SCHEMA_VERSION:
      raise ValueError(f"{path} has cross-check schema {record.get('schema_version')}, this report reads "
                       f"{crosscheck.SCHEMA_VERSION}; move it away and rerun `python -m mjx_attack.reproduce crosscheck`")
    seed = str(record["identity"]["policy_seed"])
    if record["identity"]["physics"]["name"] == crosscheck.CROSSCHECK_PHYSICS:
      found[seed] = record
    else:
      others.setdefault(seed, []).append(record)
  return found, others


def _crosscheck(args: argparse.Namespace) -> int:
  from mjx_attack.reproduce import crosscheck

  source = crosscheck.rescore_path(args.out, args.env, args.policy_seed)
  path = crosscheck.output_path(args.out, args.env, args.policy_seed, args.physics)
  if not source.is_file():
    return cli.report_error(cli.UsageError(f"no re-score of {args.env} policy seed {args.policy_seed} ({source}): "
                                           "nothing to cross-check yet"))
  if path.is_file() and not args.resume:
    return cli.report_error(cli.UsageError(f"{path} exists; pass --resume to continue it"))
  if args.deadline_s is not None and args.deadline_s <= 0:
    return cli.report_error(cli.UsageError(f"--deadline-s must be > 0, got {args.deadline_s}"))
  rescore = json.loads(source.read_text())
  try:
    config = crosscheck.CrosscheckConfig(args.env, args.policy_seed, rescore["policy"], physics=args.physics,
                                         episodes=args.episodes, horizon=args.horizon, first_seed=args.first_seed)
    deadline = time.time() + args.deadline_s if args.deadline_s else None
    record = crosscheck.run_crosscheck(config, rescore, path, deadline=deadline,
                                       log=lambda line: print(line, flush=True))
  except ValueError as error:
    message = str(error)
    for field in ("episodes", "horizon"):
      message = message.replace(f"CrosscheckConfig.{field}", f"--{field}")
    return cli.report_error(ValueError(message))
  print(f"{'wrote' if record['complete'] else 'paused, --resume continues'} {path}")
  return cli.DONE if record["complete"] else cli.PAUSED


def console_main() -> None:
  """``python -m mjx_attack.reproduce`` and the ``mjx-attack-reproduce`` command: :func:`main` on ``sys.argv``.

  MuJoCo picks its OpenGL backend when first imported, which has happened by now
  through the mjx_attack package, so ``report`` restarts the process with EGL chosen.
  """
  if sys.argv[1:2] == ["report"] and "--no-render" not in sys.argv and "MUJOCO_GL" not in os.environ:
    os.execvpe(sys.executable, [sys.executable, "-m", "mjx_attack.reproduce", *sys.argv[1:]],
               {**os.environ, "MUJOCO_GL": "egl"})
  cli.exit_process(main())


if __name__ == "__main__":
  console_main()
