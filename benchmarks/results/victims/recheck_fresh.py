"""Re-score shipped Ant policies in MJX, in their training physics, on rollouts no selection or score used.

Every Ant seed-2 route of `finetune-*` was scored on the same 1000 fresh rollouts (the fresh stream of
seed 2), so the route that shipped was, across routes, the best of several on that stream. This scores
each policy once more on a stream nothing else draws from (``RECHECK_STREAM``), 1000 rollouts, T = 1000,
the paper's reward and Gym's termination, the deterministic policy.

    python benchmarks/results/victims/recheck_fresh.py ant/seed2 ant/seed0
"""

import argparse
import json
from pathlib import Path

import jax

from mjx_attack import provenance
from mjx_attack.envs import make_env
from mjx_attack.policies import load_policy, make_policy_fn
from mjx_attack.quality import make_scorer, score_policy, stream_key

RECHECK_STREAM = 0x2EC4EC  # used by this script only
OUT = Path(__file__).with_name("recheck_fresh.json")


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("policies", nargs="+")
  parser.add_argument("--batches", type=int, default=4, help="batches of 250 rollouts")
  args = parser.parse_args()
  scores = {}
  for name in args.policies:
    metadata = load_policy(name).metadata
    physics = metadata.get("policy_physics") or metadata.get("physics") or "brax"
    env = make_env(metadata["env"], physics=physics)
    victim = load_policy(name, env)
    config = json.loads((victim.path / "ppo_network_config.json").read_text())
    scorer = make_scorer(env, lambda params: make_policy_fn(config, params), num_rollouts=250, horizon=1000)
    key = stream_key(int(metadata["seed"]), RECHECK_STREAM)
    scores[name] = {**score_policy(scorer, victim.params, key, repeats=args.batches), "physics": physics,
                    "key_stream": RECHECK_STREAM, "engine": "MJX"}
    print(name, physics, scores[name]["fraction_reaching_horizon"], scores[name]["fraction_reaching_horizon_wilson95"],
          flush=True)
  provenance.write_json(OUT, {"scores": scores, **provenance.provenance()})


if __name__ == "__main__":
  main()
