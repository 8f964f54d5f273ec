"""de-race's sequential test against full-M DE, on a synthetic objective whose noise is known.

    python -m benchmarks.de_race_error_rate [--quick] [--out DIR]

Each trial–target pair has a true mean difference μ (zero for every pair, the
hardest case, or spread over ±0.5 noise units) and per-rollout returns
δ₀ + σ(c_j + w(δ, j)): c_j common to every candidate on rollout j (common random
numbers), w a normal draw fixed by the key, j and δ's bits, so that the race and
full-M DE (the same race that never stops early) see the same rollouts. For each
α and μ setting it measures, over all pairs and repeats: the share of
pairs whose decision differs from full-M DE's, the share stopped early, the
share decided against the sign of μ, and the rollouts of use and those stepped
against full M's.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from benchmarks import common
from mjx_attack.search import DERaceConfig
from mjx_attack.search.de_race import race_pairs, stage_plan


@struct.dataclass
class Scored:
  mean_return: jax.Array  # [B]
  returns: jax.Array  # [B, M]


@dataclasses.dataclass(frozen=True)
class NoisyLinear:
  """Return of δ on rollout j: δ₀ + noise · (c_j + w(δ, j)), c_j shared by every candidate (the start state's
  part: common random numbers), w(δ, j) ~ N(0, 1) a function of the key, j and δ's bits, so the same δ on the
  same rollout gets the same return wherever it sits in a batch. A pair's per-rollout difference is thus
  N(δ₀ − δ₀', 2 · noise²)."""

  num_rollouts: int
  noise: float = 1.0
  horizon: int = 1

  def __call__(self, key: jax.Array, deltas: jax.Array) -> Scored:
    common_part = jax.random.normal(key, (self.num_rollouts,))

    def own(bits):  # [D] uint32 -> [M]
      folded = jax.lax.fori_loop(0, bits.shape[0], lambda i, k: jax.random.fold_in(k, bits[i]), key)
      return jax.random.normal(folded, (self.num_rollouts,))

    idiosyncratic = jax.vmap(own)(jax.lax.bitcast_convert_type(deltas, jnp.uint32))
    returns = deltas[:, :1] + self.noise * (common_part[None, :] + idiosyncratic)
    return Scored(returns.mean(axis=1), returns)


def pairs_with(differences: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
  """(trials, targets) [P, 2] whose true fitness differs by ``differences`` [P]; a random second coordinate makes
  every δ distinct (its own noise)."""
  other = jax.random.uniform(key, (2, differences.shape[0]))
  return jnp.stack([differences, other[0]], 1), jnp.stack([jnp.zeros_like(differences), other[1]], 1)


@functools.partial(jax.jit, static_argnames=("plan", "num_rollouts"))
def _race(key, trials, targets, plan, num_rollouts):
  return race_pairs(NoisyLinear(num_rollouts), key, trials, targets, plan, jnp.float32(-jnp.inf))


def decisions(config: DERaceConfig, key: jax.Array, trials: jax.Array, targets: jax.Array, num_rollouts: int):
  """(accepted [P], rolled out M times [P], rollouts stepped [], rollouts of use []) of one race generation."""
  score, full, _, needed = _race(key, trials, targets, stage_plan(config, num_rollouts), num_rollouts)
  size = trials.shape[0]
  return (np.asarray(score.mean_return[:size] <= score.mean_return[size:]), np.asarray(full[:size]),
          int(score.rollouts), int(needed))


def measure(alpha: float, spread: bool, *, pairs: int, rollouts: int, repeats: int) -> dict:
  """The rates of the module docstring for one setting, over ``repeats`` generations of ``pairs`` pairs."""
  key = jax.random.PRNGKey(0)
  difference = jnp.linspace(-0.5, 0.5, pairs) if spread else jnp.zeros(pairs)
  trials, targets = pairs_with(difference, key)
  race = DERaceConfig(0.5, pairs, error_rate=alpha)
  full_m = DERaceConfig(0.5, pairs, error_rate=1e-12)  # never stops early
  totals = {"disagree": 0, "early": 0, "wrong_sign_early": 0, "stepped": 0, "needed": 0, "full_m": 0}
  for repeat in range(repeats):
    rollouts_key = jax.random.fold_in(key, repeat)
    accepted, full, stepped, needed = decisions(race, rollouts_key, trials, targets, rollouts)
    reference, _, reference_stepped, _ = decisions(full_m, rollouts_key, trials, targets, rollouts)
    truth = np.asarray(difference) <= 0
    totals["disagree"] += int(np.sum(accepted != reference))
    totals["early"] += int(np.sum(~full))
    totals["wrong_sign_early"] += int(np.sum((accepted != truth) & ~full & (np.asarray(difference) != 0)))
    totals["stepped"] += stepped
    totals["needed"] += needed
    totals["full_m"] += reference_stepped
  count = pairs * repeats
  return {"alpha": alpha, "tiers": list(race.tiers), "mu": "spread ±0.5 σ" if spread else "zero", "pairs": count,
          "disagreement_rate": totals["disagree"] / count, "early_stop_rate": totals["early"] / count,
          "wrong_sign_early_rate": totals["wrong_sign_early"] / count,
          "rollouts_of_use_vs_full_m": totals["needed"] / totals["full_m"],
          "stepped_rollouts_vs_full_m": totals["stepped"] / totals["full_m"]}


def main(argv=None) -> None:
  args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
  pairs, repeats = (400, 1) if args.quick else (4000, 5)
  rows, results = [], []
  for alpha in (0.05, 0.01):
    for spread in (False, True):
      r = measure(alpha, spread, pairs=pairs, rollouts=100, repeats=repeats)
      results.append(r)
      rows.append([f"{alpha:g}", r["mu"], str(r["pairs"]), f"{r['disagreement_rate']:.4f}",
                   f"{r['early_stop_rate']:.4f}", f"{r['wrong_sign_early_rate']:.4f}",
                   f"{r['rollouts_of_use_vs_full_m']:.3f}", f"{r['stepped_rollouts_vs_full_m']:.3f}"])
  header = ["α", "true μ", "pairs", "disagree with full-M DE", "stopped early", "early, against the sign of μ",
            "rollouts of use / full M", "stepped / full M"]
  notes = ["M = 100 in stages of 10, 30 and 100 rollouts; per-rollout paired difference N(μ, 2σ²), σ = 1; "
           "later stages roll out the smaller of 25 % and 100 % of the pairs that holds every running one.",
           "Full-M DE: the same race with α = 1e-12 (it never stops early), on the same rollouts.",
           "Stepped / full M above rollouts of use: a tier's padding (pairs no longer running, rolled out and "
           "dropped)."]
  name = "de_race_error_rate_quick" if args.quick else "de_race_error_rate"
  common.write_results(args.out, name, {"benchmark": "de_race_error_rate", "quick": args.quick,
                                        "results": results}, rows, header, notes)
  print((args.out / f"{name}.md").read_text())


if __name__ == "__main__":
  main()
