"""Compaction: step the physics of living rollouts only.

The plain evaluator steps every rollout to the horizon and masks the fallen
ones, so a strong attack (most robots down by step 200) pays for a thousand
physics steps of each fallen robot. With compaction the horizon is cut into
segments. Before each segment the living rollouts are moved to the front of the
batch and only the smallest prefix among N, ⌈N/2⌉, ⌈N/4⌉, … (``levels`` halvings)
that holds all of them is stepped; a segment with no rollout alive is skipped.
Each prefix size is one compiled branch of a ``lax.switch``, so compilation
costs about ``levels + 1`` times the plain loop's.

Per rollout the arithmetic is the plain loop's. Like any change of batch
layout (chunking, candidate order) it can still move single episodes: XLA's
code for a row depends on its position in the batch and a robot near a fall
amplifies last-bit differences; means over M rollouts agree within sampling
noise (tested on a short horizon; ``benchmarks/compaction.py``). The saving is
the dead fraction of the batch, rounded down to halves: none while more than
half the robots stand, up to ``1 − 2^-levels`` once nearly all have fallen.

The step function must keep a fallen rollout's results unchanged (the
evaluator's masking does), since a fallen rollout outside the stepped prefix is
simply not stepped. The batch is reordered and cut with
:func:`~mjx_attack.envs.pipeline.map_rollouts`, which leaves MuJoCo Warp's
buffers shared by the whole batch (contacts) as they are.

When it pays: :class:`CompactionPolicy` switches a search between the plain and
the compacted evaluator chunk by chunk, from the living-step fraction the
search measured last, at the crossover ``benchmarks/compaction.py`` measured
(:data:`MEASURED_CROSSOVER`). The search's keys do not change with the switch,
but its batch layout does, so single episodes (and so the trajectory) may move
as with any other layout change.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_attack.envs.pipeline import map_rollouts


class Rollout(NamedTuple):
  """One rollout's loop carry (batched: every field has a leading rollout axis)."""

  state: Any  # the env's brax State
  alive: jax.Array  # bool: neither fallen nor diverged nor past the horizon
  total: jax.Array  # cumulative reward
  length: jax.Array  # int32 steps survived
  diverged: jax.Array  # bool
  speed: jax.Array  # summed forward velocity
  fell: jax.Array  # bool: the episode terminated (torso out of range), the horizon's last step included
  terms: dict = {}  # reward term name -> its sum over the counted steps (the terms the env reports)


@dataclasses.dataclass(frozen=True)
class Compaction:
  """How the evaluator skips fallen rollouts.

  Attributes:
    segment: steps between re-sorts of the batch (smaller follows the deaths
      more closely; each re-sort gathers the whole batch state once).
    levels: halvings of the stepped batch available (0 keeps the full batch
      but still skips segments in which every rollout is down).
  """

  segment: int = 50
  levels: int = 3

  def __post_init__(self):
    if not isinstance(self.segment, int) or self.segment < 1:
      raise ValueError(f"compaction segment must be >= 1 step, got {self.segment!r}")
    if not isinstance(self.levels, int) or self.levels < 0:
      raise ValueError(f"compaction levels must be >= 0, got {self.levels!r}")


def prefix_sizes(count: int, levels: int) -> tuple[int, ...]:
  """The stepped-prefix sizes for a batch of ``count``: count, ⌈count/2⌉, … (distinct, descending)."""
  sizes = []
  for level in range(levels + 1):
    size = -(-count // 2**level)
    if not sizes or size < sizes[-1]:
      sizes.append(size)
  return tuple(sizes)


def run_compacted(
    step: Callable[[Rollout, jax.Array], Rollout],
    init: Rollout,
    deltas: jax.Array,
    horizon: int,
    config: Compaction,
) -> Rollout:
  """Runs ``step`` (one rollout, one env step) ``horizon`` times over a batch, living rollouts only.

  Args:
    step: ``(rollout, delta) -> rollout`` for one rollout; a rollout that is not
      ``alive`` must come out with its results unchanged.
    init: the batch's initial carry, leading axis N.
    deltas: [N, N_a] each rollout's perturbation.
    horizon: T, steps per rollout.
    config: segment length and halvings.

  Returns:
    The final carry in the original rollout order.
  """
  count = deltas.shape[0]
  sizes = prefix_sizes(count, config.levels)
  batched_step = jax.vmap(step)
  num_segments = -(-horizon // config.segment)

  def stepped_prefix(size: int):
    def run(carry: Rollout, deltas: jax.Array, first_step: jax.Array) -> Rollout:
      head = map_rollouts(lambda x: x[:size], carry)

      def body(rollout, t):
        # The last segment may run past the horizon: those steps count for nobody.
        return batched_step(rollout._replace(alive=rollout.alive & (t < horizon)), deltas[:size]), None

      head, _ = jax.lax.scan(body, head, first_step + jnp.arange(config.segment))
      return map_rollouts(lambda x, h: x.at[:size].set(h), carry, head)

    return run

  def skip(carry: Rollout, deltas: jax.Array, first_step: jax.Array) -> Rollout:
    del deltas, first_step
    return carry

  branches = [stepped_prefix(size) for size in sizes] + [skip]
  smaller = jnp.asarray(sizes[1:], jnp.int32)

  def segment(loop, index):
    carry, deltas, origin = loop
    order = jnp.argsort(~carry.alive, stable=True)  # living rollouts first
    carry, deltas, origin = map_rollouts(lambda x: x[order], (carry, deltas, origin))
    living = jnp.sum(carry.alive, dtype=jnp.int32)
    # Branch k steps sizes[k]: the number of smaller prefixes that still hold every living rollout.
    branch = jnp.where(living == 0, len(sizes), jnp.sum(living <= smaller, dtype=jnp.int32))
    carry = jax.lax.switch(branch, branches, carry, deltas, index * config.segment)
    return (carry, deltas, origin), None

  origin = jnp.arange(count, dtype=jnp.int32)
  (carry, _, origin), _ = jax.lax.scan(segment, (init, deltas, origin), jnp.arange(num_segments))
  return map_rollouts(lambda x: x[jnp.argsort(origin)], carry)


class Crossover(NamedTuple):
  """A measured crossover: at or below ``living_fraction`` the compacted evaluator was faster (compile apart);
  0 where it was faster at no set measured."""

  living_fraction: float
  source: str  # the benchmark JSON holding it (``crossover.living_fraction``)
  device: str  # what measured it, at which sizes


# Per JAX backend: ``crossover.living_fraction`` of ``python -m benchmarks.compaction`` (``--quick`` on a CPU),
# 0 where that found no crossover (compaction then never switches itself on); a backend not listed uses the
# CPU's.
# - CPU (2 cores): the compacted evaluator was >= 1.1× faster at every set, the most alive one included (its
#   segmented loop alone gains there), so its crossover is the most alive set measured, 99.4 % living; its
#   compile (3-5× the plain one's) took 89-340 evaluations to repay, which is why the CLI leaves it off on a CPU.
# - GPU (H200, Warp, paper sizes): no set was faster, from 95 % living down to the harshest late-search set's
#   85 %. The compacted evaluator took what the segmented loop alone takes at every set (within 0.3 %), so
#   its halvings, which start only where at most half the batch still stands, saved nothing there. The
#   crossover, if any, lies below 85 %; ``--compaction-threshold`` sets one.
MEASURED_CROSSOVER = {
    "cpu": Crossover(0.994, "benchmarks/results/compaction_quick.json",
                     "2-core CPU, toy sizes (8 candidates × M = 8 × T = 300, Compaction(50, 3))"),
    "gpu": Crossover(0.0, "benchmarks/results/compaction.json",
                     "NVIDIA H200, Warp, paper sizes (240 candidates × M = 100 × T = 1000, Compaction(50, 3)): "
                     "no crossover from 95 % to 85 % living"),
}

PLAIN, COMPACTED = "plain", "compacted"  # the evaluators a CompactionPolicy picks between


def measured_crossover(backend: str | None = None) -> Crossover:
  """The crossover measured on ``backend`` (default: JAX's default backend), else the CPU's."""
  return MEASURED_CROSSOVER.get(backend or jax.default_backend(), MEASURED_CROSSOVER["cpu"])


def _default_threshold() -> float:
  return measured_crossover().living_fraction


@dataclasses.dataclass(frozen=True)
class CompactionPolicy:
  """When a search scores its next chunk with the compacted evaluator rather than the plain one.

  The rule: compacted while the living-step fraction of the last generation
  scored (the previous chunk's last) is at or below ``threshold``, plain above
  it. Before any measurement (the first chunk, or an objective that reports
  none) compacted only if ``threshold >= 1``, i.e. if it wins even with every
  robot standing, so that neither evaluator is compiled for nothing. The
  compacted evaluator costs about ``levels + 1`` times the plain compile, paid
  the first time it is picked (the search's compile time counts it).

  Attributes:
    compaction: the compacted evaluator's segment and halvings.
    threshold: living fraction in [0, 1]; default the crossover measured on
      this backend (:func:`measured_crossover`). 1 compacts from the start,
      0 only once no robot stands.
  """

  compaction: Compaction = Compaction()
  threshold: float = dataclasses.field(default_factory=_default_threshold)

  def __post_init__(self):
    if not (isinstance(self.threshold, (int, float)) and math.isfinite(self.threshold)
            and 0 <= self.threshold <= 1):
      raise ValueError(f"compaction threshold must be a living fraction in [0, 1], got {self.threshold!r}")

  def use_compacted(self, living_fraction: float | None) -> bool:
    """The rule above for the last measured living fraction (None or NaN: not measured)."""
    if living_fraction is None or not math.isfinite(living_fraction):
      return self.threshold >= 1
    return living_fraction <= self.threshold

  def choose(self, history: dict) -> str:
    """:data:`PLAIN` or :data:`COMPACTED` for the next chunk, from a search history
    (:func:`mjx_attack.search.history.history_arrays`; a sweep's lanes are averaged)."""
    living = np.asarray(history.get("living_fraction", ()), np.float64)
    last = living[-1] if len(living) else np.full(1, np.nan)
    measured = float(np.mean(last)) if np.all(np.isfinite(last)) else None
    return COMPACTED if self.use_compacted(measured) else PLAIN
