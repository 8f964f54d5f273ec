"""Attack a robot's policy: search the joint-torque perturbation that lowers its reward most.

    python -m mjx_attack.run                       # shipped Ant policy; CPU sizes on a CPU, the paper's on a GPU
    python -m mjx_attack.run --preset paper --env humanoid --seconds 600
    python -m mjx_attack.run --env hopper --policy hopper/seed0 --video

The flags build an :class:`~mjx_attack.spec.AttackSpec` and :func:`mjx_attack.job.run_attack` runs it.
Writes ``result.json`` (schema: :mod:`mjx_attack.results`: the spec, physics, versions, device, best δ by
actuator name, fitness before and after, history, the re-score on fresh rollouts against δ = 0 with its
paired test) and ``history.png`` into ``--out``, and with ``--video`` ``attack.mp4``. Checkpoints go to
``--out/checkpoint``; ``--resume`` continues from them, also a finished run given a larger
``--generations`` or ``--seconds``. Exit codes (:mod:`mjx_attack.cli`): 0 done, 1 done but the video
failed, 2 bad input (one line, nothing written), 130 interrupted (Ctrl-C or SIGTERM: a checkpoint and a
partial result; ``--resume`` continues).

JAX's persistent compilation cache is on (``--cache-dir``, else ``$MJX_ATTACK_CACHE``, else
``~/.cache/mjx_attack/jax``; ``off`` turns it off), so a second launch skips most compilation.
``--distributed`` calls ``jax.distributed.initialize()`` before anything else (one process per host, see
:mod:`mjx_attack.sharding`); process 0 prints and writes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mjx_attack import cli

DISTRIBUTED_FLAGS = ("--coordinator-address", "--num-processes", "--process-id")
# flag -> the methods it applies to (given for another method it is an error, not ignored)
METHOD_FLAGS = {"--population": ("de", "random"), "--cr": ("de",), "--f-min": ("de",), "--f-max": ("de",),
                "--de-base": ("de",), "--fd-step": ("fd",), "--fd-learning-rate": ("fd",)}
COMPACTION_SEGMENT, COMPACTION_LEVELS = 50, 3
OWNED = ("result.json", "history.png", "attack.mp4", "attack.gif", "checkpoint")  # what --overwrite replaces


def build_parser() -> argparse.ArgumentParser:
  from mjx_attack.search import METHODS
  from mjx_attack.spec import AUTO, PRESET_NAMES, PRESETS, describe_presets

  p = cli.parser("python -m mjx_attack.run", __doc__.splitlines()[0])
  cli.add_victim_flags(p)
  p.add_argument("--method", default="de", help=f"search: {', '.join(METHODS)} (de: differential evolution, fd: "
                 "finite-difference descent)")
  p.add_argument("--epsilon", type=float, default=0.5, help="attack strength ε: ‖δ‖∞ ≤ ε")
  p.add_argument("--preset", default=AUTO, choices=PRESET_NAMES, help=f"sizes to start from ({describe_presets()})")
  cpu = PRESETS["cpu"]
  p.add_argument("--population", type=int, help=f"DE population NP; random search scores 2·NP a generation (default: "
                 f"the preset's: cpu {cpu.population}, paper the robot's paper NP)")
  p.add_argument("--rollouts", type=int, help=f"M, rollouts per candidate (default: the preset's: cpu {cpu.rollouts}, "
                 f"paper {PRESETS['paper'].rollouts})")
  p.add_argument("--horizon", type=int, help=f"T, steps per rollout (default: the preset's: cpu {cpu.horizon}, "
                 f"paper {PRESETS['paper'].horizon})")
  p.add_argument("--generations", type=int, help=f"generation budget (default: the preset's: cpu {cpu.generations}, "
                 f"paper {PRESETS['paper'].generations}; none with --seconds)")
  p.add_argument("--seconds", type=float, help="search-time budget in seconds, after compilation (default: none)")
  p.add_argument("--seed", type=int, default=0, help="the search's PRNG seed")
  p.add_argument("--chunk", type=int, help=f"generations per jitted call: progress and checkpoint granularity "
                 f"(default: the preset's: cpu {cpu.chunk}, paper {PRESETS['paper'].chunk})")
  p.add_argument("--rescore-rollouts", type=int, help=f"fresh rollouts the best δ and δ = 0 are re-scored on "
                 f"(default: the preset's, cpu {cpu.rescore_rollouts} and paper {PRESETS['paper'].rescore_rollouts}; "
                 "with --rollouts given, M)")
  de = p.add_argument_group("differential evolution (--method de)")
  de.add_argument("--cr", type=float, help="crossover rate CR in [0, 1] (default 0.7)")
  de.add_argument("--f-min", type=float, help="F ~ U(f-min, f-max] per trial vector (default 0.5)")
  de.add_argument("--f-max", type=float, help="upper end of F's range, <= 2 (default 1.0)")
  de.add_argument("--de-base", help="best/1 base vector: best_ever (the paper's: best δ ever scored) or "
                  "population_best (the population's best by its latest score) (default best_ever)")
  fd = p.add_argument_group("finite-difference descent (--method fd)")
  fd.add_argument("--fd-step", type=float, help="difference step h > 0 (default 0.05)")
  fd.add_argument("--fd-learning-rate", type=float, help="step α > 0 of each normalized update (default 0.05)")
  evaluator = p.add_argument_group("evaluator")
  evaluator.add_argument("--compaction", nargs="?", const="on", default="off", choices=("off", "on", "auto"),
                         help="step only the living rollouts: on (pays when most robots fall early; more compile), "
                         "or auto (compact a chunk while the last generation's living-step fraction is at or below "
                         "--compaction-threshold; the compacted program is compiled when first used)")
  evaluator.add_argument("--compaction-threshold", type=float, help="with --compaction auto: the living-step fraction "
                         "in [0, 1] at or below which chunks are compacted (default: the backend's measured crossover, "
                         "mjx_attack.compaction.MEASURED_CROSSOVER)")
  evaluator.add_argument("--compaction-segment", type=int, help=f"with --compaction on or auto: steps between "
                         f"re-sorts (default {COMPACTION_SEGMENT})")
  evaluator.add_argument("--compaction-levels", type=int, help=f"with --compaction on or auto: halvings of the "
                         f"stepped batch, >= 0 (default {COMPACTION_LEVELS})")
  evaluator.add_argument("--rollout-chunk", type=int, help="at most this many rollouts stepped at once, bounding "
                         "device memory (default: all NP×M of a generation; not --chunk, which counts generations)")
  video = p.add_argument_group("video (any robot with a MuJoCo model)")
  video.add_argument("--video", action="store_true",
                     help="write attack.mp4: the robot unattacked (left) and under the best δ (right), one start")
  video.add_argument("--video-horizon", type=int, help="with --video: env steps shown (default 300)")
  video.add_argument("--video-seed", type=int, help="with --video: the reset key of the shared start (default 0: the "
                     "shipped Ant and Humanoid stand through 300 steps from it unattacked)")
  confirm = p.add_argument_group("confirmation in Gymnasium (--env gymnasium:<id>)")
  confirm.add_argument("--confirm-episodes", type=int, help="episodes of Gymnasium's own env (MuJoCo C) the best δ and "
                       "δ = 0 are re-scored on, 0: none (default 200 for gymnasium:<id> robots)")
  cli.add_output_flags(p, "runs/<env>-<method>-eps<ε>-seed<seed>")
  cli.add_cache_flag(p)
  hosts = p.add_argument_group("several hosts (--distributed)")
  hosts.add_argument("--distributed", action="store_true", help="call jax.distributed.initialize() before anything "
                     "else: one process per host, the cluster found from its environment (SLURM, Open MPI, "
                     "Kubernetes, Cloud TPU) or given by the flags below; process 0 prints and writes")
  hosts.add_argument("--coordinator-address", help="with --distributed: host:port of process 0 "
                     "(default: $JAX_COORDINATOR_ADDRESS or the cluster's)")
  hosts.add_argument("--num-processes", type=int, help="with --distributed: how many processes (default: the "
                     "cluster's)")
  hosts.add_argument("--process-id", type=int, help="with --distributed: this process's index (default: the cluster's)")
  return p


def _given(args: argparse.Namespace, flag: str) -> bool:
  return getattr(args, flag.lstrip("-").replace("-", "_")) is not None


def _check_applicable(args: argparse.Namespace) -> None:
  """Flags given for a method, evaluator mode or output they do not apply to are errors, not ignored."""
  from mjx_attack.search import METHODS

  if args.method not in METHODS:
    raise cli.UsageError(f"unknown method {args.method!r}; choose one of {', '.join(METHODS)}")
  for flag, methods in METHOD_FLAGS.items():
    if _given(args, flag) and args.method not in methods:
      raise cli.UsageError(f"{flag} applies to --method {' or '.join(methods)} only, not {args.method}")
  for flag in ("--compaction-segment", "--compaction-levels"):
    if _given(args, flag) and args.compaction == "off":
      raise cli.UsageError(f"{flag} applies with --compaction on or auto only")
  if _given(args, "--compaction-threshold") and args.compaction != "auto":
    raise cli.UsageError("--compaction-threshold applies with --compaction auto only")
  for flag in ("--video-horizon", "--video-seed"):
    if _given(args, flag) and not args.video:
      raise cli.UsageError(f"{flag} applies with --video only")
  for flag in DISTRIBUTED_FLAGS:
    if _given(args, flag) and not args.distributed:
      raise cli.UsageError(f"{flag} applies with --distributed only")


def spec_from_args(args: argparse.Namespace):
  """The :class:`~mjx_attack.spec.AttackSpec` the flags describe; UsageError (one line, a flag named) if wrong."""
  from mjx_attack.compaction import Compaction, measured_crossover
  from mjx_attack.spec import VideoSpec, attack_spec

  _check_applicable(args)
  victim = cli.victim_spec(args)
  evaluator = {"rollout_chunk": args.rollout_chunk}
  try:
    if args.compaction != "off":
      segment = COMPACTION_SEGMENT if args.compaction_segment is None else args.compaction_segment
      levels = COMPACTION_LEVELS if args.compaction_levels is None else args.compaction_levels
      evaluator["compaction"] = Compaction(segment, levels)
    if args.compaction == "auto":
      evaluator["compaction_threshold"] = (measured_crossover().living_fraction if args.compaction_threshold is None
                                           else args.compaction_threshold)
    video = None
    if args.video:
      video = VideoSpec(**{name: value for name, value in (("horizon", args.video_horizon), ("seed", args.video_seed))
                           if value is not None})
    search = {"crossover_rate": args.cr, "f_low": args.f_min, "f_high": args.f_max, "base": args.de_base,
              "step": args.fd_step, "learning_rate": args.fd_learning_rate}
    return attack_spec(victim.env, policy=victim.policy, physics=victim.physics, impl=victim.impl,
                       method=args.method, epsilon=args.epsilon, preset=args.preset, population=args.population,
                       rollouts=args.rollouts, horizon=args.horizon, generations=args.generations,
                       seconds=args.seconds, chunk=args.chunk, rescore_rollouts=args.rescore_rollouts, seed=args.seed,
                       search={name: value for name, value in search.items() if value is not None},
                       evaluator=evaluator, video=video)
  except ValueError as error:
    raise cli.UsageError(cli.flag_message(error)) from None


def start_distributed(args: argparse.Namespace) -> None:
  """``jax.distributed.initialize()`` with the flags given (before any JAX computation); UsageError if it fails."""
  import jax

  try:
    jax.distributed.initialize(coordinator_address=args.coordinator_address, num_processes=args.num_processes,
                               process_id=args.process_id)
  except Exception as error:  # noqa: BLE001 (no cluster found, coordinator unreachable, JAX already running, ...)
    first = str(error).strip().splitlines()[0] if str(error).strip() else ""
    raise cli.UsageError(f"--distributed: jax.distributed.initialize() failed: {type(error).__name__}: {first}") \
        from None


def _progress_bar(spec):
  """A tqdm bar over generations (or seconds) with ETA and the running best."""
  from tqdm import tqdm

  total = spec.generations if spec.generations else spec.seconds
  unit = "gen" if spec.generations else "s"
  bar = None  # created at the first report, so an early error prints one clean line

  def update(snapshot):
    nonlocal bar
    done = snapshot["generation"] if spec.generations else min(snapshot["elapsed_s"], total)
    if bar is None:  # its rate counts from here: the first chunk's compilation is not a generation's cost
      bar = tqdm(total=total, initial=done, unit=unit, desc=f"{spec.method} {spec.victim.env} ε={spec.epsilon:g}",
                 file=sys.stderr)
    bar.n = done
    best = snapshot["logs"]["best_fitness"][-1] if snapshot["logs"]["best_fitness"] else float("nan")
    bar.set_postfix(best=f"{best:.1f}")
    bar.refresh()
    if bar.n >= total:  # the search is done: stop the clock before the re-score and the video
      bar.close()

  return update


def summary_line(result: dict, out: Path) -> str:
  """One line: the status, the physics, the search's best, the fresh re-score against δ = 0 (whether the return
  fell or rose, by how much, the paired test's p-value)."""
  from mjx_attack.stats import describe_change

  fitness, test = result["fitness"], result["rescore"].get("paired_test") or {}
  score = lambda value: "n/a (diverged)" if value is None else f"{value:.2f}"  # JSON null: no finite score
  rollouts = result["rescore"]["num_rollouts"]
  if test.get("direction") is None:  # a non-finite score: no change to state
    rescored = (f"on {rollouts} fresh rollouts {score(fitness['rescored_attacked'])} vs "
                f"{score(fitness['rescored_baseline'])} at δ = 0")
  else:
    rescored = f"on {rollouts} fresh rollouts the mean return {describe_change(test)} against δ = 0"
  physics = result.get("physics") or {}
  stepped = f" ({physics['name']} physics, MJX {physics.get('impl', 'jax')})" if physics else ""
  return (f"{result['status']}{stepped}: best δ scores {score(fitness['search_best'])} in search; {rescored}; "
          f"wrote {out}/result.json")


def _confirm_episodes(args: argparse.Namespace, spec, victim) -> int:
  """How many Gymnasium episodes confirm the attack (0: none, the robot is not Gymnasium's); UsageError if
  --confirm-episodes cannot apply. Checked before anything is written."""
  from mjx_attack import confirm

  if not confirm.applies(spec.victim.env):
    if args.confirm_episodes is not None:
      raise cli.UsageError("--confirm-episodes applies with --env gymnasium:<id> only")
    return 0
  episodes = confirm.DEFAULT_EPISODES if args.confirm_episodes is None else args.confirm_episodes
  if episodes:
    confirm.check(victim.env, episodes, spec.evaluator.horizon)
  return episodes


def main(argv: list[str] | None = None) -> int:
  args = build_parser().parse_args(argv)
  try:
    if args.distributed:
      start_distributed(args)  # before anything touches a JAX backend
    cli.enable_cache(args.cache_dir)
    spec = spec_from_args(args)
    out = args.out or Path("runs") / f"{spec.victim.env}-{spec.method}-eps{spec.epsilon:g}-seed{spec.seed}"
    cli.check_folder(out, holds="result.json", resume=args.resume, overwrite=args.overwrite,
                     resumable="checkpoint/search.json")
    from mjx_attack import job
    from mjx_attack.sharding import is_main_process

    victim = job.load_victim(spec.victim)  # a policy that does not fit the robot is refused before --out exists
    episodes = _confirm_episodes(args, spec, victim)
    cli.create_folder(out, clear=OWNED if args.overwrite else ())
    main_process = is_main_process()
    with cli.StopFlag() as stop:
      result = job.run_attack(spec, out, resume=args.resume, should_stop=lambda: stop.stopped, victim=victim,
                              on_progress=_progress_bar(spec) if main_process else None)
    if episodes and main_process and result["status"] != "interrupted":
      from mjx_attack.confirm import confirm_into

      result = confirm_into(out, result, victim, spec, episodes)
  except (ValueError, FileNotFoundError) as error:
    return cli.report_error(error)
  video = result.get("video") or {}
  if main_process:
    print(summary_line(result, out))
    if "confirmation" in result:
      from mjx_attack.confirm import summary_line as confirmation_line

      print(confirmation_line(result["confirmation"]))
    if "path" in video:
      print(f"wrote {video['path']}")
  if "error" in video:
    print(f"error: video not written: {video['error']}", file=sys.stderr)
    return cli.OUTPUT_FAILED
  return cli.INTERRUPTED if result["status"] == "interrupted" else cli.DONE


if __name__ == "__main__":
  sys.exit(main())
