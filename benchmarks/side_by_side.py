"""Trainings side by side on one GPU vs one after another, from the trainings' own evaluation logs.

    python -m benchmarks.side_by_side --alone policies/candidates/ant-seed0-v1-brax \
        --together policies/ant/seed0 policies/candidates/ant-seed1-newton4 policies/candidates/ant-seed2-newton4

Reads each policy's ``metadata.json`` (its ``evaluations``: step and seconds since
the start) and compares the first phase of the same PPO config: a training that
had the GPU alone against trainings that shared it, started together in one call.
Steady rate: env-steps between the second and the last evaluation of the phase
over their seconds (compilation and the first evaluation left out); wall-clock:
the phase's last evaluation. One after another would take the sum of the alone
wall-clock per training. The runs are of two calls on the same GPU kind (named in
the result), not one: the closest this project's device time allowed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from benchmarks import common
from mjx_attack.train import steady_rate


def phase_timing(folder: Path) -> dict:
  metadata = json.loads((folder / "metadata.json").read_text())
  phase = metadata.get("physics", "brax")
  evaluations = [e for e in metadata["evaluations"] if e.get("phase", phase) == phase]
  rate = steady_rate(evaluations)  # the one train records as train_env_steps_per_s_after_first_eval
  if rate is None:
    raise SystemExit(f"{folder}: fewer than 3 evaluations of its {phase} phase in metadata.json")
  device = metadata.get("training_run", {}).get("device_kind") or metadata["device"]["kind"]
  return {"policy": str(folder), "phase": phase, "num_timesteps": metadata["ppo_config"]["num_timesteps"],
          "num_envs": metadata["ppo_config"]["num_envs"], "device_kind": device,
          "steady_env_steps_per_s": rate, "phase_wall_clock_s": evaluations[-1]["elapsed_s"]}


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--alone", type=Path, required=True, help="a policy trained with the GPU to itself")
  parser.add_argument("--together", type=Path, nargs="+", required=True, help="policies trained side by side")
  parser.add_argument("--out", type=Path, default=common.RESULTS_DIR / "victims")
  args = parser.parse_args(argv)
  alone, together = phase_timing(args.alone), [phase_timing(folder) for folder in args.together]
  if any(t["num_timesteps"] != alone["num_timesteps"] or t["num_envs"] != alone["num_envs"] for t in together):
    raise SystemExit("the trainings compared must share num_timesteps and num_envs")
  aggregate = sum(t["steady_env_steps_per_s"] for t in together)
  together_wall = max(t["phase_wall_clock_s"] for t in together)
  sequential_wall = len(together) * alone["phase_wall_clock_s"]
  summary = {"trainings": len(together), "alone_steady_env_steps_per_s": alone["steady_env_steps_per_s"],
             "together_aggregate_steady_env_steps_per_s": aggregate,
             "steady_throughput_ratio": aggregate / alone["steady_env_steps_per_s"],
             "together_wall_clock_s": together_wall, "one_after_another_wall_clock_s": sequential_wall,
             "wall_clock_speedup": sequential_wall / together_wall}
  table = [[t["policy"], "together" if t in together else "alone", f"{t['steady_env_steps_per_s'] / 1e3:,.0f}k",
            f"{t['phase_wall_clock_s']:.0f}", t["device_kind"]] for t in [alone, *together]]
  notes = [f"{len(together)} side by side: {aggregate / 1e3:,.0f}k env-steps/s together, "
           f"{summary['steady_throughput_ratio']:.2f}x one alone; the phase took {together_wall:.0f} s for all "
           f"{len(together)} against {sequential_wall:.0f} s one after another ({summary['wall_clock_speedup']:.2f}x)",
           "the alone and together runs are from two GPU calls on the same GPU kind, not one"]
  path = common.write_results(args.out, "side_by_side", {"benchmark": "side_by_side", "alone": alone,
                                                         "together": together, "summary": summary},
                              table, ["policy", "run", "steady env-steps/s", "phase wall-clock s", "device"], notes)
  print(path.with_suffix(".md").read_text())


if __name__ == "__main__":
  main()
