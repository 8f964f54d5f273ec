"""Harden a victim against joint-torque attacks, and prove it with a fresh attack.

    python -m mjx_attack.harden --env ant --epsilon 0.3 --scale cpu --out /tmp/harden   # toy sizes
    python -m mjx_attack.harden --env ant --epsilon 0.3 --scale gpu --out runs/harden-ant --resume

Trains the defenses (randomized torque gains; adversarial rounds of DE attack →
PPO), then attacks the original and every hardened policy afresh at ε = 0.1 …
0.5, and writes into ``--out``: ``random_gains/`` and ``adversarial/policy/``
(Brax checkpoint, ``metadata.json`` with the defense, ``quality.json``),
``adversarial/rounds.json``, ``robustness.json``, ``report.md`` and its figures.

Work comes in units (a PPO run, an attack, a piece of the fresh attack), each
kept on disk. A call stops starting units when ``--max-minutes`` would be
exceeded and exits with status 3: run the same command with ``--resume`` to
continue. Status 0: the report is written. SIGTERM / Ctrl-C stop at the next
unit (a search: after its chunk, checkpointed).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

PAUSED = 3
PLAN_FILE = "harden.json"


def build_parser() -> argparse.ArgumentParser:
  from mjx_attack.harden.plan import DEFENSES, SCALES, STARTS

  p = argparse.ArgumentParser(prog="python -m mjx_attack.harden", description=__doc__.splitlines()[0],
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
  p.add_argument("--env", default="ant", help="robot: ant or humanoid")
  p.add_argument("--epsilon", type=float, default=0.3, help="ε of the defenses' training perturbations")
  p.add_argument("--scale", default="cpu", choices=SCALES, help="sizes (see mjx_attack.harden.plan)")
  p.add_argument("--start", default="shipped", choices=STARTS, help="continue the shipped policy or train anew")
  p.add_argument("--policy", help="the original policy: shipped name or checkpoint folder (None: the robot's)")
  p.add_argument("--defenses", nargs="+", default=list(DEFENSES), choices=DEFENSES)
  p.add_argument("--max-rounds", type=int, help="adversarial PPO rounds at most (None: the scale's)")
  p.add_argument("--eval-generations", type=int,
                 help="DE generations of the fresh attack (None: the scale's; gpu: 30, the paper preset)")
  p.add_argument("--eval-chunk-size", type=int,
                 help="rollouts the fresh attack steps at once, if device memory runs out (None: all)")
  p.add_argument("--seed", type=int, default=0, help="training seed (the fresh attack has its own)")
  p.add_argument("--out", type=Path, help="run folder (None: runs/harden-<env>-eps<ε>-<scale>)")
  p.add_argument("--resume", action="store_true", help="continue the run in --out (or start it)")
  p.add_argument("--max-minutes", type=float, default=8.0,
                 help="start no unit that would end after this many minutes (0: no limit)")
  p.add_argument("--compile-cache", type=Path, help="persistent XLA compilation cache folder, reused by later pieces (None: off)")
  return p


def main(argv: list[str] | None = None) -> int:
  parser = build_parser()
  args = parser.parse_args(argv)
  for name in ("max_rounds", "eval_generations", "eval_chunk_size"):
    value = getattr(args, name)
    if value is not None and value < 1:
      parser.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
  if args.max_minutes < 0:
    parser.error(f"--max-minutes must be >= 0, got {args.max_minutes}")
  from mjx_attack.harden.plan import make_plan

  try:
    plan = make_plan(args.scale, args.env, args.epsilon, start=args.start, policy=args.policy,
                     defenses=tuple(dict.fromkeys(args.defenses)), max_rounds=args.max_rounds,
                     eval_generations=args.eval_generations, eval_chunk_size=args.eval_chunk_size,
                     seed=args.seed)
  except ValueError as error:
    parser.error(str(error))
  out = args.out or Path("runs") / f"harden-{args.env}-eps{args.epsilon:g}-{args.scale}"
  plan_file = out / PLAN_FILE
  if plan_file.is_file():
    if not args.resume:
      parser.error(f"{out} holds a hardening run: pass --resume to continue it, or choose another --out")
    saved = json.loads(plan_file.read_text())
    if saved.get("plan") != plan.to_json():
      parser.error(f"{out} holds a run with another plan (env, ε, scale, defenses, …): use the same arguments")

  import jax

  if args.compile_cache is not None:
    jax.config.update("jax_compilation_cache_dir", str(args.compile_cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
  from mjx_attack import provenance
  from mjx_attack.harden.pacing import Pacer
  from mjx_attack.harden.pipeline import run_pipeline

  out.mkdir(parents=True, exist_ok=True)
  if not plan_file.is_file():
    provenance.write_json(plan_file, {"plan": plan.to_json(), **provenance.provenance()})
  pacer = Pacer(args.max_minutes * 60 if args.max_minutes > 0 else None, plan.unit_estimates_s)
  for number in (signal.SIGINT, signal.SIGTERM):
    signal.signal(number, lambda *_: pacer.stop())
  outcome = run_pipeline(plan, out, pacer, log=lambda line: print(line, flush=True))
  done = ", ".join(f"{u['kind']} {u['seconds']:.0f} s" for u in pacer.log) or "nothing"
  if outcome["status"] != "complete":
    print(f"paused before {outcome['next']} (this piece: {done}); run the same command with --resume to continue",
          flush=True)
    return PAUSED
  print(f"wrote {outcome['report']} (this piece: {done})", flush=True)
  for label, result in outcome["robustness"]["policies"].items():
    goal = result["goal"]
    if label != outcome["robustness"]["reference"]:
      print(f"  {label}: goal {'met' if goal['met'] else 'not met'} (retained {goal['retained_fraction']}, "
            f"return drop {goal['return_drop_fraction']})", flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
