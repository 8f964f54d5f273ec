"""The evaluator as a search's objective: closed over a robot, a victim, sizes and devices.

A :class:`Fitness` is what :func:`mjx_attack.search.run_search` minimizes: ``fitness(key, deltas)`` is
:func:`~mjx_attack.evaluate.evaluate_perturbations` of those sizes, and it carries M, T and its mesh as
attributes, which the search reads to count its budget and place its state.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from brax.envs.base import Env
from jax.sharding import Mesh

from mjx_attack import sharding
from mjx_attack.compaction import Compaction
from mjx_attack.evaluate import (Evaluation, Policy, PolicyLanes, check_compaction, check_policy, check_sizes, episodes,
                                 evaluate_from_starts, evaluate_perturbations)
from mjx_attack.perturb import validate_perturbations


@dataclasses.dataclass(frozen=True, eq=False)
class Fitness:
  """The evaluator closed over a robot, a policy and sizes: ``fitness(key, deltas) -> Evaluation``.

  Made by :func:`make_fitness`. It carries its sizes, which
  :func:`mjx_attack.search.run_search` reads to count rollouts and env steps,
  and the devices it splits rollouts over, where the search places its state.

  Attributes:
    env, policy: the robot and the deterministic victim.
    num_rollouts: M, rollouts per candidate.
    horizon: T, steps per rollout.
    mesh: the devices the rollouts are split over.
    common_random_numbers, chunk_size, compaction: as :func:`evaluate_perturbations`.
    lane_policies: for :meth:`score_lanes` with a :class:`PolicyLanes`: the policy of each search lane
      (default: the first for every lane).
  """

  env: Env
  policy: Policy | PolicyLanes
  num_rollouts: int
  horizon: int
  mesh: Mesh
  common_random_numbers: bool = True
  chunk_size: int | None = None
  compaction: Compaction | None = None
  lane_policies: tuple[int, ...] | None = None

  def __call__(self, key: jax.Array, deltas: jax.Array) -> Evaluation:
    return evaluate_perturbations(
        key, self.env, self.policy, deltas, num_rollouts=self.num_rollouts, horizon=self.horizon,
        common_random_numbers=self.common_random_numbers, chunk_size=self.chunk_size, compaction=self.compaction,
        mesh=self.mesh)

  def score_lanes(self, keys: jax.Array, deltas: jax.Array) -> Evaluation:
    """L searches' candidates in one batch: lane l's B rows of ``deltas`` [L·B, N_a] on the episodes that
    ``fitness(keys[l], its rows)`` would step (so a lane scores as it would alone), against policy
    ``lane_policies[l]``. Returns the :class:`Evaluation` of all L·B candidates, lane-major."""
    count = keys.shape[0]
    deltas = validate_perturbations(deltas, self.env.action_size)
    per_lane = deltas.reshape((count, -1) + deltas.shape[1:])  # [L, B, N_a]
    lanes = self.lane_policies if self.lane_policies is not None else (0,) * count
    if len(lanes) != count:
      raise ValueError(f"the fitness has {len(lanes)} lane policies, the search {count} lanes")
    _, reset_keys = jax.vmap(
        lambda key, lane: episodes(key, lane, self.num_rollouts, self.common_random_numbers))(keys, per_lane)
    reset_keys = reset_keys.reshape((deltas.shape[0], self.num_rollouts) + reset_keys.shape[2:])  # [L·B, M]
    policy_index = jnp.repeat(jnp.asarray(lanes, jnp.int32), per_lane.shape[1])
    return evaluate_from_starts(self.env, self.policy, deltas, reset_keys, horizon=self.horizon,
                                chunk_size=self.chunk_size, compaction=self.compaction, mesh=self.mesh,
                                policy_index=policy_index)


def make_fitness(
    env: Env,
    policy: Policy,
    *,
    num_rollouts: int,
    horizon: int,
    common_random_numbers: bool = True,
    chunk_size: int | None = None,
    compaction: Compaction | None = None,
    mesh: Mesh | None = None,
    lane_policies: tuple[int, ...] | None = None,
) -> Fitness:
  """The evaluator closed over a robot, a policy and sizes: a :class:`Fitness`, ``fitness(key, deltas)``.

  Checks the policy against the env once, here, so a mismatched action size is
  a clear error before anything is compiled. ``mesh`` (default: every visible
  device) is fixed here. ``policy`` may be a :class:`PolicyLanes`, with
  ``lane_policies`` naming each search lane's policy (:meth:`Fitness.score_lanes`).
  """
  check_sizes(num_rollouts, horizon, chunk_size)
  check_policy(env, policy)
  if lane_policies is not None:
    lane_policies = tuple(int(i) for i in lane_policies)
    available = len(policy.policies) if isinstance(policy, PolicyLanes) else 1
    if not lane_policies or not all(0 <= i < available for i in lane_policies):
      raise ValueError(f"lane_policies must name policies 0 … {available - 1}, got {lane_policies!r}")
  check_compaction(policy, compaction)
  return Fitness(env, policy, num_rollouts, horizon, sharding.resolve_mesh(mesh), common_random_numbers, chunk_size,
                 compaction, lane_policies)
