"""Re-score shipped policies in MuJoCo C, converged, under the installed MuJoCo release.

The shipped quality.json files were scored under two releases (mujoco 4.0.1 for ant/seed0, ant/seed2 and
humanoid/seed0; 4.1.0 for ant/seed1 and humanoid/seed2, as each file's versions record), and a fresh
install now takes 4.1.0. The episodes are chaotic, so a release's last-bit differences change single
episodes; this checks that the shipped fractions hold under the other release. Each policy is scored on
the same initial states as its quality.json's converged entry (same seeds, same count), and the JSON
puts the two side by side with a two-proportion z-test.

    python benchmarks/results/victims/mujoco_release.py ant/seed0 ant/seed2 humanoid/seed0 --out mujoco_release_4.1.0.json
    # in a venv made with `pip install -e ".[test]" "mujoco<4.1" "mujoco-mjx<4.1"` (4.0.1 and 3.17.0):
    python benchmarks/results/victims/mujoco_release.py ant/seed1 humanoid/seed2 --out mujoco_release_4.0.1.json
"""

import argparse
import json
from pathlib import Path

from mjx_attack import provenance
from mjx_attack.policies import resolve_policy_path
from mjx_attack.quality import score_in_mujoco
from mjx_attack.stats import two_proportion_p


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("policies", nargs="+", help="shipped names, e.g. ant/seed0")
  parser.add_argument("--workers", type=int, default=2)
  parser.add_argument("--out", required=True, help="JSON file name, beside this script")
  args = parser.parse_args()
  rows = {}
  for name in args.policies:
    folder = resolve_policy_path(name)
    committed = json.loads((folder / "quality.json").read_text())["mujoco_c"]["converged"]
    env = json.loads((folder / "metadata.json").read_text())["env"]
    now = score_in_mujoco(env, str(folder), "converged", episodes=committed["num_rollouts"],
                          first_seed=committed["seeds"][0], horizon=committed["horizon"], workers=args.workers)
    keys = ("num_rollouts", "fraction_reaching_horizon", "fraction_reaching_horizon_wilson95", "mean_return",
            "mean_forward_speed_m_per_s", "num_diverged")
    rows[name] = {
        "committed": {**{k: committed[k] for k in keys}, "mujoco": committed["versions"]["mujoco"]},
        "now": {k: now[k] for k in keys},
        "seeds": committed["seeds"],
        "p_value_same_fraction": two_proportion_p(committed["fraction_reaching_horizon"], committed["num_rollouts"],
                                                  now["fraction_reaching_horizon"], now["num_rollouts"]),
    }
    print(name, "committed", committed["versions"]["mujoco"], committed["fraction_reaching_horizon"],
          "now", now["fraction_reaching_horizon"], now["fraction_reaching_horizon_wilson95"],
          "p", round(rows[name]["p_value_same_fraction"], 3), flush=True)
  provenance.write_json(Path(__file__).with_name(args.out), {"physics": "converged", "engine": "MuJoCo C",
                                                             "policies": rows, **provenance.provenance()})


if __name__ == "__main__":
  main()
