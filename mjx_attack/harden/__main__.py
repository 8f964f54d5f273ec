"""Harden a victim against joint-torque attacks, and prove it with a fresh attack.

    python -m mjx_attack.harden --env ant --epsilon 0.3 --preset cpu --out /tmp/harden   # toy sizes
    python -m mjx_attack.harden --env ant --epsilon 0.3 --preset paper --out runs/harden-ant --resume

Trains the defenses (randomized torque gains; adversarial rounds of DE attack →
PPO), then attacks the original and every hardened policy afresh at ε = 0.1 …
0.5, and writes into ``--out``: ``random_gains/`` and ``adversarial/policy/``
(Brax checkpoint, ``metadata.json`` with the defense, ``quality.json``),
``adversarial/rounds.json``, ``robustness.json``, ``report.md`` and its figures.

Work comes in units (a PPO run, an attack, a piece of the fresh attack), each
kept on disk. Exit codes (:mod:`mjx_attack.cli`): 0 the report is written; 2 bad
input (one line, nothing written); 3 stopped starting units because
``--max-minutes`` would be exceeded, and 130 SIGTERM / Ctrl-C (stopped at the
next unit; a search after its chunk, checkpointed; a second signal stops at
once): the same command with ``--resume`` continues.
"""

from __future__ import annotations

import json
from pathlib import Path

from mjx_attack import cli

PLAN_FILE = "harden.json"


def build_parser():
  from mjx_attack.harden.plan import DEFENSES, STARTS
  from mjx_attack.presets import AUTO, PRESETS
  from mjx_attack.robots import robot_names

  hardened = robot_names("harden")
  p = cli.parser("python -m mjx_attack.harden", __doc__.splitlines()[0])
  p.add_argument("--env", default=hardened[0], help=f"robot: {' or '.join(hardened)}")
  p.add_argument("--epsilon", type=float, default=0.3, help="ε of the defenses' training perturbations")
  p.add_argument("--preset", default=AUTO, choices=(AUTO, *PRESETS), help="sizes: cpu (toy sizes that run every step), "
                 "paper (Brax's PPO settings, paper-sized attacks: a GPU), or auto (cpu on a CPU backend, else "
                 "paper); see mjx_attack.harden.plan")
  p.add_argument("--start", default="shipped", choices=STARTS, help="continue the shipped policy or train anew")
  p.add_argument("--policy", help="the original policy: shipped name or checkpoint folder (None: the robot's)")
  p.add_argument("--defenses", nargs="+", default=list(DEFENSES), choices=DEFENSES,
                 help="the defenses to train: random (randomized torque gains), adversarial (rounds of DE attack, then PPO)")
  p.add_argument("--max-rounds", type=int, help="adversarial PPO rounds at most (None: the scale's)")
  p.add_argument("--eval-generations", type=int,
                 help="DE generations of the fresh attack (None: the scale's; gpu: 30, the paper preset)")
  p.add_argument("--eval-chunk-size", type=int,
                 help="rollouts the fresh attack steps at once, if device memory runs out (None: all)")
  p.add_argument("--seed", type=int, default=0, help="training seed (the fresh attack has its own)")
  cli.add_output_flags(p, "runs/harden-<env>-eps<ε>-<preset>")
  p.add_argument("--max-minutes", type=float, default=8.0,
                 help="start no unit that would end after this many minutes (0: no limit)")
  cli.add_quiet_flag(p)
  cli.add_cache_flag(p)
  return p


def _plan(args):
  """The hardening plan of the flags and its folder; UsageError (one line) if a flag is wrong."""
  from mjx_attack.harden.plan import make_plan
  from mjx_attack.presets import resolve_preset

  for name in ("max_rounds", "eval_generations", "eval_chunk_size"):
    value = getattr(args, name)
    if value is not None and value < 1:
      raise cli.UsageError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
  if args.max_minutes < 0:
    raise cli.UsageError(f"--max-minutes must be >= 0, got {args.max_minutes}")
  preset = resolve_preset(args.preset)
  try:
    plan = make_plan(preset, args.env, args.epsilon, start=args.start, policy=args.policy,
                     defenses=tuple(dict.fromkeys(args.defenses)), max_rounds=args.max_rounds,
                     eval_generations=args.eval_generations, eval_chunk_size=args.eval_chunk_size, seed=args.seed)
  except ValueError as error:
    raise cli.UsageError(str(error)) from None
  out = args.out or Path("runs") / f"harden-{args.env}-eps{args.epsilon:g}-{preset}"
  cli.check_folder(out, command="harden", resume=args.resume, overwrite=args.overwrite)
  if args.resume and (out / PLAN_FILE).is_file() and \
      json.loads((out / PLAN_FILE).read_text()).get("plan") != plan.to_json():
    raise cli.UsageError(f"{out} holds a run with another plan (env, ε, preset, defenses, …): use the same arguments")
  return plan, out


def main(argv: list[str] | None = None) -> int:
  args = build_parser().parse_args(argv)
  try:
    plan, out = _plan(args)
  except (ValueError, FileNotFoundError) as error:
    return cli.report_error(error)

  cli.enable_cache(args.cache_dir)
  from mjx_attack import provenance
  from mjx_attack.harden.pacing import Pacer
  from mjx_attack.harden.pipeline import run_pipeline

  cli.create_folder(out, overwrite=args.overwrite)
  if not (out / PLAN_FILE).is_file():
    provenance.write_json(out / PLAN_FILE, {"plan": plan.to_json(), **provenance.provenance()})
  pacer = Pacer(args.max_minutes * 60 if args.max_minutes > 0 else None, plan.unit_estimates_s)
  progress = cli.Progress(args.quiet)
  with cli.StopFlag(on_stop=pacer.stop) as stop:  # no unit starts after a signal, a search stops after its chunk
    outcome = run_pipeline(plan, out, pacer, log=progress.line)
  done = ", ".join(f"{u['kind']} {u['seconds']:.0f} s" for u in pacer.log) or "nothing"
  if outcome["status"] != "complete":
    if stop.stopped:
      print(f"stopped before {outcome['next']} (this piece: {done})", flush=True)
      return cli.interrupted()
    print(f"paused before {outcome['next']} (this piece: {done}); run the same command with --resume to continue",
          flush=True)
    return cli.PAUSED
  print(f"wrote {outcome['report']} (this piece: {done})", flush=True)
  for label, result in outcome["robustness"]["policies"].items():
    goal = result["goal"]
    if label != outcome["robustness"]["reference"]:
      print(f"  {label}: goal {'met' if goal['met'] else 'not met'} (retained {goal['retained_fraction']}, "
            f"return drop {goal['return_drop_fraction']})", flush=True)
  return cli.DONE


def console_main() -> None:
  """The console script: :func:`main` on ``sys.argv``, the process ended as every CLI ends it
  (:func:`mjx_attack.cli.exit_process`: at once after an interruption)."""
  cli.exit_process(main())


if __name__ == "__main__":
  console_main()
