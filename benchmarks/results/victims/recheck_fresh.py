"""Re-score shipped Ant policies in MJX, in their training physics, on rollouts no selection or score used.

Every Ant seed-2 route of `finetune-*` was scored on the same 1000 fresh rollouts (the fresh stream of
seed 2), so the route that shipped was, across routes, the best of several on that stream. This scores
each policy once more on a stream nothing else draws from (``RECHECK_STREAM``), 1000 rollouts, T = 1000,
the paper's reward and Gym's termination, the deterministic policy.

    python benchmarks/results/victims/recheck_fresh.py ant/seed2 ant/seed0
    python benchmarks/results/victims/recheck_fresh.py ant/seed1 --out recheck_fresh_seed1.json
"""

import argparse
from pathlib import Path

from mjx_attack import provenance
from mjx_attack.policies import load_policy
from mjx_attack.quality import score_training_physics

RECHECK_STREAM = 0x2EC4EC  # used by this script only
OUT = Path(__file__).with_name("recheck_fresh.json")


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("policies", nargs="+")
  parser.add_argument("--batches", type=int, default=4, help="batches of 250 rollouts")
  parser.add_argument("--out", default=OUT.name, help="JSON file name, beside this script")
  args = parser.parse_args()
  scores = {}
  for name in args.policies:
    metadata = load_policy(name).metadata  # no env: the checkpoint's metadata alone
    scores[name] = score_training_physics(metadata["env"], name, metadata, batches=args.batches,
                                          stream=RECHECK_STREAM)
    print(name, scores[name]["physics"], scores[name]["fraction_reaching_horizon"],
          scores[name]["fraction_reaching_horizon_wilson95"], flush=True)
  provenance.write_json(OUT.with_name(args.out), {"scores": scores, **provenance.provenance()})


if __name__ == "__main__":
  main()
