"""The paper-style CPU baseline: MuJoCo C through the ``mujoco`` bindings, policy in numpy.

Same MJCF and solver options as the MJX env (its physics setting; ``brax`` is Newton,
1 iteration, 4 line-search iterations, Euler damping off), same frame skip, same
reward (contact cost from ``mj_rnePostConstraint``), same policy weights, one rollout
after another.
Ant only: its observation (qpos[2:], qvel) is simple to reproduce exactly.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

import mujoco
import numpy as np

from mjx_attack.envs.ant import ANT_REWARD
from mjx_attack.physics import DEFAULT_PHYSICS
from mjx_attack.reference import numpy_policy


def rollout(model, policy, delta, qpos0, qvel0, horizon: int, n_frames: int) -> tuple[float, int]:
  """One perturbed Ant episode in MuJoCo C: (cumulative reward, steps survived)."""
  data = mujoco.MjData(model)
  data.qpos[:], data.qvel[:] = qpos0, qvel0
  mujoco.mj_forward(model, data)
  dt = model.opt.timestep * n_frames
  total, reward = 0.0, ANT_REWARD
  for t in range(horizon):
    obs = np.concatenate([data.qpos[2:], data.qvel])
    action = policy(obs)
    data.ctrl[:] = action + delta * action
    x_before = data.xpos[1, 0]
    for _ in range(n_frames):
      mujoco.mj_step(model, data)
    mujoco.mj_rnePostConstraint(model, data)
    contact = reward.contact_cost_weight * np.sum(np.square(np.clip(data.cfrc_ext[1:], *reward.contact_force_range)))
    velocity = (data.xpos[1, 0] - x_before) / dt
    total += (reward.forward_weight * velocity - reward.ctrl_cost_weight * np.sum(np.square(data.ctrl))
              - contact + reward.healthy_reward)
    z = data.xpos[1, 2]
    if not reward.healthy_z_range[0] <= z <= reward.healthy_z_range[1]:
      return total, t + 1
  return total, horizon


_WORKER = {}


def load(env_name: str = "ant", physics: str = DEFAULT_PHYSICS) -> None:
  """Loads the model (in ``physics``, the engine's setting) and the numpy policy into this process (untimed)."""
  _init_worker(env_name, physics)


def _init_pool_worker(env_name: str, physics: str):
  # Pool workers use JAX only to load the policy: keep it off the GPU, which 16 processes would exhaust.
  import jax

  jax.config.update("jax_platforms", "cpu")
  _init_worker(env_name, physics)


def _init_worker(env_name: str, physics: str):
  from mjx_attack.envs import make_env
  from mjx_attack.policies import load_policy

  env = make_env(env_name, physics=physics)
  _WORKER.update(model=env.physics.apply_mujoco(env.sys.mj_model),  # the engine's solver options, tolerance included
                 policy=numpy_policy(load_policy(env_name, env).params),
                 n_frames=env._n_frames, init_q=np.asarray(env.sys.init_q))


def _worker_rollout(args):
  delta, seed, horizon = args
  rng = np.random.default_rng(seed)
  qpos0 = _WORKER["init_q"] + rng.uniform(-0.1, 0.1, _WORKER["init_q"].shape)
  qvel0 = 0.1 * rng.standard_normal(_WORKER["model"].nv)
  return rollout(_WORKER["model"], _WORKER["policy"], delta, qpos0, qvel0, horizon, _WORKER["n_frames"])


def run_serial(deltas: np.ndarray, horizon: int) -> list:
  """One rollout per row of ``deltas`` [n, N_a] (seed = row), one after another in this process.

  Call :func:`load` first. Episodes end at a fall, as a CPU search would run them.
  """
  return [_worker_rollout((delta, seed, horizon)) for seed, delta in enumerate(np.asarray(deltas))]


def make_pool(workers: int | None = None, physics: str = DEFAULT_PHYSICS) -> ProcessPoolExecutor:
  """A process pool with every worker's model and policy loaded (start-up is not timed)."""
  workers = workers or os.cpu_count()
  # spawn, not fork: forking a process that has started JAX's thread pools can deadlock
  context = multiprocessing.get_context("spawn")
  pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_init_pool_worker, initargs=("ant", physics))
  list(pool.map(_worker_rollout, [(np.zeros(8), seed, 1) for seed in range(4 * workers)]))  # warm up
  return pool


def run_parallel(pool: ProcessPoolExecutor, deltas: np.ndarray, horizon: int) -> list:
  """:func:`run_serial` spread over ``pool``'s workers."""
  tasks = [(delta, seed, horizon) for seed, delta in enumerate(np.asarray(deltas))]
  return list(pool.map(_worker_rollout, tasks, chunksize=max(1, len(tasks) // (4 * pool._max_workers))))
