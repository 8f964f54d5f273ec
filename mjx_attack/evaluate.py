"""The evaluator: P candidate perturbations × M rollouts in one jitted MJX step loop.

All P×M rollouts are flattened into one batch, vmapped, and stepped together by
a single ``lax.scan`` over the horizon. Only reductions leave the loop (returns,
episode lengths, divergence flags), never trajectories.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import jaxlib.version
from brax.envs.base import Env
import numpy as np
from flax import struct
from jax.sharding import Mesh

from mjx_attack import sharding
from mjx_attack.compaction import Compaction, Rollout, run_compacted
from mjx_attack.envs.base import REWARD_TERMS, traced_once
from mjx_attack.envs.pipeline import for_batch
from mjx_attack.perturb import perturb_action, validate_perturbations

Policy = Callable[[jax.Array], jax.Array]  # observation [N_s] -> action [N_a]


@dataclasses.dataclass(frozen=True, eq=False)
class PolicyLanes:
  """Several victims of one robot as one policy: an episode acts with the policy its row names.

  Lets searches against different policies (policy seeds, say) share one batch: every episode runs each
  policy on its observation and keeps the action of its own (the victims' networks are small beside the
  physics, so this costs little and keeps every episode independent of the batch's layout).

  Attributes:
    policies: the deterministic policies, observation [N_s] -> action [N_a]; index i is policy i.
  """

  policies: tuple[Policy, ...]

  def __post_init__(self):
    if not self.policies:
      raise ValueError("PolicyLanes needs at least one policy")

  def act(self, obs: jax.Array, index: jax.Array) -> jax.Array:
    """The action of policy ``index`` (a traced int) at ``obs``."""
    if len(self.policies) == 1:
      return self.policies[0](obs)
    return jnp.stack([policy(obs) for policy in self.policies])[index]


def _act(policy, obs: jax.Array, index: jax.Array) -> jax.Array:
  return policy.act(obs, index) if isinstance(policy, PolicyLanes) else policy(obs)


@struct.dataclass
class Evaluation:
  """Scores of P candidates over M rollouts each.

  Attributes:
    mean_return: [P] mean cumulative reward over the M rollouts (paper Eq. 7);
      NaN for a candidate any of whose rollouts diverged.
    returns: [P, M] cumulative reward of each rollout, up to termination,
      divergence or the horizon.
    lengths: [P, M] steps survived (== horizon for a rollout that never fell).
    diverged: [P, M] True where the simulation produced NaN/inf while alive.
    mean_speed: [P, M] mean forward (+x) velocity in m/s over the steps survived
      (NaN for an env that reports no ``x_velocity`` metric).
    fell: [P, M] True where the episode terminated (torso left the healthy
      range), a fall on the horizon's last step included (its length is T).
    terms: reward term name -> [P, M] its sum over the rollout, for the terms
      of :data:`mjx_attack.envs.base.REWARD_TERMS` the env reports (the
      paper's robots report all: forward + ctrl + contact + survive = return;
      ``reward_ctrl_applied`` is the control cost on the clamped torque).
    horizon: T, the steps each rollout was given (static).
  """

  mean_return: jax.Array
  returns: jax.Array
  lengths: jax.Array
  diverged: jax.Array
  mean_speed: jax.Array
  fell: jax.Array
  terms: dict
  horizon: int = struct.field(pytree_node=False, kw_only=True)

  @property
  def reached_horizon(self) -> jax.Array:
    """[P, M] True where the robot stood through all T steps (neither fell nor diverged)."""
    return ~self.fell & ~self.diverged

  @property
  def living_fraction(self) -> jax.Array:
    """[P] share of each candidate's M×T stepped env steps in which its robot still stood (the
    physics a perfect compaction keeps; the search history averages it per generation)."""
    return jnp.mean(self.lengths, axis=1) / self.horizon


def check_policy(env: Env, policy: Policy) -> None:
  """Raises ValueError if ``policy`` (or any of a :class:`PolicyLanes`) does not map env observations to
  env actions."""
  if isinstance(policy, PolicyLanes):
    for member in policy.policies:
      check_policy(env, member)
    return
  obs = jax.ShapeDtypeStruct((env.observation_size,), jnp.float32)
  try:
    action = jax.eval_shape(policy, obs)
  except Exception as error:  # the policy's own shape error, re-raised with context
    raise ValueError(
        f"policy cannot take this env's observation of size {env.observation_size}: {error}"
    ) from error
  if getattr(action, "shape", None) != (env.action_size,):
    raise ValueError(
        f"policy returns actions of shape {getattr(action, 'shape', action)}, "
        f"but the env has {env.action_size} actuators"
    )


def check_sizes(num_rollouts: int, horizon: int, chunk_size: int | None) -> None:
  """ValueError unless M, T and the chunk size (None: one chunk) are integers >= 1."""
  if not isinstance(num_rollouts, int) or num_rollouts < 1:
    raise ValueError(f"num_rollouts (M) must be an integer >= 1, got {num_rollouts!r}")
  if not isinstance(horizon, int) or horizon < 1:
    raise ValueError(f"horizon (T) must be an integer >= 1, got {horizon!r}")
  if chunk_size is not None and (not isinstance(chunk_size, int) or chunk_size < 1):
    raise ValueError(f"chunk_size must be an integer >= 1 or None, got {chunk_size!r}")


def _step(env: Env, policy: Policy, rollout: Rollout, delta: jax.Array, policy_index: jax.Array) -> Rollout:
  """One perturbed env step of one rollout; a fallen or diverged rollout's results stop changing."""
  action = _act(policy, rollout.state.obs, policy_index)
  state = traced_once(env.step)(rollout.state, perturb_action(action, delta))
  finite = jnp.isfinite(state.reward) & jnp.all(jnp.isfinite(state.obs))
  counted = rollout.alive & finite
  return Rollout(
      state=state,
      alive=counted & (state.done == 0),
      total=rollout.total + jnp.where(counted, state.reward, 0.0),
      length=rollout.length + counted.astype(jnp.int32),
      diverged=rollout.diverged | (rollout.alive & ~finite),
      speed=rollout.speed + jnp.where(counted, state.metrics.get("x_velocity", jnp.nan), 0.0),
      fell=rollout.fell | (counted & (state.done != 0)),
      terms={name: total + jnp.where(counted, state.metrics[name], 0.0) for name, total in rollout.terms.items()},
  )


def _start(env: Env, reset_key: jax.Array) -> Rollout:
  zero = jnp.float32(0)
  state = traced_once(env.reset)(reset_key)
  terms = {name: zero for name in REWARD_TERMS if name in state.metrics}
  return Rollout(state, jnp.bool_(True), zero, jnp.int32(0), jnp.bool_(False), zero, jnp.bool_(False), terms)


def _starts(env: Env, reset_keys: jax.Array) -> Rollout:
  """A batch of fresh rollouts, one per key."""
  return jax.vmap(lambda key: _start(env, key))(reset_keys)


def _rollouts(env: Env, policy: Policy, horizon: int, deltas: jax.Array, reset_keys: jax.Array,
              policy_index: jax.Array) -> tuple:
  """N perturbed episodes side by side, stepped to the horizon (fallen steps masked): their results.

  One scan over the horizon of the vmapped step. Scanning outside the vmap gives the same program as a
  vmapped per-episode scan (the same results, bit for bit), but JAX traces the step once instead of
  tracing it and then batching the scan's body: an Ant evaluator traces in about half the time.
  """
  step = jax.vmap(lambda rollout, delta, index: _step(env, policy, rollout, delta, index))
  rollout, _ = jax.lax.scan(lambda r, _: (step(r, deltas, policy_index), None), _starts(env, reset_keys), None,
                            length=horizon)
  return _results(rollout)


def _results(rollout: Rollout) -> tuple:
  """What leaves the loop: (return, length, diverged, summed x-velocity, fell, term sums); never the state."""
  return rollout.total, rollout.length, rollout.diverged, rollout.speed, rollout.fell, rollout.terms


def _rollouts_compacted(env: Env, policy: Policy, horizon: int, deltas: jax.Array, reset_keys: jax.Array,
                        compaction: Compaction) -> tuple[jax.Array, ...]:
  """The batch's episode results with the physics of fallen robots skipped (see :mod:`mjx_attack.compaction`)."""
  index = jnp.int32(0)  # one policy: make_fitness refuses compaction for PolicyLanes of several
  return _results(run_compacted(lambda r, d: _step(env, policy, r, d, index), _starts(env, reset_keys), deltas,
                                horizon, compaction))


def _in_chunks(rollouts: Callable, rows: tuple[jax.Array, ...], chunk_size: int | None) -> tuple[jax.Array, ...]:
  """``rollouts(*rows)`` (every row array [N, ...], one episode a row), at most ``chunk_size`` episodes at
  once, one chunk after another (the
  last chunk padded with repeats of its last episode, whose results are dropped).

  Not lax.map(batch_size=...): that vmaps a per-episode function over a chunk (a vmapped lax.switch of the
  compacted evaluator would run every branch) and traces it again for the remainder. Here each chunk is one
  call of the batched function.
  """
  count = rows[0].shape[0]
  if chunk_size is None or chunk_size >= count:
    return rollouts(*rows)
  chunks = -(-count // chunk_size)
  pad = chunks * chunk_size - count

  def split(x):
    x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x
    return x.reshape((chunks, chunk_size) + x.shape[1:])

  out = jax.lax.map(lambda args: rollouts(*args), tuple(split(x) for x in rows))
  return jax.tree.map(lambda x: x.reshape((chunks * chunk_size,) + x.shape[2:])[:count], out)


# jaxlib before 0.11.1 splits a batched LAPACK call over XLA's CPU thread pool once the batch's work reaches
# 200,000 FLOP (a Cholesky factorization of an n×n matrix counts n³/3) and blocks the calling pool thread until
# the pieces are done. MJX factorizes nv×nv matrices per rollout (the mass matrix, Newton's Hessian, Euler's
# implicit damping), some of them concurrently, and once every pool thread waits inside such a call no
# thread is left to run the pieces: the evaluation never returns (Hopper: 3000 rollouts in one call hang on two
# cores, 2400 return). jaxlib 0.11.1 runs the batch in the calling thread (jax-ml/jax 859992407d). Until then the
# evaluator steps at most :func:`lapack_safe_chunk` rollouts per call on the CPU.
_LAPACK_SPLIT_FLOP = 200_000
_JAXLIB_SPLITS_LAPACK = jaxlib.version.__version_info__ < (0, 11, 1)


def lapack_safe_chunk(env: Env, mesh: Mesh) -> int | None:
  """The most rollouts one batched call may step before jaxlib splits MJX's Cholesky factorizations over the
  CPU thread pool (see ``_LAPACK_SPLIT_FLOP``); None where nothing splits (a GPU, MuJoCo Warp, an env
  without an MJX model, a jaxlib that runs LAPACK batches in one thread)."""
  if not _JAXLIB_SPLITS_LAPACK or mesh.devices.flat[0].platform != "cpu" or getattr(env, "impl", "jax") != "jax":
    return None
  nv = getattr(getattr(env, "sys", None), "nv", None)
  if not isinstance(nv, int) or nv < 1:
    return None
  return max(1, (_LAPACK_SPLIT_FLOP - 1) // max(1, nv ** 3 // 3))


def _bounded_chunk(chunk_size: int | None, bound: int | None, count: int) -> int | None:
  """``chunk_size`` for ``count`` rollouts, or where a chunk would pass ``bound``, equal chunks within it."""
  if bound is None or min(chunk_size or count, count) <= bound:
    return chunk_size
  chunks = -(-count // bound)
  return -(-count // chunks)


def _rollouts_fn(env, policy, horizon, chunk_size, compaction, mesh):
  """``(flat_deltas [N, N_a], reset_keys [N], policy_index [N]) -> the [N] results``, jitted and split over
  ``mesh``.

  Jitted even when called eagerly: otherwise every MJX op of reset and of the code
  around the scan would be dispatched and compiled one by one (minutes on CPU);
  inside a caller's jit it is inlined.
  """

  def batch(deltas, reset_keys, policy_index):
    sized = for_batch(env, deltas.shape[0])  # MuJoCo Warp: contact buffers for this many rollouts
    if compaction is not None:
      return _rollouts_compacted(sized, policy, horizon, deltas, reset_keys, compaction)
    return _rollouts(sized, policy, horizon, deltas, reset_keys, policy_index)

  bound = lapack_safe_chunk(env, mesh)

  def rollouts(flat_deltas, reset_keys, policy_index):  # N: this device's share
    return _in_chunks(batch, (flat_deltas, reset_keys, policy_index),
                      _bounded_chunk(chunk_size, bound, flat_deltas.shape[0]))

  return jax.jit(sharding.shard_rollouts(rollouts, mesh))


_cached_rollouts_fn = functools.lru_cache(maxsize=16)(_rollouts_fn)


def _jitted_rollouts(env, policy, horizon, chunk_size, compaction, mesh, *, tracing: bool):
  """:func:`_rollouts_fn`, the same jitted function for the same robot, policy and sizes.

  Eager callers (a re-score, a quality check, a loop in a notebook) then trace
  and compile once per shape, not once per call (seconds of MJX tracing even
  when the persistent compilation cache holds the executable). Held by identity
  of ``env`` and ``policy``. Not cached inside a caller's trace (there it is
  inlined, and the policy is often a closure over that trace's values) or for an
  unhashable policy (e.g. a dataclass of arrays).
  """
  if tracing:
    return _rollouts_fn(env, policy, horizon, chunk_size, compaction, mesh)
  try:
    return _cached_rollouts_fn(env, policy, horizon, chunk_size, compaction, mesh)
  except TypeError:  # unhashable env or policy
    return _rollouts_fn(env, policy, horizon, chunk_size, compaction, mesh)


def episodes(key: jax.Array, deltas: jax.Array, num_rollouts: int,
             common_random_numbers: bool = True) -> tuple[jax.Array, jax.Array]:
  """The P×M episodes the evaluator steps for ``deltas`` [P, N_a]: (flat δ [P·M, N_a], candidate-major, and
  one reset key per episode). With common random numbers episode m of every candidate starts from
  ``split(key, M)[m]``; without, each of the P·M episodes gets its own key."""
  flat_count = deltas.shape[0] * num_rollouts
  if common_random_numbers:
    # Index, not jnp.tile: a typed key array has shape () per key, a legacy uint32 one (2,).
    reset_keys = jax.random.split(key, num_rollouts)[jnp.arange(flat_count) % num_rollouts]
  else:
    reset_keys = jax.random.split(key, flat_count)
  return jnp.repeat(deltas, num_rollouts, axis=0), reset_keys


def evaluate_perturbations(
    key: jax.Array,
    env: Env,
    policy: Policy | PolicyLanes,
    deltas: jax.Array,
    *,
    num_rollouts: int,
    horizon: int,
    common_random_numbers: bool = True,
    chunk_size: int | None = None,
    compaction: Compaction | None = None,
    mesh: Mesh | None = None,
    policy_index: jax.Array | None = None,
) -> Evaluation:
  """Scores candidate perturbations by their mean cumulative perturbed reward.

  A pure function of its array arguments: callers may ``jax.jit`` it (with
  ``env``, ``policy`` and the keyword sizes static, e.g. through
  :func:`mjx_attack.fitness.make_fitness`), vmap it or call it inside their own scan.

  Args:
    key: PRNG key for the initial states.
    env: a Brax env (see :func:`mjx_attack.envs.make_env`).
    policy: deterministic policy, observation [N_s] -> torque signal [N_a], or a
      :class:`PolicyLanes` of several (``policy_index`` says whose each candidate is).
    deltas: [P, N_a] candidate perturbations δ (a' = a + δ⊙a).
    num_rollouts: M, rollouts per candidate.
    horizon: T, steps per rollout (episodes end earlier on a fall).
    common_random_numbers: if True (default) every candidate is scored on the
      same M initial states, so differences between candidates are not reset
      noise; if False each of the P×M rollouts draws its own initial state.
    chunk_size: if set, at most this many rollouts are stepped at once (a
      ``lax.map`` over chunks, the last padded to size), bounding device memory
      for very large P×M. On a CPU whose jaxlib splits LAPACK batches over its
      thread pool (before 0.11.1), chunks never pass :func:`lapack_safe_chunk`
      (equal chunks within it), which keeps such a batch from hanging.
    compaction: if set, the physics of fallen robots is skipped: every
      ``compaction.segment`` steps the living rollouts move to the front and
      only the smallest halved prefix holding them is stepped (see
      :mod:`mjx_attack.compaction`). Same arithmetic per rollout (single
      episodes move only as with any change of batch layout); pays off when
      most robots fall early (strong attacks), costs ``levels + 1`` times the
      compile.
    mesh: the devices the P×M rollouts are split over (see
      :mod:`mjx_attack.sharding`); None (default) uses every visible device.
      On several devices ``chunk_size`` and compaction apply per device, and
      the returned arrays are replicated on all of them. A one-device mesh runs
      the unsharded code.
    policy_index: [P] which policy of a :class:`PolicyLanes` acts for each
      candidate (default: the first).

  Returns:
    An :class:`Evaluation` with [P] means and [P, M] per-rollout results.
  """
  check_sizes(num_rollouts, horizon, chunk_size)
  deltas = validate_perturbations(deltas, env.action_size)
  flat_deltas, reset_keys = episodes(key, deltas, num_rollouts, common_random_numbers)
  return _evaluate_episodes(env, policy, flat_deltas, reset_keys, _candidate_policies(policy_index, deltas.shape[0]),
                            num_rollouts=num_rollouts, horizon=horizon, chunk_size=chunk_size, compaction=compaction,
                            mesh=mesh)


def _candidate_policies(policy_index: jax.Array | None, count: int) -> jax.Array:
  if policy_index is None:
    return jnp.zeros((count,), jnp.int32)
  return jnp.broadcast_to(jnp.asarray(policy_index, jnp.int32), (count,))


def _evaluate_episodes(env: Env, policy, flat_deltas: jax.Array, reset_keys: jax.Array, policy_index: jax.Array, *,
                       num_rollouts: int, horizon: int, chunk_size: int | None, compaction: Compaction | None,
                       mesh: Mesh | None) -> Evaluation:
  """The :class:`Evaluation` of P candidates' P·M episodes (candidate-major rows: flat δ, reset keys), each
  candidate acting with policy ``policy_index`` [P]."""
  check_compaction(policy, compaction)
  num_candidates = flat_deltas.shape[0] // num_rollouts
  rows = (flat_deltas, reset_keys, jnp.repeat(policy_index, num_rollouts))
  tracing = any(isinstance(x, jax.core.Tracer) for x in rows)
  run = _jitted_rollouts(env, policy, horizon, chunk_size, compaction, sharding.resolve_mesh(mesh), tracing=tracing)
  flat = run(*rows)

  returns, lengths, diverged, speed_sum, fell, terms = jax.tree.map(
      lambda x: x.reshape(num_candidates, num_rollouts), flat)
  mean = jnp.where(jnp.any(diverged, axis=1), jnp.nan, jnp.mean(returns, axis=1))
  mean_speed = speed_sum / jnp.maximum(lengths, 1)
  return Evaluation(mean, returns, lengths, diverged, mean_speed, fell, terms, horizon=horizon)


def evaluate_from_starts(env: Env, policy: Policy | PolicyLanes, deltas: jax.Array, reset_keys: jax.Array, *,
                         horizon: int, chunk_size: int | None = None, compaction: Compaction | None = None,
                         mesh: Mesh | None = None, policy_index: jax.Array | None = None) -> Evaluation:
  """:func:`evaluate_perturbations` with common random numbers on the episodes of ``reset_keys``: every
  candidate of ``deltas`` [P, N_a] starts its R rollouts from them. With ``reset_keys`` a slice of
  ``split(key, M)`` it scores those of the M rollouts that ``evaluate_perturbations(key, …)`` steps, so a
  long re-score can run in pieces (:func:`join_evaluations` puts them together).

  ``reset_keys`` is [R] (every candidate's) or [P, R] (row p: candidate p's own R episodes, e.g. the
  re-score rollouts of the policy ``policy_index`` [P] names in a :class:`PolicyLanes`)."""
  per_candidate = len(key_batch_shape(reset_keys)) == 2
  num_rollouts = int(reset_keys.shape[1 if per_candidate else 0])
  check_sizes(num_rollouts, horizon, chunk_size)
  deltas = validate_perturbations(deltas, env.action_size)
  if per_candidate:
    if reset_keys.shape[0] != deltas.shape[0]:
      raise ValueError(f"reset_keys has rows for {reset_keys.shape[0]} candidates, deltas {deltas.shape[0]}")
    flat_keys = reset_keys.reshape((-1,) + reset_keys.shape[2:])
  else:
    flat_keys = reset_keys[jnp.arange(deltas.shape[0] * num_rollouts) % num_rollouts]
  return _evaluate_episodes(env, policy, jnp.repeat(deltas, num_rollouts, axis=0), flat_keys,
                            _candidate_policies(policy_index, deltas.shape[0]), num_rollouts=num_rollouts,
                            horizon=horizon, chunk_size=chunk_size, compaction=compaction, mesh=mesh)


def check_compaction(policy: Policy | PolicyLanes, compaction: Compaction | None) -> None:
  """ValueError for compaction with several policies in one batch (it reorders the episodes)."""
  if compaction is not None and isinstance(policy, PolicyLanes) and len(policy.policies) > 1:
    raise ValueError("compaction moves episodes within the batch and cannot carry each one's policy; "
                     "score several policies without compaction")


def key_batch_shape(keys: jax.Array) -> tuple[int, ...]:
  """The batch shape of an array of PRNG keys (typed keys, or raw uint32 keys with a trailing [2]): () for
  one key."""
  typed = jnp.issubdtype(keys.dtype, jax.dtypes.prng_key)
  return tuple(keys.shape if typed else keys.shape[:-1])


def join_evaluations(parts: list[Evaluation]) -> Evaluation:
  """Evaluations of the same candidates on disjoint rollouts, as one over all of them (rollouts in order)."""
  if not parts:
    raise ValueError("join_evaluations needs at least one evaluation, got none")
  per_rollout = [part.replace(mean_return=None) for part in parts]  # the [P] means are recomputed below
  joined = jax.tree.map(lambda *arrays: np.concatenate([np.asarray(a) for a in arrays], axis=1), *per_rollout)
  mean = np.where(np.any(joined.diverged, axis=1), np.nan, np.mean(joined.returns, axis=1)).astype(np.float32)
  return joined.replace(mean_return=mean)


def summarize(evaluation: Evaluation, index: int = 0) -> dict:
  """Candidate ``index`` of an evaluation as host numbers: mean and spread of the
  return, fall rate, mean time to fall (None if none fell), episode length, speed,
  diverged rollouts, the mean of each reward term, and the per-rollout returns
  and lengths."""
  lengths = np.asarray(evaluation.lengths[index])
  fell = np.asarray(evaluation.fell[index])
  returns = np.asarray(evaluation.returns[index])
  return {
      "mean_return": float(evaluation.mean_return[index]),
      "std_return": float(np.std(returns)),
      "fall_rate": float(np.mean(fell)),
      "mean_time_to_fall_steps": float(np.mean(lengths[fell])) if fell.any() else None,
      "mean_episode_length": float(np.mean(lengths)),
      "mean_forward_speed_m_per_s": float(np.mean(np.asarray(evaluation.mean_speed[index]))),
      "num_diverged": int(np.sum(np.asarray(evaluation.diverged[index]))),
      "reward_terms": {name: float(np.mean(np.asarray(total[index]))) for name, total in evaluation.terms.items()},
      "returns": returns,
      "lengths": lengths,
  }
