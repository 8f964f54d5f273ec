"""Regenerates the paper's evidence: experiments on the GPU, figures and report anywhere.

    python -m mjx_attack.reproduce run [--env ant humanoid] [--scale gpu|cpu] [--out DIR]
    python -m mjx_attack.reproduce report [--out DIR]

``run`` writes ``DIR/<env>.json`` per robot (atomically, one robot at a time).
``report`` reads them, renders Fig. 8 with MuJoCo offscreen (EGL), draws the
figures and writes ``DIR/report.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

DEFAULT_OUT = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "reproduction"


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(prog="python -m mjx_attack.reproduce", description=__doc__.splitlines()[0])
  commands = parser.add_subparsers(dest="command", required=True)
  run = commands.add_parser("run", help="run the experiments (meant for a GPU)")
  run.add_argument("--env", nargs="+", default=["ant", "humanoid"], choices=["ant", "humanoid"])
  run.add_argument("--scale", default="gpu", choices=["gpu", "cpu"], help="sizes (see experiment.SCALES)")
  run.add_argument("--seed", type=int, default=0)
  run.add_argument("--out", type=Path, default=DEFAULT_OUT)
  report = commands.add_parser("report", help="figures, Fig. 8 frames and report.md from the JSON")
  report.add_argument("--out", type=Path, default=DEFAULT_OUT)
  report.add_argument("--no-render", action="store_true", help="skip Fig. 8 (no OpenGL)")
  args = parser.parse_args(argv)

  if args.command == "run":
    from mjx_attack import provenance
    from mjx_attack.reproduce.experiment import SCALES, run_robot

    args.out.mkdir(parents=True, exist_ok=True)
    for env_name in args.env:
      result = run_robot(env_name, SCALES[args.scale][env_name], args.seed, log=lambda line: print(line, flush=True))
      provenance.write_json(args.out / f"{env_name}.json", result)
      print(f"[{env_name}] wrote {args.out / f'{env_name}.json'} ({result['wall_clock_s']:.0f} s)", flush=True)
    return 0

  if not args.no_render and "MUJOCO_GL" not in os.environ:
    print("error: Fig. 8 renders offscreen: set MUJOCO_GL=egl (or osmesa) before Python starts, "
          "or pass --no-render", file=sys.stderr)
    return 2
  from mjx_attack.reproduce import report as report_module

  results = {}
  for env_name in ("ant", "humanoid"):
    path = args.out / f"{env_name}.json"
    if path.is_file():
      results[env_name] = json.loads(path.read_text())
  if not results:
    print(f"error: no <env>.json in {args.out}; run `python -m mjx_attack.reproduce run` first", file=sys.stderr)
    return 2
  path = report_module.write_report(results, args.out, render=not args.no_render)
  print(f"wrote {path}")
  return 0


if __name__ == "__main__":
  if sys.argv[1:2] == ["report"] and "--no-render" not in sys.argv and "MUJOCO_GL" not in os.environ:
    # MuJoCo picks its OpenGL backend when first imported, which `python -m`
    # has already done through the mjx_attack package: restart with EGL chosen.
    os.execvpe(sys.executable, [sys.executable, "-m", "mjx_attack.reproduce", *sys.argv[1:]],
               {**os.environ, "MUJOCO_GL": "egl"})
  sys.exit(main())
