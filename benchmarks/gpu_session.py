"""The GPU work as one resumable queue of time-boxed batch jobs (--budget-s, --deadline-s).

    python -m benchmarks.gpu_session --plan queue --state DIR --out $OUT [--resume-from ARCHIVES]
    python -m benchmarks.gpu_session --plan queue --status [--state DIR | --resume-from ARCHIVES]
    python -m benchmarks.gpu_session --redo STAGE [STAGE ...] --resume-from ARCHIVES --out ARCHIVES

Meant for machines lent in bounded jobs, say under a batch scheduler's wall-time
limit: each job runs what fits, stops in time and packs its state for the next.
A plan is a list of stages; a stage is one or more commands run one after
another. Each job runs the first unfinished stages that fit its budget
(``--budget-s``; a stage that does not fit waits, and later ones that fit go
first), kills what still runs at ``--deadline-s`` (SIGTERM, then SIGKILL after
``--grace-s``) and packs the state folder into ``$OUT`` as ``state.tgz`` (split
into ``state.tgz.00``, ``.01``, … when it outgrows ``--max-archive-mb``; at most
``--max-archives`` files and ``--max-state-mb`` in all, the largest files left
out first). Given to the next job as ``--resume-from``, the archives are
unpacked into ``--state``: finished stages are skipped. A resumable stage
(the reproduction, the hardening) checkpoints its searches every chunk and gets
the seconds left before the deadline, so a job that ends it mid-way leaves a
state the next job continues; exit status 3 means "paused, run again". A stage
that fails is retried in later jobs, ``--max-attempts`` times in all.

Plans: ``bench`` (the measurement job: physics cost per robot × setting ×
impl, the generation against MuJoCo C, the evaluator's overhead over raw MJX,
compaction's crossover), ``race`` (the search race), ``reproduce`` (the
paper's claims, budgeted in :mod:`mjx_attack.reproduce.scale`), ``harden``
(the defenses at ε = 0.3), and ``queue``: all of them in that order.
``--status`` prints what is done, what is next, the GPU time each stage is
expected to take (from the committed rates, or from this queue's own
measurements once they exist), the targets and each result against them
(:mod:`benchmarks.gpu_status`). ``--redo`` marks stages whose benchmark changed
to run again (their earlier runs stay in the record), in a state's archives,
without running anything. Every stage expects MuJoCo Warp on a CUDA GPU
(``pip install ".[warp]"``): that is what the queue measures.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import os
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from benchmarks.gpu_status import (RECORD, check_compaction, check_engine, check_generation, check_harden,
                                   check_race, check_race_warm, check_reproduction, harden_estimate_s,
                                   read_json, reproduction_left_s, status_lines)

PY = sys.executable
ROOT = Path(__file__).resolve().parents[1]
PAUSED = 3  # exit status of a resumable command that stopped with work left
MIB = 1024 * 1024
SCRATCH = "scratch"  # a folder of the state that is not carried
COMPILE_CACHE = "compile-cache"  # JAX's compilation cache and Warp's kernels, carried: a later call loads them
# Every command compiles into the carried caches unless its stage names others.
CACHE_ENV = (("MJX_ATTACK_CACHE", "{state}/" + COMPILE_CACHE + "/jax"),
             ("JAX_COMPILATION_CACHE_DIR", "{state}/" + COMPILE_CACHE + "/jax"),
             ("WARP_CACHE_PATH", "{state}/" + COMPILE_CACHE + "/warp"))


@dataclasses.dataclass(frozen=True)
class Stage:
  """Commands run one after another. In an argument, ``{state}`` is the state folder, ``{scratch}`` a
  folder beside it that is not carried, ``{seconds_left}`` / ``{minutes_left}`` the time to the call's
  deadline less ``margin_s``.

  Attributes:
    estimate_s: GPU seconds the stage takes (a one-shot stage starts only if it fits the budget).
    resumable: its commands continue across calls (exit 3 or a kill at the deadline: run again).
    piece_s: a resumable stage starts only if this much budget is left.
    margin_s: kept back from ``{seconds_left}``: a search's chunk started before it ends in time.
    needs: stages that must be done first.
    env: environment variables of its commands (placeholders allowed).
    target: what its result is judged against (printed by --status).
    estimator: GPU seconds still to go, from the state and the measured rates (--status).
    check: its result against the target, read from the state (None: no result yet).
  """

  name: str
  commands: tuple[tuple[str, ...], ...]
  estimate_s: float = 0.0
  resumable: bool = False
  piece_s: float = 0.0
  margin_s: float = 0.0
  needs: tuple[str, ...] = ()
  env: tuple[tuple[str, str], ...] = ()
  target: str = ""
  estimator: Callable[[Path | None], float] | None = None
  check: Callable[[Path], str | None] | None = None


def _module(name: str, *args: str) -> tuple[str, ...]:
  return (PY, "-m", name, *args)


def _bench(name: str, *args: str, out: str = "{state}/bench") -> tuple[str, ...]:
  return _module(f"benchmarks.{name}", *args, "--out", out)


def _race(*args: str, out: str = "{state}/race") -> tuple[str, ...]:
  return _bench("search_race", *args, out=out)


def _reproduce(*envs: str, policy_seeds: tuple[int, ...] = ()) -> tuple[str, ...]:
  seeds = ("--policy-seeds", *map(str, policy_seeds)) if policy_seeds else ()
  return _module("mjx_attack.reproduce", "run", "--preset", "paper", "--resume", "--env", *envs, *seeds,
                 "--deadline-s", "{seconds_left}",
                 "--out", "{state}/reproduction")


# --- the plans -------------------------------------------------------------------------------------------

# The race's warm start: the engine's compiled programs from an earlier process, through JAX's cache.
WARM_CACHE = (("JAX_COMPILATION_CACHE_DIR", "{scratch}/jax-cache"), ("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0"),
              ("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0"))
GENERATION_TARGET = "a paper-sized Ant generation in the victim's physics ≥ 30× MuJoCo C on all cores, ≥ 300× on one"
RACE_TARGET = ("the engine reaches half the unattacked held-out return ≥ 50× sooner than scipy on all cores, "
               "< 30 s from launch cold")

BENCH = [
    Stage("physics-cost-ant", (_bench("physics_cost", "--robots", "ant", "--impls", "jax", "warp",
                                      out="{state}/bench/physics-ant"),), 240,
          target="env steps/s per setting × impl (the rates every estimate here uses)"),
    Stage("physics-cost-humanoid", (_bench("physics_cost", "--robots", "humanoid", "--impls", "jax", "warp",
                                           out="{state}/bench/physics-humanoid"),), 300,
          target="env steps/s per setting × impl"),
    Stage("generation", (_bench("generation"),), 180, target=GENERATION_TARGET, check=check_generation),
    Stage("engine", (_bench("engine", "--repeats", "2"),), 200,
          target="evaluator over raw MJX, one device through the sharded path: ≤ 2 %", check=check_engine),
    Stage("compaction", (_bench("compaction"),), 480, target="the living fraction below which compaction pays",
          check=check_compaction),
]
RACE_PARTS = ("race-engine", "race-engine-compacted", "race-evosax", "race-scipy", "race-one-core")
RACE = [
    Stage("race-engine", (_race("--contestants", "engine", "--no-merge"),), 210),
    Stage("race-engine-compacted", (_race("--contestants", "engine_compacted", "--no-merge"),), 230),
    Stage("race-evosax", (_race("--contestants", "evosax", "--no-merge"),), 210),
    Stage("race-scipy", (_race("--contestants", "scipy", "--no-merge"),), 200),
    Stage("race-one-core", (_race("--contestants", "one_core", "--no-merge"),), 160, needs=("race-engine",)),
    Stage("race-merge", (_race("--merge-only"),), 150, needs=RACE_PARTS, target=RACE_TARGET, check=check_race),
    Stage("race-engine-warm", (_race("--contestants", "engine", "--no-merge", "--seconds", "5",
                                     out="{scratch}/race-prime"),
                               _race("--contestants", "engine", out="{state}/race-warm")), 300, env=WARM_CACHE,
          target="the engine at half the unattacked return < 10 s from launch, warm", check=check_race_warm),
]
# The race to a deep target (≤ 30 % of the unattacked return), after the reproduction's claims: each engine
# contestant cold (no compilation cache), the first two warm too, scipy on every core with a longer cap, one core.
DEEP_RACE_CAP_S = 180
DEEP_RACE_ENGINE = ("engine", "de_race", "evosax", "evosax_CMA_ES", "evosax_SNES")
DEEP_RACE_TARGET = ("the best engine method ≤ 35 % of the unattacked return ≥ 1.5× sooner than the best evosax "
                    "strategy at its defaults and ≥ 50× sooner than scipy on all cores; ≤ 30 % within 120 s cold")


def _deep_race(contestant: str, cap_s: float = DEEP_RACE_CAP_S, out: str = "{state}/race-deep") -> tuple[str, ...]:
  return _race("--contestants", contestant, "--no-merge", "--cap-s", f"{cap_s:g}", out=out)


def _cold(stage_name: str) -> tuple[tuple[str, str], ...]:
  """A JAX compilation cache of the stage's own, empty when it starts: its contestant compiles cold whatever
  the carried cache holds."""
  folder = "{scratch}/cold-jax-" + stage_name
  return (("MJX_ATTACK_CACHE", folder), ("JAX_COMPILATION_CACHE_DIR", folder))


def _deep_race_check(state: Path) -> str | None:
  race = read_json(state / "race-deep" / "search_race.json")
  from benchmarks.search_race_report import headline_line

  return None if race is None else headline_line(race["headline"])


CLAIMS = ("reproduce-claims-ant", "reproduce-claims-humanoid")
# MuJoCo Warp builds its kernels at a machine's first execution, inside the search seconds of whichever
# contestant runs first. The prime builds them into the carried Warp cache (compiling in a JAX cache of its own),
# so every cold contestant starts alike: Warp's kernels built, as on any machine that ran the engine once, XLA cold.
DEEP_RACE_PRIME = Stage("race-deep-prime", (_deep_race("engine", 5, out="{scratch}/race-deep-kernels"),), 150,
                        needs=CLAIMS, env=_cold("race-deep-prime"))
DEEP_RACE = [
    DEEP_RACE_PRIME,
    *[Stage(f"race-deep-{c}", (_deep_race(c),), DEEP_RACE_CAP_S + 60, needs=(*CLAIMS, DEEP_RACE_PRIME.name),
            env=_cold(f"race-deep-{c}")) for c in DEEP_RACE_ENGINE],
    *[Stage(f"race-deep-{c}-warm", (_deep_race(c, 5, out="{scratch}/race-deep-prime"), _deep_race(f"{c}_warm")),
            DEEP_RACE_CAP_S + 120, needs=CLAIMS, env=WARM_CACHE) for c in DEEP_RACE_ENGINE[:2]],
    Stage("race-deep-scipy", (_deep_race("scipy", 420),), 480, needs=CLAIMS),
    Stage("race-deep-one-core", (_deep_race("one_core"),), 160, needs=("race-deep-engine",)),
]
DEEP_RACE.append(Stage("race-deep-merge", (_race("--merge-only", out="{state}/race-deep"),), 200,
                       needs=tuple(stage.name for stage in DEEP_RACE), target=DEEP_RACE_TARGET,
                       check=_deep_race_check))
# `reproduce run` selects robots and policy seeds, not tiers: a robot's claims stage also runs its F4–F5 unit
# (attribution-p0, under a GPU-minute) before the next robot's claims start.
CLAIMS_TIERS = ("claims", "joints")
REPRODUCE = [
    Stage("reproduce-claims-ant", (_reproduce("ant", policy_seeds=(0,)),), resumable=True, piece_s=240,
          margin_s=150, target="F1–F3 (and F4–F5) on Ant policy seed 0, three search seeds",
          estimator=lambda state: reproduction_left_s(state, ("ant",), CLAIMS_TIERS),
          check=lambda state: check_reproduction(state, "ant")),
    Stage("reproduce-claims-humanoid", (_reproduce("humanoid", policy_seeds=(0,)),), resumable=True, piece_s=300,
          margin_s=210, target="F1 and F3 (and F4–F5) on Humanoid policy seed 0, three search seeds",
          estimator=lambda state: reproduction_left_s(state, ("humanoid",), CLAIMS_TIERS),
          check=lambda state: check_reproduction(state, "humanoid")),
    Stage("reproduce-seeds", (_reproduce("ant", "humanoid"),), resumable=True, piece_s=300, margin_s=210,
          needs=("reproduce-claims-ant", "reproduce-claims-humanoid"),
          target="policy seeds 1–2 and the transfer, both robots",
          estimator=lambda state: reproduction_left_s(state, ("ant", "humanoid"), ("seeds", "transfer"))),
]
HARDEN = [
    Stage("harden-ant", (_module("mjx_attack.harden", "--env", "ant", "--epsilon", "0.3", "--preset", "paper",
                                 "--out", "{state}/harden-ant", "--resume", "--max-minutes", "{minutes_left}"),),
          resumable=True, piece_s=400, margin_s=30, estimator=harden_estimate_s, check=check_harden,
          target="at ε = 0.3 the hardened Ant keeps ≥ 80 % of its unattacked return under a fresh attack, "
                 "nominal drop ≤ 10 %"),
]
_CLAIMS_FIRST = [stage for stage in REPRODUCE if stage.name in CLAIMS]
PLANS: dict[str, list[Stage]] = {
    "bench": BENCH, "race": RACE, "reproduce": REPRODUCE, "harden": HARDEN,
    "queue": BENCH + RACE + _CLAIMS_FIRST + DEEP_RACE + [s for s in REPRODUCE if s not in _CLAIMS_FIRST] + HARDEN}


# --- running a call --------------------------------------------------------------------------------------


def _fill(text: str, state: Path, seconds_left: float) -> str:
  values = {"state": state, "scratch": state / SCRATCH, "seconds_left": f"{seconds_left:.0f}",
            "minutes_left": f"{seconds_left / 60:.2f}"}
  for name, value in values.items():
    text = text.replace(f"{{{name}}}", str(value))
  return text


def _stop(proc: subprocess.Popen, grace_s: float) -> None:
  """SIGTERM to the command's process group (it may stop at its next checkpoint), SIGKILL after ``grace_s``."""
  for sig, wait in ((signal.SIGTERM, grace_s), (signal.SIGKILL, None)):
    try:
      os.killpg(proc.pid, sig)
    except ProcessLookupError:
      return
    try:
      proc.wait(timeout=wait)
      return
    except subprocess.TimeoutExpired:
      continue


def run_stage(stage: Stage, state: Path, log_dir: Path, deadline: float, grace_s: float) -> dict:
  """Runs a stage's commands in order until one fails or ``deadline`` (perf_counter) passes; returns
  its status ('done', 'paused', 'killed' or 'failed'), exit codes (None: killed) and wall-clock."""
  start = time.perf_counter()
  codes, argvs = [], []
  for i, command in enumerate(stage.commands):
    seconds_left = max(1.0, deadline - time.perf_counter() - stage.margin_s)
    argv = [_fill(arg, state, seconds_left) for arg in command]
    env = dict(os.environ, PYTHONUNBUFFERED="1",
               **{k: _fill(v, state, seconds_left) for k, v in CACHE_ENV + stage.env})
    argvs.append(" ".join(argv))
    with open(log_dir / f"{stage.name}-{i}.log", "w") as log:
      proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
      try:
        codes.append(proc.wait(timeout=max(0.1, deadline - time.perf_counter())))
      except subprocess.TimeoutExpired:
        _stop(proc, grace_s)
        codes.append(None)
    if codes[-1] != 0:
      break
  last = codes[-1]
  status = ("done" if last == 0 and len(codes) == len(stage.commands) else "killed" if last is None
            else "paused" if last == PAUSED and stage.resumable else "failed")
  return {"status": status, "codes": codes, "wall_s": time.perf_counter() - start, "commands": argvs}


def run_plan(stages: list[Stage], state: Path, *, budget_s: float, deadline_s: float, grace_s: float,
             max_attempts: int, log: Callable[[str], None] = print) -> int:
  """One call: the stages not yet done that fit, in order; their record in ``state/done.json``.
  Returns 1 if a stage failed in this call, else 0."""
  start = time.perf_counter()
  log_dir = state / "logs"
  log_dir.mkdir(parents=True, exist_ok=True)
  (state / SCRATCH).mkdir(exist_ok=True)
  record = read_json(state / RECORD) or {}
  failed = 0
  for stage in stages:
    entry = record.setdefault(stage.name, {"status": "to run", "failures": 0, "gpu_s": 0.0, "runs": []})
    if entry["status"] == "done":
      log(f"[queue] {stage.name}: done in an earlier call")
      continue
    if entry["failures"] >= max_attempts:
      log(f"[queue] {stage.name}: failed {entry['failures']} times, not tried again (logs/{stage.name}-*.log)")
      continue
    waiting = [name for name in stage.needs if record.get(name, {}).get("status") != "done"]
    if waiting:
      log(f"[queue] {stage.name}: waits for {', '.join(waiting)}")
      continue
    left = budget_s - (time.perf_counter() - start)
    needed = stage.piece_s if stage.resumable else stage.estimate_s
    if needed > left:
      log(f"[queue] {stage.name}: needs ~{needed:.0f} s, {left:.0f} s left; a later call")
      continue
    log(f"[queue] {stage.name}: starting")
    if "estimate_s" not in entry:  # what the queue expected of the stage from here on, beside what it took
      entry["estimate_s"] = stage.estimator(state) if stage.estimator is not None else stage.estimate_s
      entry["spent_before_estimate_s"] = entry["gpu_s"]  # > 0 for a stage that ran before estimates were kept
    run = run_stage(stage, state, log_dir, start + deadline_s, grace_s)
    resumed = stage.resumable and run["status"] in ("paused", "killed")
    entry.update(status="in progress" if resumed else run["status"], gpu_s=entry["gpu_s"] + run["wall_s"])
    entry["failures"] += 0 if run["status"] == "done" or resumed else 1
    entry["runs"].append(run)
    _write_json(state / RECORD, record)
    log(f"[queue] {stage.name}: {run['status']} (exit codes {run['codes']}) in {run['wall_s']:.0f} s")
    for path in (log_dir / f"{stage.name}-{i}.log" for i in range(len(run["codes"]))):
      log(f"--- {path.name} (tail)\n" + "".join(path.read_text(errors="replace").splitlines(keepends=True)[-6:]))
    if run["status"] in ("failed", "killed") and not resumed:
      failed = 1
  return failed


def redo(state: Path, names: list[str], stages: list[Stage]) -> None:
  """Marks the stages ``names`` of ``state`` to run again: status 'to run', failures 0, no estimate (the next
  run makes its own); their earlier runs and GPU seconds stay in the record. Raises ValueError for a name that
  is not one of ``stages``."""
  known = [stage.name for stage in stages]
  unknown = [name for name in names if name not in known]
  if unknown:
    raise ValueError(f"no stage {', '.join(map(repr, unknown))} in this plan (its stages: {', '.join(known)})")
  record = read_json(state / RECORD) or {}
  for name in names:
    entry = record.setdefault(name, {"status": "to run", "failures": 0, "gpu_s": 0.0, "runs": []})
    entry.update(status="to run", failures=0)
    entry.pop("estimate_s", None)  # the next run records its own, beside the GPU seconds spent before it
    entry.pop("spent_before_estimate_s", None)
  _write_json(state / RECORD, record)


def _write_json(path: Path, payload: dict) -> None:
  temp = path.with_name(f".{path.name}.tmp")
  temp.write_text(json.dumps(payload, indent=2))
  temp.replace(path)


# --- carrying the state from call to call ----------------------------------------------------------------


def _tar_gz(state: Path, files: list[Path], left_out: list[str]) -> bytes:
  """``files`` of ``state`` as one gzipped tar; one that cannot be read joins ``left_out``."""
  buffer = io.BytesIO()
  with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
    for path in list(files):
      try:
        tar.add(path, arcname=str(path.relative_to(state)), recursive=False)
      except OSError:  # removed or unreadable since it was listed
        files.remove(path)
        left_out.append(str(path.relative_to(state)))
    if left_out:  # what the next call will not find, said inside the state itself
      text = json.dumps({"left_out": left_out}, indent=2).encode()
      info = tarfile.TarInfo("left_out.json")
      info.size = len(text)
      tar.addfile(info, io.BytesIO(text))
  return buffer.getvalue()


def pack_state(state: Path, out: Path, *, max_archives: int = 8, max_archive_bytes: int = 16 * MIB,
               max_total_bytes: int = 16 * MIB) -> tuple[list[Path], list[str]]:
  """Packs ``state`` (without its scratch folder) into ``out/state.tgz``, split into parts of at most
  ``max_archive_bytes`` (``state.tgz.00``, …) when larger. If the archive outgrows ``max_total_bytes`` or
  ``max_archives`` parts, the largest files are left out (never the queue's record). Returns (archives,
  files left out). Never refuses: it runs after a failure too."""
  out.mkdir(parents=True, exist_ok=True)
  for stale in out.glob("state.tgz*"):
    stale.unlink()
  files = sorted(p for p in state.rglob("*") if p.is_file() and p.relative_to(state).parts[0] != SCRATCH
                 and p != state / "left_out.json")  # an earlier call's list: this call writes its own
  limit = min(max_total_bytes, max_archives * max_archive_bytes)
  left_out: list[str] = []
  data = _tar_gz(state, files, left_out)
  while len(data) > limit:
    # The compilation cache goes first (a later call only compiles again), then the largest files.
    droppable = sorted((p for p in files if p != state / RECORD),
                       key=lambda p: (p.relative_to(state).parts[0] != COMPILE_CACHE, -p.stat().st_size))
    if not droppable:
      break
    ratio = sum(p.stat().st_size for p in files) / max(1, len(data))  # raw bytes per packed byte
    excess, dropped = (len(data) - limit) * ratio, 0
    for path in droppable:
      if dropped >= excess:
        break
      files.remove(path)
      left_out.append(str(path.relative_to(state)))
      dropped += path.stat().st_size
    data = _tar_gz(state, files, left_out)
  parts = [data[i:i + max_archive_bytes] for i in range(0, len(data), max_archive_bytes)] or [b""]
  names = ["state.tgz"] if len(parts) == 1 else [f"state.tgz.{i:02d}" for i in range(len(parts))]
  for name, part in zip(names, parts):
    (out / name).write_bytes(part)
  return [out / name for name in names], left_out


def unpack_state(archives: Path, state: Path) -> None:
  """Unpacks what :func:`pack_state` wrote (a ``state.tgz`` or the folder holding it or its parts) into ``state``."""
  archives = Path(archives)
  if archives.is_file():
    parts = [archives]
  else:
    parts = sorted(archives.glob("state.tgz.[0-9][0-9]")) or sorted(archives.glob("state.tgz"))
  if not parts:
    raise FileNotFoundError(f"no state.tgz (or state.tgz.00, …) in {archives}")
  data = b"".join(p.read_bytes() for p in parts)
  try:
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
      state.mkdir(parents=True, exist_ok=True)
      tar.extractall(state, filter="data")
  except (tarfile.TarError, EOFError) as error:  # not a gzipped tar, or a truncated one
    raise ValueError(f"{archives} is not a queue state ({error})") from error


def _pack(state: Path, args: argparse.Namespace) -> tuple[list[Path], list[str]]:
  """:func:`pack_state` of ``state`` into ``--out`` under the command line's archive limits."""
  return pack_state(state, args.out, max_archives=args.max_archives, max_archive_bytes=int(args.max_archive_mb * MIB),
                    max_total_bytes=int(args.max_state_mb * MIB))


def _unpack_or_exit(parser: argparse.ArgumentParser, archives: Path, state: Path) -> None:
  """:func:`unpack_state`, a missing or broken archive reported as one line and exit 2."""
  try:
    unpack_state(archives, state)
  except (FileNotFoundError, ValueError) as error:
    parser.error(f"--resume-from: {error}")


def main(argv: list[str] | None = None) -> int:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--plan", default="queue", choices=sorted(PLANS))
  p.add_argument("--state", type=Path, help="folder carried from call to call")
  p.add_argument("--out", type=Path, help="where the state's archives go ($OUT)")
  p.add_argument("--resume-from", type=Path, help="folder of an earlier call's archives, unpacked into --state first")
  p.add_argument("--budget-s", type=float, default=500, help="start no stage that would end after this")
  p.add_argument("--deadline-s", type=float, default=540, help="stop what still runs after this (state is kept)")
  p.add_argument("--grace-s", type=float, default=15, help="between SIGTERM and SIGKILL at the deadline")
  p.add_argument("--max-attempts", type=int, default=2, help="calls in which a failing stage is tried")
  p.add_argument("--max-archives", type=int, default=8, help="files a call may return")
  p.add_argument("--max-archive-mb", type=float, default=16, help="MiB per returned file")
  p.add_argument("--max-state-mb", type=float, default=16, help="MiB of state carried into the next call")
  p.add_argument("--status", action="store_true", help="print what is done and next, estimates and targets")
  p.add_argument("--redo", nargs="+", metavar="STAGE",
                 help="mark these stages (their benchmark changed) to run again in --resume-from's state, "
                      "written to --out; runs nothing")
  args = p.parse_args(argv)
  if args.status:
    with tempfile.TemporaryDirectory() as temp:
      state = args.state
      if args.resume_from is not None:
        state = Path(temp)
        _unpack_or_exit(p, args.resume_from, state)
      found = state if state is not None and state.is_dir() else None
      print("\n".join(status_lines(args.plan, PLANS[args.plan], found, args.budget_s, args.max_attempts,
                                   source=str(args.resume_from) if args.resume_from is not None else None)))
    return 0
  if args.redo:
    if args.resume_from is None or args.out is None:
      p.error("--redo needs --resume-from (the state's archives) and --out (where the new ones go)")
    with tempfile.TemporaryDirectory() as temp:
      _unpack_or_exit(p, args.resume_from, Path(temp))
      try:
        redo(Path(temp), args.redo, PLANS[args.plan])
      except ValueError as error:
        p.error(str(error))
      _pack(Path(temp), args)
    print(f"[queue] to run again: {', '.join(args.redo)}; state -> {args.out}")
    return 0
  if args.state is None or args.out is None:
    p.error("a call needs --state and --out (or pass --status / --redo)")
  if not 0 < args.budget_s <= args.deadline_s:
    p.error(f"need 0 < --budget-s <= --deadline-s, got {args.budget_s} and {args.deadline_s}")
  if args.resume_from is not None:
    _unpack_or_exit(p, args.resume_from, args.state)
  args.state.mkdir(parents=True, exist_ok=True)
  status = 1
  try:
    status = run_plan(PLANS[args.plan], args.state, budget_s=args.budget_s, deadline_s=args.deadline_s,
                      grace_s=args.grace_s, max_attempts=args.max_attempts, log=lambda line: print(line, flush=True))
  finally:
    archives, left_out = _pack(args.state, args)
    for archive in archives:
      print(f"[queue] state -> {archive} ({archive.stat().st_size / 1e6:.1f} MB)", flush=True)
    if left_out:
      print(f"[queue] left out of the state (too large to carry): {', '.join(left_out)}", flush=True)
  return status


if __name__ == "__main__":
  sys.exit(main())
