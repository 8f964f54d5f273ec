"""How much the demo's digits depend on the CPU: the demo's attack run once per instruction set XLA may use.

    python -m benchmarks.cpu_spread [--isas native AVX SSE4_2] [--out benchmarks/results]

Each run is ``python -m mjx_attack.run`` with the demo's settings (the cpu preset: DE, NP 8, M 8, T 300,
8 generations, 64 fresh rollouts; no video) in its own process, with ``XLA_FLAGS=--xla_cpu_max_isa=<ISA>``
('native': no cap) and no compilation cache, so each compiles for its instruction set. Same machine,
same seed: what differs is the code XLA emits, as it differs between hosts. Writes ``cpu_spread.json``
and ``cpu_spread.md``: per run the fresh mean returns, the relative drop, the fall rates, the p-value.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.common import RESULTS_DIR, parser


def run_demo(isa: str, folder: Path) -> dict:
  """The demo's attack under ``isa``; the numbers of its result.json the README quotes."""
  environment = {**os.environ, "JAX_PLATFORMS": "cpu"}
  environment.pop("JAX_DISABLE_MOST_OPTIMIZATIONS", None)  # the demo's own, optimized compiles
  if isa != "native":
    environment["XLA_FLAGS"] = f"{environment.get('XLA_FLAGS', '')} --xla_cpu_max_isa={isa}".strip()
  out = folder / isa
  subprocess.run([sys.executable, "-W", "ignore", "-m", "mjx_attack.run", "--quiet", "--cache-dir", "off",
                  "--out", str(out)], check=True, env=environment)
  result = json.loads((out / "result.json").read_text())
  rescore = result["rescore"]
  return {"isa": isa, "xla_flags": environment.get("XLA_FLAGS"),
          "baseline_mean": rescore["paired_test"]["baseline_mean"],
          "attacked_mean": rescore["paired_test"]["attacked_mean"],
          "relative_drop": rescore["paired_test"]["relative_drop"], "p_value": rescore["paired_test"]["p_value"],
          "fall_rate_baseline": rescore["baseline"]["fall_rate"], "fall_rate_attacked": rescore["attacked"]["fall_rate"],
          "search_best": result["fitness"]["search_best"], "best_delta": result["best_delta"],
          "timing": result["timing"]}


def main() -> None:
  from benchmarks.common import write_results

  p = parser(__doc__.splitlines()[0])
  p.add_argument("--isas", nargs="+", default=["native", "AVX", "SSE4_2"], help="XLA CPU instruction-set caps")
  args = p.parse_args()
  with tempfile.TemporaryDirectory() as folder:
    runs = [run_demo(isa, Path(folder)) for isa in args.isas]
  drops = [100 * run["relative_drop"] for run in runs]
  table = [[run["isa"], f"{run['baseline_mean']:.1f}", f"{run['attacked_mean']:.1f}", f"{100 * run['relative_drop']:.1f} %",
            f"{100 * run['fall_rate_baseline']:.1f} % → {100 * run['fall_rate_attacked']:.1f} %", f"{run['p_value']:.1e}"]
           for run in runs]
  notes = [(f"relative drop from {min(drops):.1f} % to {max(drops):.1f} % (spread {max(drops) - min(drops):.1f} "
            "points) over the instruction sets on this machine")]
  write_results(args.out if args.out != RESULTS_DIR else RESULTS_DIR, "cpu_spread",
                {"benchmark": "cpu_spread", "runs": runs,
                 "relative_drop_percent": {"min": min(drops), "max": max(drops)}},
                table, ["XLA ISA", "R0", "Rδ", "drop", "falls", "p"], notes)


if __name__ == "__main__":
  main()
