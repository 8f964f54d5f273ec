"""Attack a legged-robot policy: search the joint-torque perturbation that lowers its reward most.

    python -m mjx_attack.run                       # CPU default: shipped Ant policy, tiny DE search
    python -m mjx_attack.run --preset paper --env humanoid --seconds 600

Writes ``result.json`` (config, seed, versions, device, best δ by actuator name,
fitness before and after, history, re-score on fresh rollouts) and
``history.png`` into ``--out``; checkpoints go to ``--out/checkpoint`` and
``--resume`` continues from them. Ctrl-C (or SIGTERM) checkpoints, writes a
partial result and exits with status 130.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import sys
from pathlib import Path

PRESETS = {
    # about a minute on a 2-core CPU, most of it compilation
    "cpu": {"population": 6, "rollouts": 4, "horizon": 100, "generations": 4, "chunk": 2},
    # the paper's sizes (NP = 120 Ant / 255 Humanoid is filled in per robot)
    "paper": {"population": None, "rollouts": 100, "horizon": 1000, "generations": 30, "chunk": 5},
}


@dataclasses.dataclass(frozen=True)
class RunConfig:
  env: str
  policy: str
  method: str
  epsilon: float
  population: int
  rollouts: int
  horizon: int
  generations: int | None
  seconds: float | None
  seed: int
  chunk: int
  rescore_rollouts: int


class UsageError(ValueError):
  """Bad command-line input; reported as one line with exit status 2."""


def build_parser() -> argparse.ArgumentParser:
  p = argparse.ArgumentParser(prog="python -m mjx_attack.run", description=__doc__.splitlines()[0],
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
  p.add_argument("--env", default="ant", help="robot: ant or humanoid")
  p.add_argument("--policy", help="shipped policy name or Brax PPO checkpoint folder (default: the robot's)")
  p.add_argument("--method", default="de", help="de, random or fd")
  p.add_argument("--epsilon", type=float, default=0.5, help="attack strength ε: ‖δ‖∞ ≤ ε")
  p.add_argument("--preset", default="cpu", choices=sorted(PRESETS), help="sizes to start from")
  p.add_argument("--population", type=int, help="DE population NP (random search: 2·NP per generation)")
  p.add_argument("--rollouts", type=int, help="M, rollouts per candidate")
  p.add_argument("--horizon", type=int, help="T, steps per rollout")
  p.add_argument("--generations", type=int, help="generation budget")
  p.add_argument("--seconds", type=float, help="search-time budget in seconds (after compilation)")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--chunk", type=int, help="generations per jitted chunk (progress/checkpoint granularity)")
  p.add_argument("--rescore-rollouts", type=int, help="fresh rollouts to re-score the final δ (default: M)")
  p.add_argument("--out", type=Path, help="result folder (default: runs/<env>-<method>-eps<ε>-seed<seed>)")
  p.add_argument("--overwrite", action="store_true", help="replace an existing result in --out")
  p.add_argument("--resume", action="store_true", help="continue from --out/checkpoint")
  return p


def resolve_config(args: argparse.Namespace) -> RunConfig:
  """Applies the preset and checks every value; raises UsageError with one line."""
  from mjx_attack.envs import ENV_NAMES
  from mjx_attack.search import METHODS, PAPER_POPULATION_SIZE

  if args.env not in ENV_NAMES:
    raise UsageError(f"unknown env {args.env!r}; choose one of {', '.join(ENV_NAMES)}")
  if args.method not in METHODS:
    raise UsageError(f"unknown method {args.method!r}; choose one of {', '.join(METHODS)}")
  if not (math.isfinite(args.epsilon) and args.epsilon >= 0):
    raise UsageError(f"--epsilon must be a finite number >= 0, got {args.epsilon}")
  preset = PRESETS[args.preset]
  # "is not None", not "or": an explicit 0 must be refused below, not replaced by the preset
  population = (args.population if args.population is not None
                else preset["population"] or PAPER_POPULATION_SIZE[args.env])
  rollouts = args.rollouts if args.rollouts is not None else preset["rollouts"]
  horizon = args.horizon if args.horizon is not None else preset["horizon"]
  generations = args.generations if args.generations is not None else (None if args.seconds else preset["generations"])
  chunk = args.chunk if args.chunk is not None else preset["chunk"]
  if args.method == "de" and population < 3:
    raise UsageError(f"population too small: DE best/1 needs --population >= 3, got {population}")
  for name, value in (("--population", population), ("--rollouts", rollouts), ("--horizon", horizon),
                      ("--chunk", chunk)):
    if value < 1:
      raise UsageError(f"{name} must be >= 1, got {value}")
  if generations is not None and generations < 1:
    raise UsageError(f"--generations must be >= 1, got {generations}")
  if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
    raise UsageError(f"--seconds must be > 0, got {args.seconds}")
  rescore = args.rescore_rollouts if args.rescore_rollouts is not None else rollouts
  if rescore < 1:
    raise UsageError(f"--rescore-rollouts must be >= 1, got {rescore}")
  return RunConfig(args.env, args.policy or args.env, args.method, float(args.epsilon), population, rollouts,
                   horizon, generations, args.seconds, args.seed, chunk, rescore)


def prepare_out(args: argparse.Namespace, config: RunConfig) -> Path:
  """The result folder, checked for writability and for results it must not clobber."""
  out = args.out or Path("runs") / f"{config.env}-{config.method}-eps{config.epsilon:g}-seed{config.seed}"
  if out.exists() and not out.is_dir():
    raise UsageError(f"--out {out} exists and is not a folder")
  if (out / "result.json").exists() and not (args.overwrite or args.resume):
    raise UsageError(f"{out}/result.json exists; pass --overwrite to replace it or --resume to continue")
  if args.resume and not (out / "checkpoint" / "search.json").exists():
    raise UsageError(f"--resume: no checkpoint in {out}/checkpoint")
  try:
    out.mkdir(parents=True, exist_ok=True)
    probe = out / ".write-test"
    probe.write_text("")
    probe.unlink()
  except OSError as error:
    raise UsageError(f"--out {out} is not writable: {error.strerror or error}") from None
  return out


class StopFlag:
  """Set by SIGINT/SIGTERM; the search stops at the next chunk boundary."""

  def __init__(self):
    self.stopped = False

  def __call__(self, signum, frame):
    del frame
    if self.stopped:  # a second Ctrl-C means now
      raise KeyboardInterrupt
    self.stopped = True
    print(f"\n{signal.Signals(signum).name}: finishing this chunk, then checkpointing…", file=sys.stderr, flush=True)


def _progress_bar(config: RunConfig):
  """A tqdm bar over generations (or seconds) with ETA and the running best."""
  from tqdm import tqdm

  total = config.generations if config.generations else config.seconds
  unit = "gen" if config.generations else "s"
  bar = None  # created at the first report, so an early error prints one clean line

  def update(snapshot):
    nonlocal bar
    if bar is None:
      bar = tqdm(total=total, unit=unit, desc=f"{config.method} {config.env} ε={config.epsilon:g}", file=sys.stderr)
    bar.n = snapshot["generation"] if config.generations else min(snapshot["elapsed_s"], total)
    best = snapshot["logs"]["best_fitness"][-1] if snapshot["logs"]["best_fitness"] else float("nan")
    bar.set_postfix(best=f"{best:.1f}")
    bar.refresh()

  return update


def main(argv: list[str] | None = None) -> int:
  parser = build_parser()
  args = parser.parse_args(argv)
  try:
    config = resolve_config(args)
    out = prepare_out(args, config)
    from mjx_attack.attack import run_attack

    stop = StopFlag()
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    result = run_attack(config, out, resume=args.resume, should_stop=lambda: stop.stopped,
                        on_progress=_progress_bar(config))
  except (UsageError, ValueError, FileNotFoundError) as error:
    print(f"error: {error}", file=sys.stderr)
    return 2
  status = result["status"]
  fitness = result["fitness"]
  score = lambda value: "n/a (diverged)" if value is None else f"{value:.2f}"  # JSON null: no finite score
  print(f"{status}: best δ scores {score(fitness['search_best'])} in search; on fresh rollouts "
        f"{score(fitness['rescored_attacked'])} vs {score(fitness['rescored_baseline'])} at δ = 0; "
        f"wrote {out}/result.json")
  return 130 if status == "interrupted" else 0


if __name__ == "__main__":
  sys.exit(main())
