"""A session's GPU work as one resumable plan, run in calls of at most ~9 minutes.

    python -m benchmarks.gpu_session --plan bench --state /tmp/state --out $OUT --budget-s 500 [--resume-from DIR]

A plan is a list of stages; a stage is one or more commands run side by side
(each its own process, the GPU's memory split between them). Stages run in
order; one whose estimate no longer fits the call's budget waits for the next
call. What a stage writes goes under the state folder, which is packed into
``$OUT`` at the end of every call (also after a failure): ``state.tgz``, and one
``cand-*.tgz`` per folder of training candidates, so that no archive outgrows
what a call returns (16 MiB a file, 8 files). Carried into the next call and
given as ``--resume-from``, they are unpacked into ``--state``: finished stages
are skipped, so the plan resumes where it stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tarfile
import time
from pathlib import Path

PY = sys.executable


@dataclasses.dataclass(frozen=True)
class Stage:
  """Commands run side by side (``{state}`` in an argument is the state folder), and a time estimate."""

  name: str
  commands: tuple[tuple[str, ...], ...]
  estimate_s: float


def _train(*args: str) -> tuple[str, ...]:
  return (PY, "-m", "mjx_attack.train", *args)


def _bench(name: str, *args: str) -> tuple[str, ...]:
  return (PY, "-m", f"benchmarks.{name}", *args, "--out", "{state}/bench")


def _ant_victim(seed: int, finetune_steps: int = 10_000_000, finetune_evals: int = 5) -> tuple[str, ...]:
  """The Ant victim recipe: Brax physics with γ = 0.99, then a 10M-step fine-tune in ``newton4``; training
  episodes end above z = 0.9 (the CPU fine-tune of seed 0 this way: 52 % -> 89 % reach T in ``newton4``)."""
  return _train("--env", "ant", "--seed", str(seed), "--discounting", "0.99", "--train-healthy-z", "0.2", "0.9",
                "--finetune-physics", "newton4",
                "--finetune-steps", str(finetune_steps), "--finetune-evals", str(finetune_evals),
                "--out", f"{{state}}/ant-seed{seed}", "--candidates-dir", f"{{state}}/cand-ant-seed{seed}")


def _ant_seed12_victim(seed: int) -> tuple[str, ...]:
  """Seeds 1 and 2 retrained (session 9): a 20M-step fine-tune, 8 candidates, each scored on 1000 rollouts."""
  return _ant_victim(seed, 20_000_000, 8) + ("--selection-batches", "4")


def _humanoid_victim(seed: int) -> tuple[str, ...]:
  return _train("--env", "humanoid", "--seed", str(seed), "--out", f"{{state}}/humanoid-seed{seed}",
                "--candidates-dir", f"{{state}}/cand-humanoid-seed{seed}")


# Stages that more than one plan runs.
PHYSICS_COST_ANT = Stage("physics-cost-ant", ((PY, "-m", "benchmarks.physics_cost", "--robots", "ant", "--out",
                                               "{state}/bench"),), estimate_s=150)
HUMANOID_SEED1 = Stage("humanoid-seed1", (_humanoid_victim(1),), estimate_s=330)
ENGINE = Stage("engine", (_bench("engine", "--repeats", "2"),), estimate_s=90)
GENERATION = Stage("generation", (_bench("generation"),), estimate_s=150)
COMPACTION = Stage("compaction", (_bench("compaction"),), estimate_s=480)
SCALING = Stage("scaling", (_bench("scaling", "--horizon", "250"),), estimate_s=150)
RACE = Stage("race", (_bench("search_race", "--seconds", "120"),), estimate_s=520)

PLANS: dict[str, list[Stage]] = {
    # Session 4: Ant victims that also walk under a converged solve, three seeds side by side. Ran in session 7
    # (H100): PPO done after 481-560 s, then killed at the deadline while scoring; `train --choose-from`
    # (CPU, 14 min a seed) finished them from their candidates and logs.
    "victims-ant": [
        Stage("ant-seeds", tuple(_ant_victim(seed) for seed in (0, 1, 2)), estimate_s=540),
        Stage("physics-cost", ((PY, "-m", "benchmarks.physics_cost", "--out", "{state}/bench"),), estimate_s=150),
    ],
    # Session 9: Ant seeds 1 and 2 again (they missed 95 % in `newton4` by 1.9 and 0.6 points, and two CPU
    # fine-tunes from their critic-less picks lost ground), with a fine-tune twice as long: in session 7 their
    # training return was still rising at the fine-tune's end (seed 1: 2970 -> 3704, seed 2: 3298 -> 3872).
    # Candidates now keep their critic. Each candidate is scored on 1000 selection rollouts, not 250 (the Ant picks
    # scored from 3.3 points below to 0.5 above their selection score when fresh); if the deadline stops the scoring,
    # "victims-ant-seeds12-choose" in the next call finishes it from the candidates.
    "victims-ant-seeds12": [
        Stage("ant-seeds12", tuple(_ant_seed12_victim(seed) for seed in (1, 2)), estimate_s=540),
    ],
    "victims-ant-seeds12-choose": [
        Stage("ant-seeds12-choose", tuple(_ant_seed12_victim(seed) + (
            "--choose-from", f"{{state}}/cand-ant-seed{seed}", "--train-log", f"{{state}}/logs/ant-seeds12-{i}.log")
            for i, seed in enumerate((1, 2))), estimate_s=200),
    ],
    # Session 5, with little device time left: one Ant victim (does the recipe reach its targets?), then the
    # evaluator-vs-raw-MJX benchmark at this commit (the one-device overhead after sharding).
    "victims-probe": [
        Stage("ant-seed0", (_ant_victim(0),), estimate_s=330),
        ENGINE,
    ],
    # Session 7, with ~5 minutes of device time left: the price of each physics setting for the Ant.
    "physics-cost-ant": [PHYSICS_COST_ANT],
    # Session 7, with ~6 minutes of device time left: one Humanoid seed (its candidates survive a kill at the
    # deadline; `train --choose-from` finishes it on the CPU).
    "victims-humanoid-one": [HUMANOID_SEED1],
    # Session 8, with ~12 minutes of device time left after refused starts: one Humanoid seed alone (its
    # scoring fits the call), then the Ant's physics price if the call has room.
    "humanoid-one-physics-cost": [HUMANOID_SEED1, PHYSICS_COST_ANT],
    # Session 5: the Humanoid's other two seeds (the default recipe), side by side; if the deadline stops their
    # scoring, "victims-humanoid-choose" in the next call finishes them from their candidates.
    "victims-humanoid": [
        Stage("humanoid-seeds", tuple(_humanoid_victim(seed) for seed in (1, 2)), estimate_s=500),
    ],
    "victims-humanoid-choose": [
        Stage("humanoid-choose", tuple(_humanoid_victim(seed) + (  # a stage's logs are numbered by command
            "--choose-from", f"{{state}}/cand-humanoid-seed{seed}", "--train-log", f"{{state}}/logs/humanoid-seeds-{i}.log")
            for i, seed in enumerate((1, 2))), estimate_s=150),
    ],
    # Session 14: Humanoid seed 1's pick (20.3M steps) reached T in 94.1 % of 1000 fresh rollouts, below 95 %; its
    # continuation to 30.5M traded falls for speed (selection 84.8 %, 4.0 m/s). A fine-tune from the pick with its
    # own critic, the survival bonus doubled in training (5 -> 10, evaluation keeps 5) after a short critic warm-up.
    "humanoid-seed1-finetune": [
        Stage("humanoid-seed1-finetune", (_train(
            "--env", "humanoid", "--seed", "1", "--init-from", "policies/candidates/humanoid-seed1",
            "--train-healthy-reward", "10", "--critic-warmup-steps", "655360", "--steps", "5242880",
            "--num-evals", "5", "--out", "{state}/humanoid-seed1-ft", "--candidates-dir", "{state}/cand-humanoid-seed1-ft"),),
            estimate_s=220),
    ],
    # Session 15: what session 14 left, most wanted first: Humanoid seed 1 again, the Ant generation in the
    # victim's own physics (newton4), the scaling curve, the race, then compaction. Stages run one at a time.
    # Seed 1 is retrained with the default recipe but a checkpoint every 3.8M steps (9 evaluations, not 4): its
    # 20.3M pick (94.1 %) lay between a 10.2M checkpoint that always fell and a faster 30.5M one that fell more,
    # and on the CPU the fine-tune above lowered reach-T from 93.2 % to 86 % in 1.3M steps
    # (benchmarks/results/victims/humanoid-seed1-cpu-finetune/). Session 16 added the engine benchmark after the
    # generation: the evaluator now scans a vmapped step instead of vmapping a per-episode scan (the same program,
    # bit-for-bit equal results on the CPU), and session 17 jits an env's step and reset once per env (XLA inlines
    # the call), so its overhead over raw MJX should not change (0.4 % Ant, 1.7 % Humanoid).
    "session15": [
        Stage("humanoid-seed1-dense", (_humanoid_victim(1) + ("--num-evals", "9"),), estimate_s=380),
        GENERATION, ENGINE, SCALING, RACE, COMPACTION,
    ],
    # Session 22: session 15's plan without its first stage, Humanoid seed 1 having shipped from a CPU fine-tune
    # at γ = 0.995 (benchmarks/results/victims/humanoid-seed1-gamma995/): the GPU's benchmarks, one at a time.
    "session22": [GENERATION, ENGINE, SCALING, RACE, COMPACTION],
    # Session 5: the one-GPU benchmarks, one at a time (timings must not share the GPU).
    "bench": [
        ENGINE, GENERATION, COMPACTION, SCALING,
    ],
    # Session 5: the search race (GPU contestants, and MuJoCo C on the GPU machine's cores).
    "race": [RACE],
}


def _done_file(state: Path) -> Path:
  return state / "done.json"


def run_stage(stage: Stage, state: Path, log_dir: Path, deadline: float) -> dict:
  """Runs a stage's commands side by side until ``deadline`` (perf_counter); returns exit codes
  (None for a command killed at the deadline) and wall-clock."""
  env = dict(os.environ, PYTHONUNBUFFERED="1")
  if len(stage.commands) > 1:  # JAX takes 75 % of the GPU per process by default
    env["XLA_PYTHON_CLIENT_MEM_FRACTION"] = f"{0.9 / len(stage.commands):.2f}"
  start = time.perf_counter()
  procs = []
  for i, command in enumerate(stage.commands):
    argv = [arg.replace("{state}", str(state)) for arg in command]
    log = open(log_dir / f"{stage.name}-{i}.log", "w")
    procs.append((subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env), log, argv))
  codes = []
  for proc, log, argv in procs:
    try:
      codes.append(proc.wait(timeout=max(1.0, deadline - time.perf_counter())))
    except subprocess.TimeoutExpired:
      proc.kill()
      proc.wait()
      codes.append(None)
    log.close()
  return {"codes": codes, "wall_s": time.perf_counter() - start,
          "commands": [" ".join(argv) for _, _, argv in procs]}


MAX_ARCHIVES = 8  # files a device call returns


def pack_state(state: Path, out: Path) -> list[Path]:
  """Packs ``state`` into ``out``: each candidates folder (``cand-*``) in its own archive (the first
  ``MAX_ARCHIVES - 1`` of them; more stay in ``state.tgz``), the rest in ``state.tgz``. Returns the
  archives written. Never refuses: it runs after a failure too, and what it does not pack is lost."""
  out.mkdir(parents=True, exist_ok=True)
  candidates = sorted(entry for entry in state.iterdir() if entry.is_dir() and entry.name.startswith("cand-"))
  separate = candidates[:MAX_ARCHIVES - 1]
  archives = []
  for folder in separate:
    archives.append(out / f"{folder.name}.tgz")
    with tarfile.open(archives[-1], "w:gz") as tar:
      tar.add(folder, arcname=folder.name)
  archives.append(out / "state.tgz")
  with tarfile.open(archives[-1], "w:gz") as tar:
    for entry in sorted(state.iterdir()):
      if entry not in separate:
        tar.add(entry, arcname=entry.name)
  return archives


def unpack_state(archives: Path, state: Path) -> None:
  """Unpacks every ``*.tgz`` that :func:`pack_state` wrote into ``archives`` back into ``state``."""
  found = sorted(Path(archives).glob("*.tgz"))
  if not found:
    raise FileNotFoundError(f"no *.tgz state archives in {archives}")
  state.mkdir(parents=True, exist_ok=True)
  for archive in found:
    with tarfile.open(archive) as tar:
      tar.extractall(state, filter="data")


def main(argv: list[str] | None = None) -> int:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--plan", required=True, choices=sorted(PLANS))
  p.add_argument("--state", type=Path, required=True, help="folder carried from call to call")
  p.add_argument("--out", type=Path, required=True, help="where the state's archives go ($OUT)")
  p.add_argument("--resume-from", type=Path, help="folder of an earlier call's archives, unpacked into --state first")
  p.add_argument("--budget-s", type=float, default=500, help="start no stage that would end after this")
  p.add_argument("--deadline-s", type=float, default=560, help="kill what still runs after this (state is saved)")
  args = p.parse_args(argv)
  start = time.perf_counter()
  if args.resume_from is not None:
    unpack_state(args.resume_from, args.state)
  args.state.mkdir(parents=True, exist_ok=True)
  log_dir = args.state / "logs"
  log_dir.mkdir(exist_ok=True)
  done = json.loads(_done_file(args.state).read_text()) if _done_file(args.state).is_file() else {}
  status = 0
  try:
    for stage in PLANS[args.plan]:
      if stage.name in done and all(code == 0 for code in done[stage.name]["codes"]):
        print(f"[session] {stage.name}: done in an earlier call", flush=True)
        continue
      elapsed = time.perf_counter() - start
      if elapsed + stage.estimate_s > args.budget_s:
        print(f"[session] {stage.name}: ~{stage.estimate_s:.0f} s does not fit ({elapsed:.0f} s used); next call",
              flush=True)
        break
      print(f"[session] {stage.name}: starting ({len(stage.commands)} side by side)", flush=True)
      done[stage.name] = run_stage(stage, args.state, log_dir, start + args.deadline_s)
      _done_file(args.state).write_text(json.dumps(done, indent=2))
      print(f"[session] {stage.name}: exit codes {done[stage.name]['codes']} in {done[stage.name]['wall_s']:.0f} s",
            flush=True)
      for log in sorted(log_dir.glob(f"{stage.name}-*.log")):
        print(f"--- {log.name} (tail)\n" + "".join(log.read_text().splitlines(keepends=True)[-6:]), flush=True)
      if any(code != 0 for code in done[stage.name]["codes"]):
        status = 1
  finally:
    for archive in pack_state(args.state, args.out):
      print(f"[session] state -> {archive} ({archive.stat().st_size / 1e6:.1f} MB)")
  return status


if __name__ == "__main__":
  sys.exit(main())
