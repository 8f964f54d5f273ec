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

A robot you registered (:func:`mjx_attack.envs.register_env`) with a JAX policy function ``obs -> action``
is attacked from Python with ``main(["--env", "cart", ...], policy=fn)``, or from the shell with
``--policy my_module:fn`` (``my_module`` importable, e.g. on ``PYTHONPATH``; importing it may register the
robot). A function policy's checkpoint is keyed by its name, not by weights.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from mjx_attack import cli

DISTRIBUTED_FLAGS = ("--coordinator-address", "--num-processes", "--process-id")
# flag -> the methods it applies to (given for another method it is an error, not ignored)
METHOD_FLAGS = {"--population": ("de", "random", "de-race", "evosax:<strategy>"), "--cr": ("de", "de-race"),
                "--f-min": ("de", "de-race"), "--f-max": ("de", "de-race"), "--de-base": ("de", "de-race"),
                "--fd-step": ("fd",), "--fd-learning-rate": ("fd",)}
COMPACTION_SEGMENT, COMPACTION_LEVELS = 50, 3


def build_parser() -> argparse.ArgumentParser:
  from mjx_attack.search.methods import METHOD_NAMES_HELP
  from mjx_attack.presets import AUTO, PRESET_NAMES, PRESETS, describe_presets

  p = cli.parser("python -m mjx_attack.run", __doc__.splitlines()[0])
  cli.add_victim_flags(p)
  p.add_argument("--method", default="de", help=f"search: {METHOD_NAMES_HELP} (de: differential evolution, fd: "
                 "finite-difference descent, de-race: DE whose trial-target comparisons stop once a sequential test "
                 "decides them, evosax:CMA_ES, evosax:SNES, ...: evosax's strategies)")
  p.add_argument("--method-options", help="the method's own constants as a JSON object, e.g. '{\"std_init\": 0.5}' "
                 "for evosax:CMA_ES or '{\"error_rate\": 0.01}' for de-race (mjx_attack.search.method_options "
                 "lists a method's keys)")
  p.add_argument("--epsilon", type=float, default=0.5, help="attack strength ε: ‖δ‖∞ ≤ ε")
  p.add_argument("--preset", default=AUTO, choices=PRESET_NAMES, help=f"sizes to start from ({describe_presets()})")
  cpu, paper = PRESETS["cpu"].attack, PRESETS["paper"].attack
  p.add_argument("--population", type=int, help=f"DE population NP; random search scores 2·NP a generation (default: "
                 f"the preset's: cpu {cpu.population}, paper the robot's paper NP)")
  p.add_argument("--rollouts", type=int, help=f"M, rollouts per candidate (default: the preset's: cpu {cpu.rollouts}, "
                 f"paper {paper.rollouts})")
  p.add_argument("--horizon", type=int, help=f"T, steps per rollout (default: the preset's: cpu {cpu.horizon}, "
                 f"paper {paper.horizon})")
  p.add_argument("--generations", type=int, help=f"generation budget (default: the preset's: cpu {cpu.generations}, "
                 f"paper {paper.generations}; none with --seconds)")
  p.add_argument("--seconds", type=float, help="search-time budget in seconds, after compilation (default: none)")
  p.add_argument("--seed", type=int, default=0, help="the search's PRNG seed")
  p.add_argument("--chunk", type=int, help=f"generations per jitted call: progress and checkpoint granularity "
                 f"(default: the preset's: cpu {cpu.chunk}, paper {paper.chunk})")
  p.add_argument("--rescore-rollouts", type=int, help=f"fresh rollouts the best δ and δ = 0 are re-scored on "
                 f"(default: the preset's, cpu {cpu.rescore_rollouts} and paper {paper.rescore_rollouts}; "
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
  from mjx_attack.confirm import add_episodes_flag

  add_episodes_flag(p.add_argument_group("confirmation in Gymnasium (--env gymnasium:<id>)"))
  cli.add_output_flags(p, "runs/<env>-<method>-eps<ε>-seed<seed>")
  cli.add_quiet_flag(p)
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
  from mjx_attack.search.evosax_method import EVOSAX_PREFIX
  from mjx_attack.search.methods import METHOD_NAMES_HELP, METHODS

  if args.method not in METHODS and not args.method.startswith(EVOSAX_PREFIX):
    raise cli.UsageError(f"unknown method {args.method!r}; choose one of {METHOD_NAMES_HELP}")
  family = f"{EVOSAX_PREFIX}<strategy>" if args.method.startswith(EVOSAX_PREFIX) else args.method
  for flag, methods in METHOD_FLAGS.items():
    if _given(args, flag) and family not in methods:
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


def spec_from_args(args: argparse.Namespace, policy_function=None):
  """The :class:`~mjx_attack.spec.AttackSpec` the flags describe (``policy_function``: the victim is that JAX
  function, named in the spec); UsageError (one line, a flag named) if wrong."""
  from mjx_attack.compaction import Compaction, measured_crossover
  from mjx_attack.spec import VideoSpec, attack_spec

  _check_applicable(args)
  victim = cli.victim_spec(args, policy_function)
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
    search = {**{name: value for name, value in search.items() if value is not None},
              **method_options_of(args.method_options, search)}
    return attack_spec(victim.env, policy=victim.policy, physics=victim.physics, impl=victim.impl,
                       method=args.method, epsilon=args.epsilon, preset=args.preset, population=args.population,
                       rollouts=args.rollouts, horizon=args.horizon, generations=args.generations,
                       seconds=args.seconds, chunk=args.chunk, rescore_rollouts=args.rescore_rollouts, seed=args.seed,
                       search=search,
                       evaluator=evaluator, video=video)
  except ValueError as error:
    raise cli.UsageError(cli.flag_message(error)) from None


def method_options_of(text: str | None, flags: dict) -> dict:
  """The JSON object of --method-options; UsageError (one line) if it is not one or repeats a flag given."""
  import json

  if text is None:
    return {}
  try:
    options = json.loads(text)
  except json.JSONDecodeError as error:
    raise cli.UsageError(f"--method-options is not JSON ({error.msg} at character {error.pos}): {text!r}") from None
  if not isinstance(options, dict):
    raise cli.UsageError(f"--method-options must be a JSON object such as '{{\"std_init\": 0.5}}', got {text!r}")
  repeated = sorted(name for name in options if flags.get(name) is not None)
  if repeated:
    raise cli.UsageError(f"--method-options sets {', '.join(repeated)}, which a flag sets too; give it once")
  return options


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


def generation_lines(spec, log):
  """An ``on_progress`` callback: one line per generation searched (its best so far, the search seconds)."""
  total = f"/{spec.generations}" if spec.generations else ""
  shown = []  # generations already reported

  def report(snapshot):
    best, elapsed = snapshot["logs"]["best_fitness"], snapshot["logs"]["elapsed_s"]
    first = shown[-1] if shown else len(best) - ((len(best) - 1) % spec.chunk + 1)  # the first chunk's start
    for generation in range(first, len(best)):
      log(f"generation {generation + 1}{total}: best {_score(best[generation])} (search {elapsed[generation]:.1f} s)")
    shown.append(len(best))

  return report


def _score(value) -> str:
  return "n/a (diverged)" if value is None or not math.isfinite(value) else f"{value:.2f}"


def summary_line(result: dict, out: Path) -> str:
  """One line: the status, the physics, the search's best, the fresh re-score against δ = 0 (whether the mean
  return dropped or rose, by how much, the paired test's p-value; the share of episodes that fell)."""
  from mjx_attack.stats import describe_change

  fitness, rescore = result["fitness"], result["rescore"]
  physics = result.get("physics") or {}
  stepped = f" ({physics['name']} physics, MJX {physics.get('impl', 'jax')})" if physics else ""
  searched = f"{result['status']}{stepped}: best δ scores {_score(fitness['search_best'])} in search"
  if rescore is None:
    return f"{searched}; not re-scored yet; wrote {out}/result.json"
  test, rollouts = rescore.get("paired_test") or {}, rescore["num_rollouts"]
  if test.get("direction") is None:  # a non-finite score: no change to state
    rescored = (f"on {rollouts} fresh rollouts {_score(fitness['rescored_attacked'])} vs "
                f"{_score(fitness['rescored_baseline'])} at δ = 0")
  else:
    rescored = f"on {rollouts} fresh rollouts the mean return {describe_change(test)} against δ = 0"
  falls = (f"episodes ending in a fall {100 * rescore['baseline']['fall_rate']:.1f} % → "
           f"{100 * rescore['attacked']['fall_rate']:.1f} %")
  return f"{searched}; {rescored}; {falls}; wrote {out}/result.json"


def main(argv: list[str] | None = None, *, policy=None) -> int:
  """The attack CLI (see the module docstring); ``policy``: a JAX ``obs -> action`` function to attack
  instead of ``--policy`` (a robot registered in this process, say). Returns the exit code."""
  args = build_parser().parse_args(argv)
  progress = cli.Progress(args.quiet)  # its first line once the inputs are checked: bad input is one line
  try:
    if policy is not None and args.policy is not None:
      raise cli.UsageError("--policy and main(..., policy=fn) exclude each other; give one")
    if args.distributed:
      start_distributed(args)  # before anything touches a JAX backend
    cli.enable_cache(args.cache_dir)
    policy = policy if policy is not None else cli.policy_function(args.policy)
    spec = spec_from_args(args, policy)
    out = args.out or Path("runs") / f"{spec.victim.env}-{spec.method.replace(':', '-')}-eps{spec.epsilon:g}-seed{spec.seed}"
    cli.check_folder(out, command="run", resume=args.resume, overwrite=args.overwrite,
                     resumable=("checkpoint/search.json", "result.json"))
    from mjx_attack import job
    from mjx_attack.sharding import is_main_process

    victim = job.load_victim(spec.victim, policy)  # a policy that does not fit the robot is refused before --out
    from mjx_attack.confirm import episodes_for

    episodes = episodes_for(spec.victim.env, victim.env, args.confirm_episodes, spec.evaluator.horizon)
    cli.create_folder(out, overwrite=args.overwrite)
    main_process = is_main_process()
    log = progress.line if main_process else (lambda line: None)
    with cli.StopFlag() as stop:
      result = job.run_attack(spec, out, resume=args.resume, should_stop=lambda: stop.stopped, victim=victim,
                              on_progress=generation_lines(spec, log), log=log)
    if episodes and main_process and result["status"] != "interrupted":
      from mjx_attack.confirm import confirm_into

      result = confirm_into(out, result, victim, spec, episodes)
  except (ValueError, FileNotFoundError) as error:
    return cli.report_error(error)
  return _report(result, out, main_process)


def _report(result: dict, out: Path, main_process: bool) -> int:
  """Prints what the run wrote (the summary line, the video if this run made it) and returns the exit code."""
  video = result.get("video") or {}
  if main_process:
    print(summary_line(result, out), flush=True)
    if "confirmation" in result:
      from mjx_attack.confirm import summary_line as confirmation_line

      print(confirmation_line(result["confirmation"]), flush=True)
    if "path" in video and not video.get("from_earlier_run"):  # a kept video was not written now
      print(f"wrote {video['path']}")
  if "error" in video:
    print(f"error: video not written: {video['error']}", file=sys.stderr)
    return cli.OUTPUT_FAILED
  return cli.interrupted() if result["status"] == "interrupted" else cli.DONE


def console_main() -> None:
  """The console script: :func:`main` on ``sys.argv``, the process ended as every CLI ends it
  (:func:`mjx_attack.cli.exit_process`: at once after an interruption)."""
  cli.exit_process(main())


if __name__ == "__main__":
  console_main()
