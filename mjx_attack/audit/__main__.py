"""Audits one policy: the ε sweep, fresh re-scores, falls, the worst δ per ε, the joint attribution, the video.

    python -m mjx_attack.audit --env hopper --policy hopper/seed0 [--physics native] [--out DIR] [--preset cpu]

Writes ``audit.json``, ``report.md`` and its figures (and, for a robot with a MuJoCo model, ``attack.mp4``)
into ``--out``. A ``gymnasium:<id>`` robot's attributed δ and δ = 0 are re-scored in Gymnasium's own env too
(``--confirm-episodes``, default 200; 0: none), and both drops are printed. Exit codes (:mod:`mjx_attack.cli`):
0 done, 1 done but the video failed, 2 bad input (one line, nothing written), 130 interrupted (Ctrl-C or
SIGTERM: the steps done stay under ``--out/checkpoints``, the sweep's running chunk included; the same command
with ``--resume`` finishes the audit).

A robot you registered (:func:`mjx_attack.envs.register_env`) is audited from Python:
``from mjx_attack.audit.__main__ import main; main(["--env", "my_robot", ...])``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from mjx_attack import cli


def build_parser():
  from mjx_attack.presets import AUTO, PRESETS

  p = cli.parser("python -m mjx_attack.audit", __doc__.splitlines()[0])
  cli.add_victim_flags(p, env_default=None)
  cpu, paper = PRESETS["cpu"].audit, PRESETS["paper"].audit
  p.add_argument("--preset", default=AUTO, choices=(AUTO, *PRESETS),
                 help=f"sizes: cpu (minutes on a CPU: NP {cpu.population}, M {cpu.rollouts}, T {cpu.horizon}, "
                 f"{cpu.rescore_rollouts} fresh rollouts), paper (the paper's: its NP, M {paper.rollouts}, "
                 f"T {paper.horizon}, {paper.rescore_rollouts} fresh rollouts), or auto (cpu on a CPU backend, else "
                 "paper)")
  p.add_argument("--seed", type=int, default=0, help="the sweep's search seed")
  cli.add_output_flags(p, "runs/audit-<env>")
  p.add_argument("--no-video", action="store_true", help="skip the video (made for robots with a MuJoCo model)")
  from mjx_attack.confirm import add_episodes_flag

  add_episodes_flag(p)
  cli.add_quiet_flag(p)
  cli.add_cache_flag(p)
  return p


def main(argv: list[str] | None = None, *, policy=None) -> int:
  """The audit CLI (see the module docstring); ``policy``: a JAX ``obs -> action`` function to audit instead
  of ``--policy`` (a robot registered in this process, say). Returns the exit code."""
  args = build_parser().parse_args(argv)
  progress = cli.Progress(args.quiet, prefix=f"[audit {args.env}] ")
  try:
    cli.enable_cache(args.cache_dir)
    if args.seed < 0:
      raise cli.UsageError(f"--seed must be >= 0, got {args.seed}")
    if policy is not None and args.policy is not None:
      raise cli.UsageError("--policy and main(..., policy=fn) exclude each other; give one")
    from mjx_attack.presets import audit_scale, resolve_preset

    policy = policy if policy is not None else cli.policy_function(args.policy)
    victim_spec = cli.victim_spec(args, policy)
    out = args.out or Path("runs") / f"audit-{args.env}"
    cli.check_folder(out, command="audit", resume=args.resume, overwrite=args.overwrite)
    from mjx_attack.audit.pipeline import load_audit_victim, run_audit

    victim = load_audit_victim(victim_spec.env, victim_spec.policy if policy is None else policy,
                               victim_spec.physics, victim_spec.impl, name=victim_spec.policy)
    scale_name = resolve_preset(args.preset)
    scale = audit_scale(scale_name, args.env, args.seed)
    from mjx_attack.confirm import episodes_for

    episodes = episodes_for(args.env, victim.env, args.confirm_episodes, scale.horizon)
    cli.create_folder(out, overwrite=args.overwrite)
    from mjx_attack.audit.report import write_report

    with cli.StopFlag() as stop:
      audit = run_audit(victim, scale, out, scale_name=scale_name, video=not args.no_video,
                        confirm_episodes=episodes, log=progress.line, should_stop=lambda: stop.stopped)
      if audit is None:
        return cli.interrupted()
      progress.line("drawing the figures and writing report.md…")
      path = write_report(audit, out)
  except (ValueError, FileNotFoundError) as error:
    return cli.report_error(error)
  if "confirmation" in audit:
    from mjx_attack.confirm import summary_line

    print(summary_line(audit["confirmation"]))
  print(f"wrote {out / 'audit.json'} and {path}")
  video = audit["video"]
  if "path" in video:
    print(f"wrote {video['path']}")
  elif "error" in video:
    print(f"error: video not written: {video['error']}", file=sys.stderr)
    return cli.OUTPUT_FAILED
  return cli.DONE


def console_main() -> None:
  """The console script: :func:`main` on ``sys.argv``, the process ended as every CLI ends it
  (:func:`mjx_attack.cli.exit_process`: at once after an interruption)."""
  cli.exit_process(main())


if __name__ == "__main__":
  console_main()
